"""`feasible_actions`: never an instrument whose volume use exceeds the chamber volume.

Scope `all` is decided on the exact regions (z3 agreeing); the loop scopes search the
abstraction for a reachable cell whose action is infeasible and replay it concretely.
"""
from __future__ import annotations

import numpy as np

from verify.properties.common import need_two_classes
from verify.properties.region_check import region_check, smt_ahead
from verify.properties.risk import check_event, plain_event
from verify.properties.search import bad_cells_finder
from verify.regions import exact as RG
from verify.subject import Scope, Subject
from verify.verdict import Verdict


def check_feasible_actions(s: Subject, prop, siblings=None) -> Verdict:
    m = s.model
    if prop.scope == Scope.ALL:
        return region_check(s, prop, "infeasible instrument",
                             lambda x: [RG.RegionWitness(x, (p.witness(),), (p.action,), (p,),
                                                          f"{m.action_names[p.action]} needs volume {int(m.use[p.action])}")
                                        for p in RG.infeasible_pieces(s.regions, m.feasible, x)],
                             lambda x, A, act, valid: _smt_infeasible(s, x, A, act, valid))
    need_two_classes(s, prop)

    def bad(ab, active):
        part = ab.partition
        return ~m.feasible[part.action, part.volume]

    return check_event(s, prop, "reachable infeasible instrument use", plain_event(m, bad),
                       bad_cells_finder(s, prop.scope, bad), lambda x, b, a: not m.feasible[a, x])

def ahead_feasible_actions(s: Subject, prop) -> None:
    smt_ahead(s, prop, lambda x, A, act, valid: _smt_infeasible(s, x, A, act, valid))


def _smt_infeasible(s: Subject, x: int, A, act, valid=None):
    from verify.regions import smt

    bad = {int(a) for a in np.unique(act) if not s.model.feasible[a, x]}
    return None if not bad else smt.find_action(A, act, bad, valid=valid)
