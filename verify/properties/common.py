"""What the property checkers share: the kind record, and the quantitative check driver.

A kind is declared by a `Kind` record: its parameters (name, type, required, check), the
scopes it handles and its checker. `verify.specs` validates spec files against these records;
a checker is only called with parameters and a scope its record accepts.

`quantitative` drives the kinds whose answer is a number (a probability): sound lower and upper
bounds at the scope's start points by interval value iteration (`verify.abstraction.iteration`),
the worst start deciding, the whole grid refined while the bounds straddle the threshold.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lifedet.errors import InputError
from verify.abstraction import iteration as IV
from verify.abstraction.cells import CellKind, Partition
from verify.abstraction.checks import check_bounds
from verify.abstraction.graph import Abstraction
from verify.properties.search import summary
from verify.subject import Scope, Subject
from verify.verdict import Status, Verdict


@dataclass(frozen=True)
class Param:
    name: str
    type: str  # 'int' | 'number' | 'probability' | 'str' | 'list[str]' | 'table[probability]'
    required: bool = True
    doc: str = ""

@dataclass(frozen=True)
class Kind:
    name: str
    params: tuple[Param, ...]
    scopes: tuple[Scope, ...]
    check: Callable[..., Verdict]
    doc: str
    declaration_safety: bool = False  # a "never a wrong declaration" kind: needs a liveness pair
    liveness: bool = False  # a time-to-declaration kind
    event: bool = False  # a bad event with a probability: accepts max_probability and horizon
    ahead: Callable[..., None] | None = None  # (subject, prop): start slow work in the background
    # (params, spec folder, fail(key, expected)): the kind's own checks of its typed parameters
    validate: Callable[[dict[str, Any], Path, Callable[[str, str], None]], None] | None = None
    # (property, properties by id, fail(key, expected)): checks of the ids it names
    references: Callable[[Any, dict[str, Any], Callable[[str, str], None]], None] | None = None
    thresholds: Callable[[Any], tuple[float, ...]] | None = None  # beliefs its cells must be cut at

def need_two_classes(s: Subject, prop) -> None:
    if not s.two_class:
        raise InputError(f"{prop.source}: property '{prop.id}': kind {prop.kind} in scope "
                         f"{prop.scope.value} needs a model with two hidden classes")

def quantitative(s: Subject, prop, compute: Callable[[Abstraction, np.ndarray, np.ndarray], IV.Bounds],
                  worst: str, threshold: float, what: str) -> Verdict:
    """Bounds at the scope's start cells; the worst start decides. `worst` is 'min' (a lower
    limit on the quantity) or 'max' (an upper limit). The grid is refined globally while the
    bounds straddle the threshold."""
    need_two_classes(s, prop)
    for rnd in range(s.budget.refinements + 1):
        part, ab, active, starts = s.closed_loop(prop.scope, rnd)
        bd = compute(ab, active, starts)
        # probabilities: a bound outside [0, 1] or crossed is a tool failure, never clipped
        L, U = bd.lower[starts], bd.upper[starts]
        check_bounds(L, U, f"property '{prop.id}'", cap=1.0)
        if worst == "min":
            k = int(np.argmin(L))
            lo, hi = float(L.min()), float(U.min())
            ok, bad = lo >= threshold, hi < threshold
            kb = int(np.argmin(U))
        else:
            k = int(np.argmax(U))
            lo, hi = float(L.max()), float(U.max())
            ok, bad = hi <= threshold, lo > threshold
            kb = int(np.argmax(L))
        ev = summary(ab, active, rnd, iterations=bd.iterations, converged=bd.converged,
                      threshold=threshold, quantity=f"{worst} over start points of {what}",
                      start_points=int(len(starts)),
                      worst_start=part.describe(int(starts[kb if bad else k])),
                      per_start=per_start(part, starts, L, U))
        if not (ok or bad) and _at_breakpoint(part, int(starts[k])):
            c = int(starts[k])
            return Verdict(Status.INCONCLUSIVE, f"{what} in [{lo:.6g}, {hi:.6g}] straddles {threshold:g} "
                           f"at the exact region breakpoint of {s.model.space.words(int(part.volume[c]))} (P(class 1) = "
                           f"{float(_breakpoint_of(part, c)):.17g}): the cells around it hold no double and "
                           "cannot be refined; the limit is approached there, not separated from it",
                           lower=lo, upper=hi, evidence=ev, engine="interval value iteration")
        if not (ok or bad) and 2 * int(active[ab.src].sum()) > s.budget.max_hyperedges:
            return Verdict(Status.INCONCLUSIVE, f"{what} in [{lo:.6g}, {hi:.6g}] straddles {threshold:g}; "
                           f"a finer grid would exceed {s.budget.max_hyperedges} abstract transitions",
                           lower=lo, upper=hi, evidence=ev, engine="interval value iteration")
        if ok or bad:
            c = int(starts[kb if bad else k])
            where = s.model.space.words(int(part.volume[c]))
            return Verdict(Status.PROVED if ok else Status.VIOLATED,
                           f"{what} in [{lo:.6g}, {hi:.6g}] "
                           f"({'meets' if ok else 'fails'} {'≥' if worst == 'min' else '≤'} {threshold:g}; "
                           f"worst start: {where})", lower=lo, upper=hi, exact=lo == hi,
                           evidence=ev, engine="interval value iteration")
    return Verdict(Status.INCONCLUSIVE, f"{what} in [{lo:.6g}, {hi:.6g}] straddles {threshold:g} after "
                   f"{s.budget.refinements} grid refinements", lower=lo, upper=hi, evidence=ev,
                   engine="interval value iteration")

_AT_BREAKPOINT = (CellKind.SLIVER_BELOW, CellKind.BREAKPOINT, CellKind.SLIVER_ABOVE, CellKind.SLIVER_BETWEEN)


def _at_breakpoint(part: Partition, c: int) -> bool:
    """Whether cell c is one of the three cells of an exact breakpoint's gap (no refinement
    can split them: they hold no double)."""
    return int(part.kind[c]) in _AT_BREAKPOINT and part.lo[c] < part.hi[c]


def _breakpoint_of(part: Partition, c: int):
    kind = int(part.kind[c])
    return part.exact_points[c + (kind == CellKind.SLIVER_BELOW)
                             - (kind in (CellKind.SLIVER_ABOVE, CellKind.SLIVER_BETWEEN))]


def per_start(part: Partition, starts: np.ndarray, L: np.ndarray, U: np.ndarray) -> list[dict]:
    if len(starts) > 200:
        return []
    return [{"volume": int(part.volume[c]), "lower": float(l), "upper": float(u)}
            for c, l, u in zip(starts, L, U)]
