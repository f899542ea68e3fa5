"""`threshold_structure`: per volume the biotic region is one upper interval and the abiotic
region one lower interval (no islands), over every belief (`all`) or the reachable ones."""
from __future__ import annotations

from fractions import Fraction

import numpy as np

from verify.properties.common import need_two_classes
from verify.properties.region_check import region_check, smt_ahead
from verify.properties.risk import check_event, plain_event
from verify.properties.search import bad_cells_finder
from verify.regions import exact as RG
from verify.subject import Scope, Subject
from verify.verdict import Status, Verdict


def check_threshold_structure(s: Subject, prop, siblings=None) -> Verdict:
    m = s.model
    if prop.scope == Scope.ALL:
        return region_check(s, prop, "declaration region that is not a threshold interval",
                             lambda x: RG.threshold_defects(s.regions, x, m.declares),
                             lambda x, A, act, valid: _smt_threshold(s, x, A, act, valid))
    need_two_classes(s, prop)
    # per volume and declaration d of class y: d must act only above (y = 1) the highest belief
    # where another action acts, or only below (y = 0) the lowest one
    limits: dict[int, list[tuple[int, int, Fraction]]] = {}
    wit: dict[int, RG.RegionWitness] = {}
    for x in range(m.n_volumes):
        ws = RG.threshold_defects(s.regions, x, m.declares)
        if not ws:
            continue
        wit[x] = ws[0]
        pieces = s.regions.pieces(x)
        for d in np.flatnonzero(m.declares >= 0):
            y = int(m.declares[d])
            other = [p for p in pieces if p.action != d]
            if not other or y not in (0, 1):
                continue
            limits.setdefault(x, []).append((int(d), y, max(p.hi for p in other) if y == 1
                                             else min(p.lo for p in other)))

    def bad(ab, active):
        part = ab.partition
        out = np.zeros(part.n_cells, dtype=bool)
        for x, rs in limits.items():
            a, e = int(part.start[x]), int(part.start[x + 1])
            for d, y, lim in rs:
                ll = RG.logit(lim)
                on = part.action[a:e] == d
                out[a:e] |= on & ((part.lo[a:e] < ll) if y == 1 else (part.hi[a:e] > ll))
        return out

    def final(x, b, a):
        if x not in wit or not RG.recheck_witness(s.policy, wit[x]):
            return False
        for d, y, lim in limits.get(x, []):
            if a == d and ((y == 1 and b < lim) or (y == 0 and b > lim)):
                return True
        return False

    def post(v: Verdict) -> Verdict:
        if v.status == Status.VIOLATED and v.trace is not None:
            x = v.trace.steps[-1].volume
            return Verdict(v.status, v.reason, exact=True, trace=v.trace,
                           evidence={**v.evidence, "region_witness": wit[x].as_dict()}, engine=v.engine)
        return v

    # the cells are cut at every exact breakpoint (the defect's limits), so a cell is wholly
    # inside or outside a defect region: surely and possibly bad coincide
    return check_event(s, prop, "reachable belief in a declaration island or out-of-order "
                       "declaration region", plain_event(m, bad), bad_cells_finder(s, prop.scope, bad),
                       final, post)

def ahead_threshold_structure(s: Subject, prop) -> None:
    smt_ahead(s, prop, lambda x, A, act, valid: _smt_threshold(s, x, A, act, valid))


def _smt_threshold(s: Subject, x: int, A, act, valid=None):
    from verify.regions import smt

    for d in np.flatnonzero(s.model.declares >= 0):
        w = smt.threshold_defect(A, act, int(d), int(s.model.declares[d]), valid)
        if w is not None:
            return w
    return None
