"""Risk, not mere possibility: the probability of a bad event, with sound bounds and a budget.

With a kernel of wide support almost everything is reachable, so "a path of positive
probability exists" (the qualitative verdict) is information, not a gate. Every event kind
(`feasible_actions`, `declaration_confidence`, `evidence_before_declaration`,
`threshold_structure` in the loop scopes) therefore also gets the probability that its bad
event happens at least once within a horizon — N steps from each start point (default 200,
the paper's campaign) or `"sample"` (until the first declaration) — maximised over the scope's
start points, as PRISM/Storm's `P<=δ [F<=N bad]`:

* without `max_probability` the property keeps its qualitative meaning (δ = 0: any
  positive-probability path violates, shown as a replayed trace) and the verdict carries the
  probability bounds as evidence;
* with `max_probability = δ` it is PROVED when the proved upper bound is ≤ δ, VIOLATED when the
  proved lower bound is > δ (with the most probable replayed trace, its probability shown),
  else the grid is refined globally up to the budget, then INCONCLUSIVE with both bounds.

Bad cells come in two masks: `surely` (every belief of the cell is bad: a lower bound may count
it) and `possibly` (some belief of its closure may be: an upper bound must count it); they differ
only in the cells that a float threshold cut may straddle.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from verify.abstraction import iteration as IV
from verify.abstraction.checks import check_bounds
from verify.abstraction.graph import Abstraction
from verify.abstraction.reach import reach_backward
from verify.arithmetic import down
from verify.properties.common import need_two_classes, per_start
from verify.properties.search import Candidates, search, summary
from verify.subject import Subject, mask_digest
from verify.verdict import Status, Trace, Verdict

DEFAULT_HORIZON = 200  # steps from each start point: the paper's campaign (episode) length
SAMPLE = "sample"  # horizon: until the first declaration after the start point


@dataclass(frozen=True)
class Risk:
    """An event property's budget: `delta` (None: qualitative) within `horizon`."""

    delta: float | None
    horizon: int | str

    @classmethod
    def of(cls, prop) -> "Risk":
        p = prop.params
        return cls(p.get("max_probability"), p.get("horizon", DEFAULT_HORIZON))

    def describe(self) -> str:
        h = "until the first declaration" if self.horizon == SAMPLE else f"within {self.horizon} steps"
        return f"P(bad event {h})"


@dataclass(frozen=True)
class Event:
    """The bad event on one abstraction, on the graph its probability is computed on (the
    abstraction itself, or its product with a counter): where it surely / possibly happens,
    the declaring nodes (the end of a `sample` horizon) and the start nodes."""

    graph: Any  # Abstraction or a product with the same interface
    active: np.ndarray
    surely: np.ndarray
    possibly: np.ndarray
    declaring: np.ndarray
    starts: np.ndarray


def event_bounds(ev: Event, horizon: int | str, max_sweeps: int) -> IV.Bounds:
    """Sound bounds, per node, on P(the bad event happens at least once within the horizon).

    Two shortcuts keep the answer exact and skip the iteration: an event no active node can
    reach has probability 0 everywhere; a start node that is itself surely bad makes the
    maximum over start points exactly 1 (the other starts are then left at [0, 1])."""
    n = len(ev.active)
    if not (ev.possibly & ev.active).any():
        z = np.zeros(n)
        return IV.Bounds(z, z.copy(), 0, True)
    if ev.surely[ev.starts].any():
        lo, hi = np.where(ev.surely, 1.0, 0.0), np.ones(n)
        return IV.Bounds(lo, hi, 0, True)
    if horizon == SAMPLE:
        stop = ev.possibly | (ev.declaring & ev.active)
        can = reach_backward(ev.graph, ev.possibly & ev.active)
        cut = np.zeros(len(ev.active), dtype=bool)
        cut[ev.starts] = True
        return IV.unbounded(ev.graph, ev.active, stop, ev.surely.astype(float),
                            ev.possibly.astype(float), can.astype(float), cut, max_sweeps=max_sweeps)
    return IV.bounded(ev.graph, ev.active, ev.possibly, ev.surely.astype(float),
                      np.ones(len(ev.active)), int(horizon), cap=1.0)


def _trace_lower(tr: Trace | None, horizon: int | str) -> float:
    """A replayed counterexample is a path of the model: its probability is a lower bound on
    the event's (when the path fits the horizon)."""
    if tr is None or tr.loop_start is not None:
        return 0.0
    if horizon == SAMPLE:
        if any(st.action_name.startswith("declare") for st in tr.steps[:-1]):
            return 0.0
    elif len(tr.steps) > int(horizon):
        return 0.0
    logp = sum(math.log(st.probability) for st in tr.steps if st.probability > 0)
    if any(st.probability <= 0 for st in tr.steps):
        return 0.0
    return float(down(np.array([math.exp(logp)]), rel=(len(tr.steps) + 4) * 2.0 ** -52)[0])


