"""Region properties over every belief of every volume (scope `all`).

For two hidden classes the exact envelope (`verify.regions`) decides, every witness is
re-checked in rational arithmetic, and z3 (`verify.smt`) must agree volume by volume — a
disagreement is reported as INCONCLUSIVE, never resolved silently. For more hidden classes z3
is the engine.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from verify.regions import exact as RG
from verify.subject import Scope, Subject
from verify.verdict import Status, Step, Trace, Verdict


def _witness_trace(s: Subject, w: RG.RegionWitness, i: int = 0) -> Trace:
    b = w.beliefs[i]
    a = w.actions[i]
    return Trace((Step(w.volume, float(b), a, s.model.action_names[a], None, w.what, 1.0, str(b)),),
                 note="a belief at which the region defect shows (any belief: scope all)")


def _smt_disagree(kind: str, x: int, regions_says: bool, smt_says: bool) -> Verdict:
    return Verdict(Status.INCONCLUSIVE, f"engines disagree at volume {x}: exact regions say "
                   f"{'defect' if regions_says else 'none'}, z3 says {'defect' if smt_says else 'none'} "
                   f"({kind})", engine="regions+z3")


def volume_alpha(s: Subject, x: int) -> tuple[np.ndarray, np.ndarray, Any]:
    """The vectors of volume x that z3 needs, and their validity intervals (None without): a
    row strictly below another row at both b = 0 and b = 1 (exact float comparisons), the other
    valid wherever it is, is below it everywhere it may act, so it never wins and never sets the
    max; dropping it keeps every answer (and the lowest-row tie order of the others) and makes
    each query smaller. Independent of the region sweep."""
    p = s.policy
    a, e = int(p.start[x]), int(p.start[x + 1])
    A, act = p.alpha[a:e], p.action[a:e]
    below = (A[None, :, 0] > A[:, None, 0]) & (A[None, :, 1] > A[:, None, 1])  # [r, t]: r below t
    if p.valid_lo is None or p.valid_hi is None:
        keep = ~below.any(axis=1)
        return A[keep], act[keep], None
    lo, hi = p.valid_lo[a:e], p.valid_hi[a:e]
    covers = (lo[None, :] <= lo[:, None]) & (hi[None, :] >= hi[:, None])  # [r, t]: t valid wherever r is
    keep = ~(below & covers).any(axis=1)
    return A[keep], act[keep], (lo[keep], hi[keep])


SmtQuery = Callable[[int, np.ndarray, np.ndarray, Any], Any]


def smt_answers(s: Subject, smt_defect: SmtQuery) -> tuple[list[Any], int]:
    """z3's answer at every volume (a witness or None) and the number of distinct queries:
    identical volumes (same vectors, same feasibility) get one."""
    answers: dict[bytes, Any] = {}
    out = []
    for x in range(s.model.n_volumes):
        A, act, valid = volume_alpha(s, x)
        key = A.tobytes() + act.tobytes() + s.model.feasible[:, x].tobytes() + (
            b"" if valid is None else valid[0].tobytes() + valid[1].tobytes())
        if key not in answers:
            answers[key] = smt_defect(x, A, act, valid)
        out.append(answers[key])
    return out, len(answers)


def smt_ahead(s: Subject, prop, smt_defect: SmtQuery) -> None:
    """Start the property's z3 queries in the background (`Subject.ahead`), so they run while
    the properties before it are checked."""
    if prop.scope == Scope.ALL and (s.budget.smt or not s.two_class):
        s.ahead(("smt", prop.id), lambda: smt_answers(s, smt_defect))


def region_check(s: Subject, prop, what: str, regions_defects: Callable[[int], list],
                 smt_defect: SmtQuery) -> Verdict:
    """A region property over every belief of every volume: exact regions decide (two
    classes), z3 agrees or the verdict is INCONCLUSIVE; z3 decides for more classes."""
    X = s.model.n_volumes
    found, checked_smt = [], 0
    by_volume: list[Any] = []
    answers = 0

    def smt(x: int):
        nonlocal by_volume, answers
        if not by_volume:
            by_volume, answers = s.result_ahead(("smt", prop.id), lambda: smt_answers(s, smt_defect))
        return by_volume[x]

    if s.two_class:
        for x in range(X):
            ws = regions_defects(x)
            ok = [w for w in ws if RG.recheck_witness(s.policy, w)]
            if len(ok) != len(ws):
                return Verdict(Status.INCONCLUSIVE, f"a region witness at volume {x} failed the "
                               "exact re-check", engine="regions")
            if s.budget.smt:
                z = smt(x)
                checked_smt += 1
                if (z is not None) != bool(ws):
                    return _smt_disagree(prop.kind, x, bool(ws), z is not None)
            found.extend(ws)
        ev = {"volumes": X, "defects": len(found), "smt_checked_volumes": checked_smt,
              "smt_queries": answers,
              "float_region_mismatches": list(s.regions.mismatches[:5]),
              "witnesses": [w.as_dict() for w in found[:10]]}
        if found:
            return Verdict(Status.VIOLATED, f"{what} at {len(found)} region(s), first at volume "
                           f"{found[0].volume}, P(class 1) = {float(found[0].beliefs[0]):.6g}",
                           exact=True, trace=_witness_trace(s, found[0]), evidence=ev,
                           engine="regions" + ("+z3" if s.budget.smt else ""))
        return Verdict(Status.PROVED, f"no {what} at any belief of any volume", exact=True,
                       evidence=ev, engine="regions" + ("+z3" if s.budget.smt else ""))
    wit = []
    for x in range(X):
        z = smt(x)
        if z is not None:
            wit.append((x, z))
    ev = {"volumes": X, "defects": len(wit), "witnesses": [{"volume": x, **z.as_dict()} for x, z in wit[:10]]}
    if wit:
        return Verdict(Status.VIOLATED, f"{what} at volume {wit[0][0]}", exact=True, evidence=ev, engine="z3")
    return Verdict(Status.PROVED, f"no {what} at any belief of any volume", exact=True, evidence=ev, engine="z3")
