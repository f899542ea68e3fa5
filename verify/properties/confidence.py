"""`declaration_confidence`: declare class y only when P(y) ≥ min_posterior[y]."""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

from lifedet.errors import InputError
from verify.properties.common import need_two_classes
from verify.properties.region_check import region_check, smt_ahead
from verify.properties.risk import check_event, plain_event
from verify.properties.search import bad_cells_finder
from verify.regions import exact as RG
from verify.subject import Scope, Subject, threshold_margin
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
                             lambda x, A, act, valid: _smt_confidence(s, x, A, act, mp, valid))
    need_two_classes(s, prop)

    def cells_below(ab, active, surely: bool):
        """Declaring cells below their class's threshold: every belief of the cell (surely)
        or some belief of its closure (possibly), beyond the float threshold's margin."""
        part = ab.partition
        y = m.declares[part.action]
        out = np.zeros(part.n_cells, dtype=bool)
        for cls, t in mp.items():
            lt = math.log(t) - math.log1p(-t) if 0 < t < 1 else (-math.inf if t <= 0 else math.inf)
            mg = float(threshold_margin(lt)) if math.isfinite(lt) else 0.0
            if cls == 1:  # biotic needs b ≥ T: bad where l < logit(T)
                out |= (y == 1) & ((part.hi <= lt - mg) if surely else (part.lo < lt + mg))
            elif cls == 0:  # abiotic needs 1 − b ≥ T, i.e. l ≤ −logit(T)
                out |= (y == 0) & ((part.lo >= -lt + mg) if surely else (part.hi > -lt - mg))
        return out

    def bad(ab, active):
        return cells_below(ab, active, surely=True)

    def final(x, b, a):
        y = int(m.declares[a])
        if y not in mp:
            return False
        post = b if y == 1 else 1 - b
        return post < Fraction(mp[y])

    return check_event(s, prop, "reachable declaration below its confidence threshold",
                       plain_event(m, bad, lambda ab, active: cells_below(ab, active, surely=False)),
                       bad_cells_finder(s, prop.scope, bad), final)


def ahead_declaration_confidence(s: Subject, prop) -> None:
    try:
        mp = min_posterior(s, prop)
    except InputError:
        return  # the check reports it
    smt_ahead(s, prop, lambda x, A, act, valid: _smt_confidence(s, x, A, act, mp, valid))


def _smt_confidence(s: Subject, x: int, A, act, mp: dict[int, float], valid=None):
    from verify.regions import smt

    for d in np.unique(act):
        y = int(s.model.declares[d])
        if y in mp:
            w = smt.find_action(A, act, int(d), below=(y, Fraction(mp[y])), valid=valid)
            if w is not None:
                return w
    return None


def thresholds_declaration_confidence(prop) -> tuple[float, ...]:
    """The beliefs P(class 1) at which the cells are cut for this property: each class's
    threshold and its complement."""
    out: list[float] = []
    for _cls, t in prop.params["min_posterior"].items():
        out += [float(t), 1.0 - float(t)]
    return tuple(out)
