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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NoReturn

Fail = Callable[[tuple, str], NoReturn]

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


def _int(fail: Fail, table: dict, path: tuple, key: str, lo: int, hi: int,
         default: int | None = None) -> int:
    if key not in table:
        if default is None:
            fail(path + (key,), "expected an integer (required)")
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        fail(path + (key,), f"expected an integer in [{lo}, {hi}], got {v!r}")
    return int(v)


def _num(fail: Fail, table: dict, path: tuple, key: str, lo: float, hi: float,
         default: float | None = None) -> float:
    if key not in table:
        if default is None:
            fail(path + (key,), "expected a number (required)")
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or not lo <= v <= hi:
        fail(path + (key,), f"expected a number in [{lo}, {hi}], got {v!r}")
    return float(v)


def _keys(fail: Fail, table: Any, path: tuple, allowed: set[str]) -> None:
    if not isinstance(table, dict):
        fail(path, f"expected a table, got {type(table).__name__}")
    for k in table:
        if k not in allowed:
            fail(path + (k,), f"unknown key (expected one of: {', '.join(sorted(allowed))})")


def parse(data: Any, fail: Fail) -> Resources:
    """Validate a `[resources]` table (every error names its key through `fail`)."""
    _keys(fail, data, ("resources",), {"energy", "sample_age"})
    energy = age = None
    if "energy" in data:
        p = ("resources", "energy")
        t = data["energy"]
        _keys(fail, t, p, {"capacity", "initial", "recharge", "degradation", "reserve",
                           "accumulate", "declare"})
        cap = _int(fail, t, p, "capacity", 1, MAX_ENERGY_LEVELS - 1)
        reserve = _int(fail, t, p, "reserve", 0, cap)
        energy = Energy(capacity=cap, initial=_int(fail, t, p, "initial", reserve, cap, cap),
                        recharge=_num(fail, t, p, "recharge", 0.0, float(cap)),
                        degradation=_num(fail, t, p, "degradation", 0.0, 1.0, 0.0),
                        reserve=reserve, accumulate=_int(fail, t, p, "accumulate", 0, cap),
                        declare=_int(fail, t, p, "declare", 0, cap))
    if "sample_age" in data:
        p = ("resources", "sample_age")
        t = data["sample_age"]
        _keys(fail, t, p, {"max_age", "loss_cost"})
        age = SampleAge(max_age=_int(fail, t, p, "max_age", 1, MAX_AGE),
                        loss_cost=_num(fail, t, p, "loss_cost", 0.0, 1e6))
    return Resources(energy=energy, sample_age=age)
