"""The observed part of the state: volume, with `[resources]` energy and sample age, and with
an outcome rule the outcome counter (`lifedet.rules.counter_in_state`).

Every per-state array of the model (`informative[a, x]`, `next_volume[a, x]`, rewards, policy
rows, verifier cells) is indexed by one integer x. Without resource tables and counter x *is*
the volume. With them x enumerates the product volume × energy × age × counter, volume-major:

    x = ((v · n_energy + e) · n_age + g) · n_count + c

so the index of a state is linear in each component and the volume of x is `x // rest`.
Nothing downstream needs the decoding to be correct for its arithmetic: the model's arrays give
every successor (`next_volume`) and the accumulation kernel's rows are over the product
(`ProductKernel`); the decoding is for people (labels, report columns) and for the properties
that speak about a component (`energy_floor`, `sample_loss`).

The accumulation kernel over the product is the volume kernel with the rest of the state
moved deterministically (a new sample: age 0, counter 0; energy recharged and drawn): row x of
it is row v of the volume kernel, each next volume v′ placed at index v′ · rest + r′(x).
Memory stays linear in the number of states.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from lifedet.kernel import AccumulationKernel


@dataclass(frozen=True, eq=False)
class StateSpace:
    """Sizes of the observed components and the decoding of x."""

    capacity: int  # volume levels 0..capacity
    n_energy: int = 1  # energy levels 0..n_energy−1 (1: no energy component)
    n_age: int = 1  # ages 0..n_age−1 (1: no age component)
    reserve: int = 0  # energy floor (0 without energy)
    n_count: int = 1  # outcome counter levels 0..n_count−1, capped (1: no counter)

    @property
    def n_volume(self) -> int:
        return self.capacity + 1

    @property
    def rest(self) -> int:
        """States per volume level."""
        return self.n_energy * self.n_age * self.n_count

    @property
    def size(self) -> int:
        return self.n_volume * self.rest

    @property
    def trivial(self) -> bool:
        """True when x is the volume (no resource component)."""
        return self.rest == 1

    @property
    def has_energy(self) -> bool:
        return self.n_energy > 1

    @property
    def has_age(self) -> bool:
        return self.n_age > 1

    @property
    def has_count(self) -> bool:
        return self.n_count > 1

    def encode(self, volume, energy=0, age=0, count=0):
        return (((np.asarray(volume) * self.n_energy + np.asarray(energy)) * self.n_age + np.asarray(age))
                * self.n_count + np.asarray(count))

    @cached_property
    def volume(self) -> np.ndarray:
        return np.arange(self.size) // self.rest

    @cached_property
    def energy(self) -> np.ndarray:
        return (np.arange(self.size) // (self.n_age * self.n_count)) % self.n_energy

    @cached_property
    def age(self) -> np.ndarray:
        return (np.arange(self.size) // self.n_count) % self.n_age

    @cached_property
    def count(self) -> np.ndarray:
        """Instrument outcomes since the sample started, capped at n_count − 1."""
        return np.arange(self.size) % self.n_count

    def label(self, x: int) -> str:
        """`37`, or `v=37 e=12 age=2 outcomes=1` with resources or a counter (what a person
        reads in a trace)."""
        x = int(x)
        if self.trivial:
            return str(x)
        parts = [f"v={int(self.volume[x])}"]
        if self.has_energy:
            parts.append(f"e={int(self.energy[x])}")
        if self.has_age:
            parts.append(f"age={int(self.age[x])}")
        if self.has_count:
            parts.append(f"outcomes={int(self.count[x])}")
        return " ".join(parts)

    def words(self, x: int) -> str:
        """`volume 37`, or `volume 37, energy 5, age 2, outcomes 1` (reasons, captions)."""
        return "volume " + ", ".join(f"{k} {v}" if k != "volume" else str(v) for k, v in self.decode(x).items())

    def columns(self) -> tuple[str, ...]:
        """Names of the components beyond the volume, in index order."""
        return ((("energy",) if self.has_energy else ()) + (("age",) if self.has_age else ())
                + (("outcomes",) if self.has_count else ()))

    def decode(self, x: int) -> dict[str, int]:
        x = int(x)
        out = {"volume": int(self.volume[x])}
        if self.has_energy:
            out["energy"] = int(self.energy[x])
        if self.has_age:
            out["age"] = int(self.age[x])
        if self.has_count:
            out["outcomes"] = int(self.count[x])
        return out


@dataclass(frozen=True, eq=False)
class ProductKernel:
    """P(x′ | x, accumulate) over the product states: the volume kernel `base` on the volume,
    the rest of the state moved to `rest_next[x mod rest]` (deterministic). Same interface as
    `lifedet.kernel.AccumulationKernel` (row, probability, most_likely, cdf, dense, dot, matvec,
    sample, sample_one, edges)."""

    base: AccumulationKernel
    rest: int
    rest_next: np.ndarray = field(repr=False)  # (rest,) int64

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ProductKernel):
            return NotImplemented
        return self.rest == other.rest and self.base == other.base and \
            np.array_equal(self.rest_next, other.rest_next)

    __hash__ = None

    @property
    def kind(self) -> str:
        return self.base.kind

    @property
    def mean(self) -> float:
        return self.base.mean

    @property
    def sd(self) -> float:
        return self.base.sd

    @property
    def capacity(self) -> int:
        return self.base.capacity

    @property
    def n_volumes(self) -> int:
        """Number of observed states (rows)."""
        return self.base.n_volumes * self.rest

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_volumes, self.n_volumes)

    @property
    def nbytes(self) -> int:
        return self.base.nbytes + self.rest_next.nbytes

    def _split(self, x):
        x = np.asarray(x, dtype=np.int64)
        return x // self.rest, self.rest_next[x % self.rest]

    def row(self, x: int) -> tuple[np.ndarray, np.ndarray]:
        v, r = self._split(int(x))
        nxt, p = self.base.row(int(v))
        return nxt * self.rest + int(r), p

    def probability(self, x: int, xp: int) -> float:
        v, r = self._split(int(x))
        if int(xp) % self.rest != int(r):
            return 0.0
        return self.base.probability(int(v), int(xp) // self.rest)

    def most_likely(self, x: int) -> int:
        v, r = self._split(int(x))
        return int(self.base.most_likely(int(v))) * self.rest + int(r)

    def cdf(self, x: int) -> tuple[np.ndarray, np.ndarray]:
        v, r = self._split(int(x))
        nxt, c = self.base.cdf(int(v))
        return nxt * self.rest + int(r), c

    def dense(self) -> np.ndarray:
        """The (S, S) matrix (small models and tests): the volume matrix placed, for each rest
        r of the state, at rows r::rest and columns rest_next[r]::rest."""
        D = self.base.dense()
        K = np.zeros((self.n_volumes, self.n_volumes))
        for r in range(self.rest):
            K[r::self.rest, int(self.rest_next[r])::self.rest] = D
        return K

    def dot(self, x: int, v: np.ndarray) -> float:
        vv, r = self._split(int(x))
        col = np.asarray(v, dtype=float).reshape(self.base.n_volumes, self.rest)[:, int(r)]
        return self.base.dot(int(vv), np.ascontiguousarray(col))

    def matvec(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        if v.shape != (self.n_volumes,):
            raise ValueError(f"expected a vector of {self.n_volumes} values, got shape {v.shape}")
        cols = v.reshape(self.base.n_volumes, self.rest)
        out = np.empty((self.base.n_volumes, self.rest))
        done: dict[int, np.ndarray] = {}
        for r in range(self.rest):
            t = int(self.rest_next[r])
            if t not in done:
                done[t] = self.base.matvec(np.ascontiguousarray(cols[:, t]))
            out[:, r] = done[t]
        return out.ravel()

    def sample(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        v, r = self._split(x)
        return self.base.sample(v, u) * self.rest + r

    def sample_one(self, x: int, u: float) -> int:
        v, r = self._split(int(x))
        return int(self.base.sample_one(int(v), u)) * self.rest + int(r)

    def edges(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        v, r = self._split(xs)
        i, nv, p = self.base.edges(v)
        return i, nv * self.rest + r[i], p
