"""The mission's threshold Concept of Operations (ConOps), the paper's baseline.

Two variants (mission key `choices.conops`; `VARIANTS`):

* `algorithm1` — the paper's Algorithm 1. Accumulate until the chamber is full (x = V); then run
  the instruments in mission order while the next one fits (use ≤ x), updating the belief after
  each; after each instrument, declare biotic if b ≥ T_biotic or abiotic if b ≤ T_abiotic;
  when the sequence ends (or the next instrument does not fit) without a declaration, accumulate
  again. After a declaration (the rollout resets the sample in place) a new cycle starts with
  accumulation. Thresholds are checked only after an instrument's update, as in Phase 4.
* `authors` — the authors' coded `conops_orbiter` (docs/model.md §8.2): refill only to
  S = Σ use of the first five instruments (12 units), run a1…a5 (never the nanopore) with a
  strict volume test use < x, declare on a belief that lags one observation (the belief at the
  start of the previous step; the prior after a reset and at the start), and fall back to
  accumulation after a5 or when the next instrument does not fit.

With `[resources]` (x is then a product state, `lifedet.observed`) Algorithm 1 reads the
volume of x, and two steps extend it: in Phase 2 an instrument the battery cannot power
(`model.powered`) is skipped like one that was never in the sequence, and at the age limit
(the next run would lose the sample) it declares the more probable class (biotic on a tie at
b = ½ is not possible: b ≥ ½ declares biotic) — a declaration that cannot be powered is not
made, and the cycle goes on. Without resources these steps never fire. The authors' variant
reads the volume of x and is otherwise unchanged (their code has no resources).

Each variant is a controller for `lifedet.simulate.rollout` (vectorised, with per-episode state
owned by the run) and has a scalar twin (`scalar()`) written as the plain state machine; the
reference loop uses the twin, so the two implementations check each other.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lifedet.errors import InputError
from lifedet.mission import CONOPS_VARIANTS
from lifedet.model import ActionKind, Model

VARIANTS = CONOPS_VARIANTS  # the mission key `choices.conops` names one of them
DEFAULT_T_BIOTIC, DEFAULT_T_ABIOTIC = 0.999, 0.001  # the authors' stored sweep config (docs/model.md §8)
AUTHORS_SEQUENCE = 5  # the coded sequence a1..a5: the nanopore (a6) is never used


@dataclass(frozen=True)
class _Actions:
    """Action indices the ConOps needs, read from the model's conventions."""

    instruments: tuple[int, ...]
    use: tuple[int, ...]
    accumulate: int
    declare_abiotic: int
    declare_biotic: int
    capacity: int
    volume: np.ndarray  # (X,) volume of each observed state (x itself without resources)
    powered: np.ndarray | None = None  # (A, X): the battery can power the action
    age: np.ndarray | None = None  # (X,) sample age, with the age limit below
    max_age: int = 0

    def can(self, a: int, x: int) -> bool:
        return self.powered is None or bool(self.powered[a, x])

    def at_limit(self, x: int) -> bool:
        return self.age is not None and int(self.age[x]) >= self.max_age


def _actions(model: Model) -> _Actions:
    acc = model.accumulate
    if acc < 0 or model.n_hidden != 2:
        raise InputError(f"{model.name}: the ConOps needs a bayesnet mission with accumulation "
                         "and two hidden classes")
    decl = {int(model.declares[a]): int(a) for a in np.flatnonzero(model.kind == ActionKind.DECLARE)}
    inst = tuple(int(a) for a in model.instruments)
    sp = model.space
    return _Actions(instruments=inst, use=tuple(int(model.use[a]) for a in inst), accumulate=acc,
                    declare_abiotic=decl[0], declare_biotic=decl[1], capacity=model.capacity,
                    volume=sp.volume, powered=model.powered,
                    age=sp.age if sp.has_age else None, max_age=sp.n_age - 1)


def _check_thresholds(t_biotic: float, t_abiotic: float) -> None:
    for name, v in (("t_biotic", t_biotic), ("t_abiotic", t_abiotic)):
        if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
            raise InputError(f"ConOps threshold {name}: expected a probability in [0, 1], got {v!r}")
    if not t_abiotic < t_biotic:
        raise InputError(f"ConOps thresholds: t_abiotic ({t_abiotic}) must be below t_biotic "
                         f"({t_biotic})")


