"""`declaration_confidence`: declare class y only when P(y) ≥ min_posterior[y]."""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from lifedet.errors import InputError
from verify.properties.common import need_two_classes
from verify.properties.region_check import region_check
from verify.properties.search import bad_cells_finder, search
from verify.regions import exact as RG
from verify.subject import Scope, Subject
from verify.verdict import Verdict


def min_posterior(s: Subject, prop) -> dict[int, float]:
    names = s.model.hidden_states
    out = {}
    for k, v in prop.params["min_posterior"].items():
        if k not in names:
            raise InputError(f"{prop.source}: property '{prop.id}': key 'min_posterior.{k}': "
                             f"unknown hidden class (expected one of {', '.join(names)})")
        out[names.index(k)] = float(v)
    return out

def check_declaration_confidence(s: Subject, prop, siblings=None) -> Verdict:
    m = s.model
    mp = min_posterior(s, prop)
    if prop.scope == Scope.ALL:
        return region_check(s, prop, "declaration below its confidence threshold",
                             lambda x: RG.confidence_defects(s.regions, x, m.declares, mp),
                             lambda x, A, act: _smt_confidence(s, x, A, act, mp))
    need_two_classes(s, prop)

    def bad(ab, active):
        part = ab.partition
        y = m.declares[part.action]
        rep = np.where(part.lo == part.hi, part.lo,
                       np.where(np.isinf(part.lo), part.hi - 1, np.where(np.isinf(part.hi), part.lo + 1,
                                                                          0.5 * (part.lo + part.hi))))
        out = np.zeros(part.n_cells, dtype=bool)
        for cls, t in mp.items():
            lt = math.log(t) - math.log1p(-t) if 0 < t < 1 else (-math.inf if t <= 0 else math.inf)
            if cls == 1:
                out |= (y == 1) & (rep < lt)
            elif cls == 0:
                out |= (y == 0) & (rep > -lt)
        return out

    def final(x, b, a):
        y = int(m.declares[a])
        if y not in mp:
            return False
        post = b if y == 1 else 1 - b
        return post < Fraction(mp[y])

    return search(s, prop.scope, bad_cells_finder(s, prop.scope, bad), final,
                   "reachable declaration below its confidence threshold")

def _smt_confidence(s: Subject, x: int, A, act, mp: dict[int, float]):
    from verify.regions import smt

    for d in np.unique(act):
        y = int(s.model.declares[d])
        if y in mp:
            w = smt.find_action(A, act, int(d), below=(y, Fraction(mp[y])))
            if w is not None:
                return w
    return None
