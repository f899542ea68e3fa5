"""On-board resources a mission may declare: battery energy and sample age (`[resources]`).

Both are observed exactly on board (a battery gauge, a clock), so they join the chamber volume
in the observed part of the state (`lifedet.observed`); the belief stays a distribution over
the hidden class. Without a `[resources]` table nothing changes: the model is bit-identical.

Energy (`[resources.energy]`), integer units:

* each step starts with the RTG's recharge, `floor(recharge × (1 − degradation))` (the floor
  never credits energy the generators may not deliver, and keeps the level an integer), capped
  at the battery capacity; the action then draws its `energy` (an instrument's
  `instruments[].energy`, `accumulate`, `declare`), and the level cannot fall below 0;
* an action whose draw exceeds the energy above the `reserve` is infeasible, exactly as an
  instrument the chamber cannot feed: the same penalty, no information, the draw still taken.
  Accumulation is the exception: the pump always runs (it is what a starved lander does while
  the RTGs recharge it), so a policy always has a feasible action; whether it keeps the battery
  above its reserve is the verifier's `energy_floor` property, not an assumption.

Sample age (`[resources.sample_age]`): the number of instrument runs on the current sample.
A new sample (accumulation, a declaration) starts at age 0; an instrument run at `max_age`
loses the sample: the step ends it like a declaration (the episode ends, or with
`declaration = "reset"` a fresh sample starts) with reward −`loss_cost`·λ. A per-step loss of
evidence strength is left out on purpose: it would make the Bayes update a contraction in
log-odds instead of a translation, which the solvers' and the verifier's cells rely on; the
age limit is the conservative form (the evidence is intact until the sample is gone).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from lifedet.tomlsource import Reader

MAX_ENERGY_LEVELS = 1000  # a battery gauge finer than this is a modelling error, not precision
MAX_AGE = 1000


@dataclass(frozen=True)
class Energy:
    capacity: int  # battery levels 0..capacity
    initial: int  # level at the start of an episode
    recharge: float  # RTG output per step, energy units, before degradation
    degradation: float  # fraction of the RTG output lost (0 = beginning of life)
    reserve: int  # the floor a policy must keep above
    accumulate: int  # draw of an accumulation
    declare: int  # draw of a declaration

    @property
    def levels(self) -> int:
        return self.capacity + 1

    @property
    def recharge_units(self) -> int:
        """Energy credited per step: the degraded output, rounded down."""
        return int(math.floor(self.recharge * (1.0 - self.degradation) + 1e-9))

    def with_degradation(self, degradation: float) -> "Energy":
        return Energy(self.capacity, self.initial, self.recharge, degradation, self.reserve,
                      self.accumulate, self.declare)

    def as_dict(self) -> dict[str, Any]:
        return {"capacity": self.capacity, "initial": self.initial, "recharge": self.recharge,
                "degradation": self.degradation, "reserve": self.reserve,
                "accumulate": self.accumulate, "declare": self.declare}


@dataclass(frozen=True)
class SampleAge:
    max_age: int  # instrument runs a sample survives; the run at this age loses it
    loss_cost: float  # a lost sample costs loss_cost × λ

    @property
    def levels(self) -> int:
        return self.max_age + 1


@dataclass(frozen=True)
class Resources:
    """The `[resources]` table; both parts optional. Falsy when empty."""

    energy: Energy | None = None
    sample_age: SampleAge | None = None

    def __bool__(self) -> bool:
        return self.energy is not None or self.sample_age is not None

    def describe(self) -> str:
        parts = []
        if self.energy is not None:
            e = self.energy
            parts.append(f"energy 0..{e.capacity} (reserve {e.reserve}, +{e.recharge_units}/step)")
        if self.sample_age is not None:
            parts.append(f"sample age 0..{self.sample_age.max_age}")
        return ", ".join(parts) or "none"


def _ranged(r: Reader, table: dict, path: tuple, key: str, kind: str, lo: float, hi: float,
            default: Any = ...) -> Any:
    """`r.get` (type checked, the line named on failure) and then lo ≤ value ≤ hi."""
    v = r.get(table, path, key, kind, default)
    if not lo <= v <= hi:
        r.fail(path + (key,), f"expected {'an integer' if kind == 'int' else 'a number'} in "
                              f"[{lo:g}, {hi:g}], got {v!r}")
    return v


def parse(r: Reader, data: Any) -> Resources:
    """Validate a `[resources]` table (every error names its key and line)."""
    r.keys(data, ("resources",), set(), {"energy", "sample_age"})
    energy = age = None
    if "energy" in data:
        p = ("resources", "energy")
        t = data["energy"]
        r.keys(t, p, {"capacity", "recharge", "reserve", "accumulate", "declare"},
               {"initial", "degradation"})
        cap = _ranged(r, t, p, "capacity", "int", 1, MAX_ENERGY_LEVELS - 1)
        reserve = _ranged(r, t, p, "reserve", "int", 0, cap)
        energy = Energy(capacity=cap, initial=_ranged(r, t, p, "initial", "int", reserve, cap, cap),
                        recharge=_ranged(r, t, p, "recharge", "number", 0.0, cap),
                        degradation=_ranged(r, t, p, "degradation", "number", 0.0, 1.0, 0.0),
                        reserve=reserve, accumulate=_ranged(r, t, p, "accumulate", "int", 0, cap),
                        declare=_ranged(r, t, p, "declare", "int", 0, cap))
    if "sample_age" in data:
        p = ("resources", "sample_age")
        t = data["sample_age"]
        r.keys(t, p, {"max_age", "loss_cost"})
        age = SampleAge(max_age=_ranged(r, t, p, "max_age", "int", 1, MAX_AGE),
                        loss_cost=_ranged(r, t, p, "loss_cost", "number", 0.0, 1e6))
    return Resources(energy=energy, sample_age=age)