def conops(model: Model, variant: str = "algorithm1", t_biotic: float = DEFAULT_T_BIOTIC,
           t_abiotic: float = DEFAULT_T_ABIOTIC):
    """The ConOps controller of `variant` for `model`."""
    _check_thresholds(t_biotic, t_abiotic)
    acts = _actions(model)
    if variant == "algorithm1":
        return Algorithm1(acts, float(t_biotic), float(t_abiotic), float(model.prior[1]))
    if variant == "authors":
        return AuthorsConOps(acts, float(t_biotic), float(t_abiotic), float(model.prior[1]))
    raise InputError(f"ConOps variant: expected one of {', '.join(VARIANTS)}, got '{variant}'")


# ---------------------------------------------------------------------------------------------
# Algorithm 1


@dataclass
class _A1State:
    running: np.ndarray  # bool: in the instrument phase (else accumulating)
    nxt: np.ndarray  # index into the instrument sequence of the next one to run


@dataclass(frozen=True)
class Algorithm1:
    acts: _Actions
    t_biotic: float
    t_abiotic: float
    prior_b: float

    @property
    def label(self) -> str:
        return f"ConOps Algorithm 1 (T_biotic {self.t_biotic:g}, T_abiotic {self.t_abiotic:g})"

    def begin(self, n: int) -> _A1State:
        return _A1State(running=np.zeros(n, dtype=bool), nxt=np.zeros(n, dtype=np.int64))

    def decide(self, s: _A1State, x: np.ndarray, b: np.ndarray) -> np.ndarray:
        A = self.acts
        v = A.volume[x]
        a = np.full(len(x), A.accumulate, dtype=np.int64)
        checked = s.running & (s.nxt > 0)  # an instrument of this cycle has updated b
        bio = checked & (b >= self.t_biotic)
        abio = checked & ~bio & (b <= self.t_abiotic)
        if A.age is not None:  # the next run would lose the sample: declare the likelier class
            limit = checked & ~bio & ~abio & (A.age[x] >= A.max_age)
            bio |= limit & (b >= 0.5)
            abio |= limit & (b < 0.5)
        if A.powered is not None:  # a declaration the battery cannot power is not made
            bio &= A.powered[A.declare_biotic, x]
            abio &= A.powered[A.declare_abiotic, x]
        a[bio], a[abio] = A.declare_biotic, A.declare_abiotic
        dec = bio | abio
        s.running[dec], s.nxt[dec] = False, 0
        full = ~dec & ~s.running & (v >= A.capacity)
        s.running[full], s.nxt[full] = True, 0
        run = ~dec & s.running
        n_inst = len(A.instruments)
        inst, use = np.asarray(A.instruments), np.asarray(A.use)
        if A.powered is not None:  # skip the instruments the battery cannot power
            for _ in range(n_inst):
                j = np.minimum(s.nxt, n_inst - 1)
                skip = run & (s.nxt < n_inst) & (use[j] <= v) & ~A.powered[inst[j], x]
                if not skip.any():
                    break
                s.nxt[skip] += 1
        j = np.minimum(s.nxt, n_inst - 1)
        ok = run & (s.nxt < n_inst) & (use[j] <= v)
        a[ok] = inst[j[ok]]
        s.nxt[ok] += 1
        stop = run & ~ok  # sequence over or the next instrument does not fit: accumulate again
        s.running[stop], s.nxt[stop] = False, 0
        return a

    def scalar(self) -> "Algorithm1Scalar":
        return Algorithm1Scalar(self)


