"""What every solver returns, and how it becomes a `policy.npz`."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lifedet.model import Model
from lifedet.policy import AlphaVectorPolicy, assemble
from lifedet.vocab import StopReason


@dataclass(frozen=True)
class Solution:
    """Alpha vectors (lower bound = the policy) and the bounds reached at every root.

    Roots are the prior belief at every volume level: x = 0 is the operational start, the
    others are where a new sample starts after a declaration. `lower <= optimal <= upper` at
    every root, whatever stopped the solver."""

    solver: str
    version: str
    alpha: np.ndarray
    action: np.ndarray
    volume: np.ndarray
    root_lower: np.ndarray
    root_upper: np.ndarray
    iterations: dict[str, int]
    stop_reason: StopReason
    wall_s: float
    options: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)
    valid_lo: np.ndarray | None = None  # validity of each vector (planning inside flight rules)
    valid_hi: np.ndarray | None = None
    start: int = 0  # the root of an episode's start (`Model.start_state`: x = 0 without resources)

    @property
    def root_gap(self) -> float:
        return float(np.max(self.root_upper - self.root_lower))

    @property
    def mean_gap(self) -> float:
        return float(np.mean(self.root_upper - self.root_lower))

    def metadata(self, model: Model) -> dict[str, Any]:
        """JSON-ready solver metadata. Everything except `timing` is a deterministic function of
        the model and the options, so two identical solves give identical files but for it.
        λ is not repeated here: it is the mission's, embedded in the policy file (old files that
        carry a copy still read; nothing uses it)."""
        return {
            "name": self.solver, "version": self.version,
            "options": self.options,
            "root_lower": [float(v) for v in self.root_lower],
            "root_upper": [float(v) for v in self.root_upper],
            "root_gap": self.root_gap, "mean_gap": self.mean_gap,
            "iterations": self.iterations, "alpha_count": int(len(self.alpha)),
            "stop_reason": self.stop_reason,
            "timing": {"wall_s": round(self.wall_s, 6), **self.timing},
        }

    def to_policy(self, model: Model, mission) -> AlphaVectorPolicy:
        """The policy file's contents: these vectors on `model`, with the effective `mission`
        (a `lifedet.mission.Mission`) embedded."""
        infeasible = ~model.feasible[self.action, self.volume]
        if np.any(infeasible):  # a solver bug, never a property of the model
            raise AssertionError("solver produced a vector for an infeasible action")
        return assemble(self.alpha, self.action, self.volume, model=model,
                        mission_toml=mission.text, solver=self.metadata(model),
                        valid_lo=self.valid_lo, valid_hi=self.valid_hi)