def _probability(lo: float, hi: float, risk: Risk, starts: int) -> dict:
    return {"lower": lo, "upper": hi, "horizon": risk.horizon, "max_probability": risk.delta,
            "rounding": IV.ROUNDING, "start_points": starts}


def check_event(s: Subject, prop, what: str,
                event_of: Callable[[Abstraction, np.ndarray, np.ndarray], Event],
                find: Callable[[Abstraction, np.ndarray], Candidates],
                final_check: Callable, post: Callable[[Verdict], Verdict] | None = None) -> Verdict:
    """The verdict of an event property in a loop scope (module docstring). `find` and
    `final_check` drive the counterexample search (the trace), `event_of` the probability;
    `post` may re-check a VIOLATED search verdict (e.g. count outcomes exactly)."""
    need_two_classes(s, prop)
    risk = Risk.of(prop)
    finish = post or (lambda v: v)

    def bounds(rnd: int):
        part, ab, active, starts = s.closed_loop(prop.scope, rnd)
        ev = event_of(ab, active, starts)
        key = ("event", id(ab), prop.scope, risk.horizon, mask_digest(ev.surely), mask_digest(ev.possibly))
        bd = s.cached(key, lambda: event_bounds(ev, risk.horizon, s.budget.max_sweeps))
        # probabilities: a bound outside [0, 1] or crossed is a tool failure, never clipped
        L, U = bd.lower[ev.starts], bd.upper[ev.starts]
        check_bounds(L, U, f"property '{prop.id}'", cap=1.0)
        info = summary(ab, active, rnd, iterations=bd.iterations, converged=bd.converged,
                       quantity=f"max over start points of {risk.describe()}",
                       start_points=int(len(starts)), per_start=per_start(part, starts, L, U))
        return (float(L.max(initial=0.0)), float(U.max(initial=0.0)), info,
                part.describe(int(starts[int(np.argmax(U))])) if len(starts) else None)

    if risk.delta is None:  # qualitative: a replayed path decides; the bounds are evidence
        v = finish(search(s, prop.scope, find, final_check, what))
        lo, hi, info, worst = bounds(0)
        if v.status == Status.VIOLATED:
            lo = max(lo, _trace_lower(v.trace, risk.horizon))
        prob = _probability(lo, hi, risk, info["start_points"])
        return replace(v, lower=lo, upper=hi, probability=prob,
                       evidence={**v.evidence, "probability": {**prob, **info, "worst_start": worst}})

    delta = float(risk.delta)
    for rnd in range(s.budget.refinements + 1):
        lo, hi, info, worst = bounds(rnd)
        prob = _probability(lo, hi, risk, info["start_points"])
        ev = {**info, "probability": prob, "worst_start": worst, "max_probability": delta}
        rng = f"{risk.describe()} in [{lo:.3e}, {hi:.3e}]"
        if hi <= delta:
            return Verdict(Status.PROVED, f"{rng} ≤ {delta:g}", lower=lo, upper=hi,
                           probability=prob, evidence=ev, engine="interval value iteration")
        if lo > delta:
            w = finish(search(s, prop.scope, find, final_check, what))
            tr = w.trace if w.status == Status.VIOLATED else None
            note = (f"; most probable replayed trace: {len(tr.steps)} steps, probability "
                    f"{tr.probability:.3g}") if tr is not None else "; no trace replayed"
            return Verdict(Status.VIOLATED, f"{rng} > {delta:g}{note}", lower=lo, upper=hi,
                           trace=tr, probability=prob,
                           evidence={**ev, "trace_search": w.reason}, engine="interval value iteration+replay")
        if 2 * int(info["hyperedges"]) > s.budget.max_hyperedges:
            break
    return Verdict(Status.INCONCLUSIVE, f"{rng} straddles the budget {delta:g} after {rnd} grid "
                   "refinements", lower=lo, upper=hi, probability=prob, evidence=ev,
                   engine="interval value iteration")


def plain_event(model, bad: Callable[[Abstraction, np.ndarray], np.ndarray],
                possibly: Callable[[Abstraction, np.ndarray], np.ndarray] | None = None):
    """`event_of` for an event that is a set of cells of the abstraction itself: `bad` the
    cells where it surely happens, `possibly` (default: the same) where it may."""
    from lifedet.model import ActionKind

    def event_of(ab: Abstraction, active: np.ndarray, starts: np.ndarray) -> Event:
        sure = bad(ab, active) & active
        maybe = sure if possibly is None else (possibly(ab, active) & active) | sure
        dec = model.kind[ab.partition.action] == ActionKind.DECLARE
        return Event(ab, active, sure, maybe, dec, starts)

    return event_of
