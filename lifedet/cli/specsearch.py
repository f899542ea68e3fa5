"""Search the reward weight λ for a policy that passes a spec set (`lifedet solve --specs`).

Flight rules (`lifedet.rules`) enforce what a rule can state at a single belief; the
quantitative properties (a misclassification bound, a declaration within N steps, mean steps)
are properties of the whole closed loop and cannot be rules. On the default reward they are
what λ trades: a wrong declaration costs λ, an instrument step (1−λ)·volume/V, so λ/(1−λ) is
the Lagrange multiplier of the error cost against the operations cost. Raising λ buys fewer
wrong declarations with more steps; lowering it buys faster declarations with more errors. A
separate multiplier on a violated cost would duplicate that knob, so we search λ itself.

Every candidate is solved (inside the mission's rules, when it has any) and verified by the
verifier — no candidate is trusted on the solver's word. The result is the passing candidate
nearest the mission's own λ (the smallest change to the trade-off the scientists chose), or,
when none passes, the candidate with the fewest and least severe blocking findings, with the
properties that fail. The search is deterministic: a fixed candidate sequence from the
verdicts, the solver's seed passed through. It assumes the verdicts are monotone in λ (true of
the optimum of this reward up to solver tolerance, not proved): a bisection step is one
candidate, and the note of each result names every candidate it tried.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

# which way λ moves a failing property of each kind (+1 raise: fewer wrong or premature
# declarations; -1 lower: faster declarations); kinds absent here give no direction
PUSH = {
    "misclassification_bound": +1, "declaration_confidence": +1, "evidence_before_declaration": +1,
    "declares_eventually": -1, "declares_within": -1, "mean_steps_to_declaration": -1,
}
LAM_MIN, LAM_MAX = 0.05, 0.995  # λ → 0: declarations cost nothing; λ → 1: instruments cost nothing
FIRST_STEP = 0.05  # the first move away from the mission's λ; doubled while the verdict does not flip
TOLERANCE = 0.005  # bisection stops when the bracket is this narrow
MAX_CANDIDATES = 12


class Interrupted(Exception):
    """Ctrl-C during a candidate's solve: the search stops; `policy` is that solve's best so far
    (marked interrupted), `best` the best verified candidate before it (None: the first)."""

    def __init__(self, lam: float, policy, best: "Candidate | None" = None):
        super().__init__(f"interrupted while solving λ = {lam:g}")
        self.lam, self.policy, self.best = lam, policy, best


@dataclass
class Candidate:
    """One λ tried: its policy (an opened `PolicyCase`), its solution and its verdicts."""

    lam: float
    case: Any
    solution: Any
    report: Any
    seconds: float
    blocking: tuple[str, ...] = ()
    push: int = 0  # +1 / -1: λ should rise / fall; 0: no direction; 2: the findings disagree
    reasons: tuple[str, ...] = ()

    @property
    def passes(self) -> bool:
        return self.report.exit_code == 0

    def score(self, anchor: float) -> tuple:
        """Smaller is better: passing first, then fewer critical and major findings, then nearer
        `anchor` (the mission's λ for a pass; where the search ended for the closest failure)."""
        from verify.specs import Severity

        sev = [r.prop.severity for r in self.report.rows if r.blocking]
        return (not self.passes, sum(s == Severity.CRITICAL for s in sev), len(sev), abs(self.lam - anchor))

    def row(self) -> dict:
        return {"lambda": self.lam, "passes": self.passes, "exit_code": int(self.report.exit_code),
                "blocking": list(self.blocking), "push": self.push,
                "start": [float(self.solution.root_lower[self.solution.start]), float(self.solution.root_upper[self.solution.start])],
                "root_gap": float(self.solution.root_gap), "stop_reason": str(self.solution.stop_reason),
                "seconds": round(self.seconds, 3)}


@dataclass
class Result:
    best: Candidate
    tried: list[Candidate] = field(default_factory=list)
    why: str = ""  # how the search ended

    @property
    def found(self) -> bool:
        return self.best.passes


def direction(report) -> tuple[int, tuple[str, ...]]:
    """The way λ should move to fix the blocking findings of `report` (see `PUSH`), and one
    reason per finding."""
    pushes, reasons = set(), []
    for r in report.rows:
        if not r.blocking:
            continue
        p = PUSH.get(r.prop.kind, 0)
        pushes.add(p)
        way = {1: "raise λ", -1: "lower λ", 0: "λ gives no direction"}[p]
        reasons.append(f"{r.prop.id} ({r.prop.kind}: {way})")
    if not pushes:
        return 0, ()
    if pushes == {1}:
        return 1, tuple(reasons)
    if pushes == {-1}:
        return -1, tuple(reasons)
    return (2 if {1, -1} <= pushes else 0), tuple(reasons)


def evaluator(mission, specs, *, solver: str, precision: float | None, timeout: float, seed: int,
              strict: bool = False, label: str = "candidate") -> Callable[[float], Candidate]:
    """`evaluate(λ)`: solve `mission` at λ (inside its rules), verify it against `specs`."""
    from lifedet import solvers
    from lifedet.model import build_model
    from lifedet.policy import in_memory
    from lifedet.vocab import StopReason
    from verify.run import verify_policy

    likelihoods = build_model(mission).likelihoods  # λ changes no likelihood: built once

    def evaluate(lam: float) -> Candidate:
        t0 = time.perf_counter()
        m = mission.with_overrides(lam=lam)
        model = build_model(m, likelihoods=likelihoods)
        sol = solvers.run(model, solver, precision=precision, timeout=timeout, seed=seed)
        if sol.stop_reason == StopReason.INTERRUPTED:  # Ctrl-C: no verdict on a partial solve
            raise Interrupted(lam, sol.to_policy(model, m))
        case = in_memory(sol.to_policy(model, m), m, model, f"<{label} λ = {lam:g}>")
        rep = verify_policy(case, specs, strict=strict)
        c = Candidate(lam, case, sol, rep, 0.0, tuple(r.prop.id for r in rep.rows if r.blocking))
        c.push, c.reasons = direction(rep)
        c.seconds = time.perf_counter() - t0
        return c

    return evaluate


def search(evaluate: Callable[[float], Candidate], lam0: float, *, lo: float = LAM_MIN,
           hi: float = LAM_MAX, tolerance: float = TOLERANCE, max_candidates: int = MAX_CANDIDATES,
           stream: TextIO | None = None) -> Result:
    """The passing λ nearest `lam0`: the mission's λ first; then steps of `FIRST_STEP`, doubled,
    in the direction the findings ask for until the verdict passes or the direction flips; then
    bisection of that bracket to `tolerance`. A line per candidate on `stream` (None: silent)."""
    out = stream
    tried: list[Candidate] = []
    cache: dict[float, Candidate] = {}

    def at(lam: float) -> Candidate:
        lam = round(min(max(lam, lo), hi), 4)
        if lam not in cache:
            try:
                c = evaluate(lam)
            except Interrupted as e:
                e.best = min(tried, key=lambda c: c.score(lam0)) if tried else None
                raise
            cache[lam] = c
            tried.append(c)
            if out is not None:
                rows = c.report.rows
                n = sum(r.verdict.status.name == "PROVED" for r in rows)
                u = sum(r.verdict.status.name == "INCONCLUSIVE" for r in rows)
                tail = "passes" if c.passes else "fails: " + "; ".join(c.reasons or ("an inconclusive verdict (--strict)",))
                print(f"λ = {lam:.4f}: {n}/{len(rows)} proved" + (f", {u} inconclusive" if u else "")
                      + f", {tail} ({c.seconds:.1f} s)", file=out, flush=True)
        return cache[lam]

    def done(why: str, anchor: float | None = None) -> Result:
        passing = [c for c in tried if c.passes]
        a = lam0 if passing or anchor is None else anchor
        return Result(min(tried, key=lambda c: c.score(a)), tried, why)

    c0 = at(lam0)
    if c0.passes:
        return done(f"the mission's λ = {c0.lam:g} passes")
    if c0.push not in (1, -1):
        why = ("the findings ask for opposite moves of λ: " if c0.push == 2 else
               "no failing property is one λ trades (errors or time): ") + "; ".join(c0.reasons)
        return done(why)
    sign = c0.push
    near, step = c0, FIRST_STEP  # `near`: the last failing candidate that asks to move on
    far = None
    while len(tried) < max_candidates:
        c = at(near.lam + sign * step)
        if c.passes or c.push != sign:
            far = c
            break
        if c.lam in (lo, hi):
            return done(f"λ reached {c.lam:g} and still fails: " + "; ".join(c.reasons), c.lam)
        near, step = c, 2 * step
    if far is None:
        return done(f"{max_candidates} candidates tried without a pass", tried[-1].lam)
    # bisect [near, far]: `near` asks to move towards `far`; `far` passes or asks back
    while abs(far.lam - near.lam) > tolerance and len(tried) < max_candidates:
        mid = at(0.5 * (near.lam + far.lam))
        if mid.lam in (near.lam, far.lam):
            break
        if mid.push == sign and not mid.passes:
            near = mid
        else:
            far = mid
    if any(c.passes for c in tried):
        return done(f"bracketed between λ = {near.lam:g} (fails) and λ = {far.lam:g} to {tolerance:g}")
    return done(f"between λ = {near.lam:g} and {far.lam:g} the findings change sides without a pass: "
                "no λ on this reward meets every property (the candidate nearest that point is kept)",
                0.5 * (near.lam + far.lam))
