"""`declaration_confidence`: declare class y only when P(y) ≥ min_posterior[y]."""
from __future__ import annotations

from fractions import Fraction

import numpy as np

from lifedet.errors import InputError
from verify.abstraction.cells import CellKind, Partition
from verify.arithmetic import logit_bracket
from verify.properties.common import need_two_classes
from verify.properties.region_check import region_check, smt_ahead
from verify.properties.risk import check_event, plain_event
from verify.properties.search import bad_cells_finder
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
                             lambda x, A, act, valid: _smt_confidence(s, x, A, act, mp, valid))
    need_two_classes(s, prop)

    def cells_below(ab, active, surely: bool):
        """Declaring cells with every member (surely) or some member (possibly) below their
        class's threshold, decided exactly (`below_threshold_masks`)."""
        return below_threshold_masks(ab.partition, m.declares, mp)[0 if surely else 1]

    def maybe_bad(ab, active):  # the search: every cell that may hold a declared belief below
        return cells_below(ab, active, surely=False)  # its threshold; the replays decide exactly

    def final(x, b, a):
        y = int(m.declares[a])
        if y not in mp:
            return False
        post = b if y == 1 else 1 - b
        return post < Fraction(mp[y])

    return check_event(s, prop, "reachable declaration below its confidence threshold",
                       plain_event(m, lambda ab, active: cells_below(ab, active, surely=True),
                                   lambda ab, active: cells_below(ab, active, surely=False)),
                       bad_cells_finder(s, prop.scope, maybe_bad), final)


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


def _side(T: Fraction, below: bool):
    """For a double log-odds l: l < logit(T) (`below`) or l > logit(T), decided exactly via the
    doubles bracketing logit(T) (`logit_bracket`)."""
    if T <= 0:
        return (lambda l: np.zeros(np.shape(l), dtype=bool)) if below else (lambda l: np.asarray(l) > -np.inf)
    if T >= 1:
        return (lambda l: np.asarray(l) < np.inf) if below else (lambda l: np.zeros(np.shape(l), dtype=bool))
    d_lo, d_hi = logit_bracket(T)
    if d_lo == d_hi:  # logit(T) is a double (T = 1/2)
        return (lambda l: np.asarray(l) < d_lo) if below else (lambda l: np.asarray(l) > d_lo)
    return (lambda l: np.asarray(l) <= d_lo) if below else (lambda l: np.asarray(l) >= d_hi)


def below_threshold_masks(part: Partition, declares: np.ndarray, mp: dict[int, float]) -> tuple[np.ndarray, np.ndarray]:
    """(surely, possibly): the cells that declare class y with every member / some member on
    the wrong side of its threshold — b < T for class 1, b > 1 − T for class 0 (T exact: the
    double the spec gives). Decided exactly: a cell's double ends against the doubles that
    bracket the threshold's log-odds, and the exact breakpoints of the sliver and breakpoint
    cells (whose members lie between a double and a breakpoint). The cells are cut at those
    brackets (`Subject.partition`), so only a cell that really straddles a threshold is
    possibly but not surely bad. (A margin of 1e-12 around the float threshold, the first
    version, let the search skip a declaring cell just below the threshold: a policy
    declaring biotic from 100 ulps below 0.95 was PROVED in scope resets.)"""
    y = declares[part.action]
    kind = part.kind
    sure = np.zeros(part.n_cells, dtype=bool)
    poss = np.zeros(part.n_cells, dtype=bool)
    ep = part.exact_points
    for cls, t in mp.items():
        if cls not in (0, 1):
            continue
        T = Fraction(t) if cls == 1 else 1 - Fraction(t)
        bad = (lambda b: b < T) if cls == 1 else (lambda b: b > T)
        wrong = _side(T, below=cls == 1)
        mine = y == cls
        plain = mine & np.isin(kind, (CellKind.OPEN, CellKind.CERTAIN))
        # members inside the closure [lo, hi]: wrong at the end towards the bad side / at both
        near, far = (part.lo, part.hi) if cls == 1 else (part.hi, part.lo)
        poss |= plain & wrong(near)
        sure |= plain & wrong(far)
        for c in np.flatnonzero(mine & ~np.isin(kind, (CellKind.OPEN, CellKind.CERTAIN))):
            k = int(kind[c])
            if k == CellKind.PRIOR:
                p = s_ = bool(bad(part.prior_belief))
            elif k == CellKind.BREAKPOINT:
                p = s_ = bool(bad(ep[int(c)]))
            else:
                lo_b = ep[int(c) - 1] if k in (CellKind.SLIVER_ABOVE, CellKind.SLIVER_BETWEEN) else None
                hi_b = ep[int(c) + 1] if k in (CellKind.SLIVER_BELOW, CellKind.SLIVER_BETWEEN) else None
                # members: from the double lo (or breakpoint lo_b, excluded) to the breakpoint
                # hi_b (excluded) or the double hi
                lo_wrong = bool(wrong(part.lo[c])) if lo_b is None else (lo_b < T if cls == 1 else lo_b >= T)
                hi_wrong = bool(wrong(part.hi[c])) if hi_b is None else (hi_b <= T if cls == 1 else hi_b > T)
                p, s_ = (lo_wrong, hi_wrong) if cls == 1 else (hi_wrong, lo_wrong)
            poss[c] |= p
            sure[c] |= s_
    return sure, poss