class Algorithm1Scalar:
    """Algorithm 1 for one episode, as a plain state machine."""

    def __init__(self, c: Algorithm1):
        self.c, self.running, self.nxt = c, False, 0

    def act(self, x: int, b: float) -> int:
        A = self.c.acts
        v = int(A.volume[x])
        if self.running and self.nxt > 0:  # Phase 4: decision after an update
            bio, abio = b >= self.c.t_biotic, b <= self.c.t_abiotic
            if not (bio or abio) and A.at_limit(x):  # the age limit: the likelier class
                bio, abio = b >= 0.5, b < 0.5
            if bio and A.can(A.declare_biotic, x):
                self.running, self.nxt = False, 0
                return A.declare_biotic
            if abio and A.can(A.declare_abiotic, x):
                self.running, self.nxt = False, 0
                return A.declare_abiotic
        if not self.running:  # Phase 1: accumulate to full
            if v < A.capacity:
                return A.accumulate
            self.running, self.nxt = True, 0
        while self.nxt < len(A.instruments) and A.use[self.nxt] <= v and \
                not A.can(A.instruments[self.nxt], x):  # skip what the battery cannot power
            self.nxt += 1
        if self.nxt < len(A.instruments) and A.use[self.nxt] <= v:  # Phase 2: next instrument
            self.nxt += 1
            return A.instruments[self.nxt - 1]
        self.running, self.nxt = False, 0
        return A.accumulate


# ---------------------------------------------------------------------------------------------
# the authors' coded variant


@dataclass
class _AuthorsState:
    mode_acc: np.ndarray  # bool
    prev: np.ndarray  # instruments of the sequence run so far
    lag: np.ndarray  # belief at the start of the previous step (the prior after a reset)


@dataclass(frozen=True)
class AuthorsConOps:
    acts: _Actions
    t_biotic: float
    t_abiotic: float
    prior_b: float

    @property
    def label(self) -> str:
        return f"ConOps authors' code (T_biotic {self.t_biotic:g}, T_abiotic {self.t_abiotic:g})"

    @property
    def sequence(self) -> int:
        return min(AUTHORS_SEQUENCE, len(self.acts.instruments))

    @property
    def refill(self) -> int:
        return int(sum(self.acts.use[: self.sequence]))

    def begin(self, n: int) -> _AuthorsState:
        return _AuthorsState(mode_acc=np.ones(n, dtype=bool), prev=np.zeros(n, dtype=np.int64),
                             lag=np.full(n, self.prior_b))

    def decide(self, s: _AuthorsState, x: np.ndarray, b: np.ndarray) -> np.ndarray:
        A = self.acts
        L = s.lag.copy()
        s.lag[:] = b
        a = np.full(len(x), A.accumulate, dtype=np.int64)
        bio = L >= self.t_biotic
        abio = ~bio & (L <= self.t_abiotic)
        a[bio], a[abio] = A.declare_biotic, A.declare_abiotic
        dec = bio | abio
        v = A.volume[x]
        mode = s.mode_acc.copy()
        start = ~dec & mode & (v >= self.refill)  # else stay accumulating
        a[start] = A.instruments[0]
        seq = ~dec & ~mode
        inst, use = np.asarray(A.instruments), np.asarray(A.use)
        j = np.minimum(s.prev, len(inst) - 1)  # a_{prev+1}, 0-based
        ok = seq & (s.prev < self.sequence) & (use[j] < v)  # strict, as coded
        a[ok] = inst[j[ok]]
        back = seq & ~ok
        s.mode_acc[dec | back], s.prev[dec | back] = True, 0
        s.mode_acc[start], s.prev[start] = False, 1
        s.prev[ok] += 1
        s.lag[dec] = self.prior_b  # the rollout resets the sample: the next read is the prior
        return a

    def scalar(self) -> "AuthorsScalar":
        return AuthorsScalar(self)


class AuthorsScalar:
    """`conops_orbiter` for one episode, with the rollout's one-step-lagged belief."""

    def __init__(self, c: AuthorsConOps):
        self.c, self.mode_acc, self.prev, self.lag = c, True, 0, c.prior_b

    def act(self, x: int, b: float) -> int:
        A, c = self.c.acts, self.c
        L, self.lag = self.lag, b
        if L >= c.t_biotic or L <= c.t_abiotic:
            self.mode_acc, self.prev, self.lag = True, 0, c.prior_b
            return A.declare_biotic if L >= c.t_biotic else A.declare_abiotic
        v = int(A.volume[x])
        if self.mode_acc:
            if v < c.refill:
                return A.accumulate
            self.mode_acc, self.prev = False, 1
            return A.instruments[0]
        if self.prev < c.sequence and A.use[self.prev] < v:
            self.prev += 1
            return A.instruments[self.prev - 1]
        self.mode_acc, self.prev = True, 0
        return A.accumulate
