"""What a checker answers: a status, sound bounds, and the evidence behind them.

A verdict is data, never a printout: reports and the CLI only render it. Each bound says which
side of the truth it is on (`lower` ≤ truth ≤ `upper`, Storm's `SolverGuarantee`), and a
VIOLATED verdict carries a concrete, replayable trace that has been re-checked in exact
rational arithmetic with the onboard tie rule.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from lifedet.vocab import Status  # noqa: F401  (the verdict vocabulary lives in layer 0)


@dataclass(frozen=True)
class Step:
    """One step of a concrete trace: at (volume, belief) the policy takes `action`, and
    `outcome` happens with `probability` (given that belief and action)."""

    volume: int
    belief: float  # P(class 1) for two hidden classes (b = P(biotic) for the Orbilander)
    action: int
    action_name: str
    outcome: int | None  # instrument outcome index, new volume for accumulate, None otherwise
    outcome_label: str
    probability: float
    belief_exact: str = ""  # the same belief as an exact fraction "p/q" (re-checked)
    # with `[resources]` `volume` is the observed state x; these decode it (`lifedet.observed`)
    state: tuple[tuple[str, int], ...] = ()  # (("volume", v), ("energy", e), ("age", g))

    @property
    def state_label(self) -> str:
        """`x=37`, or `v=37 e=5 age=2` for a product state."""
        if not self.state:
            return f"x={self.volume}"
        short = {"volume": "v", "energy": "e", "age": "age"}
        return " ".join(f"{short.get(k, k)}={v}" for k, v in self.state)

    def as_dict(self) -> dict[str, Any]:
        out = {"volume": self.volume, "belief": self.belief, "belief_exact": self.belief_exact,
               "action": self.action, "action_name": self.action_name,
               "outcome": self.outcome, "outcome_label": self.outcome_label,
               "probability": self.probability}
        if self.state:
            out["state"] = dict(self.state)
        return out


@dataclass(frozen=True)
class Trace:
    """A concrete path from a start point. For a lasso, `loop_start` is the index of the step
    where the repeated part begins: steps[loop_start:] repeat forever."""

    steps: tuple[Step, ...]
    loop_start: int | None = None
    note: str = ""

    @property
    def probability(self) -> float:
        """Probability of the finite prefix (product of step probabilities)."""
        p = 1.0
        for s in self.steps:
            p *= s.probability
        return p

    @property
    def log10_probability(self) -> float:
        """The same in log10, which does not underflow (a 1e-400 path is still a path)."""
        if any(s.probability <= 0 for s in self.steps):
            return -math.inf
        return sum(math.log10(s.probability) for s in self.steps)

    def as_dict(self) -> dict[str, Any]:
        return {"steps": [s.as_dict() for s in self.steps], "loop_start": self.loop_start,
                "probability": self.probability, "log10_probability": self.log10_probability,
                "note": self.note}


@dataclass(frozen=True)
class Verdict:
    """The answer of one checker on one model and policy.

    `lower`/`upper` bound the property's quantity where it is quantitative (None otherwise);
    `exact` says the bounds (or the qualitative answer) involve no abstraction slack."""

    status: Status
    reason: str
    lower: float | None = None
    upper: float | None = None
    exact: bool = False
    trace: Trace | None = None
    evidence: Mapping[str, Any] = field(default_factory=dict)
    engine: str = ""
    probability: Mapping[str, Any] | None = None  # event kinds: bounds, horizon, budget, rounding

    def as_dict(self) -> dict[str, Any]:
        from verify.arithmetic import ROUNDING

        return {"status": self.status.name, "reason": self.reason,
                "bounds": None if self.lower is None and self.upper is None else
                {"lower": self.lower, "upper": self.upper,
                 "rounding": ROUNDING if not self.exact else "exact"},
                "probability": None if self.probability is None else dict(self.probability),
                "exact": self.exact, "engine": self.engine,
                "trace": None if self.trace is None else self.trace.as_dict(),
                "evidence": dict(self.evidence)}
