"""The mixed-observability model (MOMDP) compiled from a Mission into numpy arrays.

Conventions (every other module relies on them):

* volume levels x = 0..V (V = mission capacity), observed exactly; hidden class y in the
  mission's order (abiotic, biotic for the Orbilander). A belief is (x, b) with b a vector over y.
* actions: the instruments in mission order, then `accumulate`, then one declaration per hidden
  class (BN missions: 0–5 instruments, 6 accumulate, 7 declare abiotic, 8 declare biotic).
  Tabular missions: their observe actions, then their declarations, no accumulation.
* arrays are indexed `[a, x]` or `[a, x, y]`; `obs[a]` is (K_a, n_y) with
  `obs[a][k, y] = P(outcome k | y)`; `acc_kernel` is a `lifedet.kernel.AccumulationKernel`
  (P(x' | x) in memory linear in V: `row(x)`, `dot`, `matvec`, `sample`, `edges`, `dense()`).

Dynamics per action at volume x:

* instrument a: x' = max(x − use_a, 0), y unchanged; if `informative[a, x]` the outcome is
  drawn from `obs[a]`, otherwise the single uninformative outcome. Infeasible uses
  (x < use_a) are penalised and still consume the chamber (the authors' model).
* accumulate: x' ~ acc_kernel.row(x), and y is redrawn from the prior (a new sample), so the
  belief becomes the prior whatever it was.
* declaration: ends the episode (`terminal`) or resets to the prior at the same volume
  (`reset`, for continuing test problems such as Tiger).
"""
from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from enum import IntEnum
from functools import cached_property
from typing import Any

import numpy as np

from lifedet.errors import MissionError
from lifedet.kernel import DEFAULT_SUPPORT_SD as DEFAULT_SUPPORT_SD  # re-exported: its old home
from lifedet.kernel import AccumulationKernel, accumulation_kernel, deterministic_kernel
from lifedet.mission import Mission
from lifedet.observed import ProductKernel, StateSpace
from lifedet.rules import Allowed, Rules, allowed

FINGERPRINT_DIGITS = 12


class ActionKind(IntEnum):
    INSTRUMENT = 0
    ACCUMULATE = 1
    DECLARE = 2


@dataclass(frozen=True)
class Model:
    name: str
    hidden_states: tuple[str, ...]
    action_names: tuple[str, ...]
    kind: np.ndarray  # (A,) ActionKind values
    use: np.ndarray  # (A,) volume units consumed (0 unless an instrument)
    declares: np.ndarray  # (A,) declared class index, -1 unless a declaration
    obs: tuple[Any, ...] = field(repr=False)  # per action: (K_a, n_y) array, None unless an instrument
    informative: np.ndarray = field(repr=False)  # (A, X) bool
    feasible: np.ndarray = field(repr=False)  # (A, X) bool
    next_volume: np.ndarray = field(repr=False)  # (A, X) deterministic successor, -1 for accumulate
    acc_kernel: AccumulationKernel | ProductKernel = field(repr=False)  # P(x' | x, accumulate), O(X) memory
    prior: np.ndarray = field(repr=False)  # (n_y,)
    reward: np.ndarray = field(repr=False)  # (A, X, n_y) R(x, y, a), pre-transition state
    discount: float
    declaration: str  # 'terminal' | 'reset'
    capacity: int
    zero_likelihood: str  # the mission's rule for outcomes of probability 0 (lifedet.belief)
    obs_nodes: tuple[tuple[str, ...], ...] = ()  # per action: observed node names (for traces)
    obs_cards: tuple[tuple[int, ...], ...] = ()  # per action: their cardinalities
    likelihoods: tuple[np.ndarray, ...] = field(default=(), repr=False)  # per instrument, for reuse
    rules: Rules = field(default_factory=Rules)  # flight rules the policy must obey (lifedet.rules)
    # `[resources]` (lifedet.observed): the decoding of x, and where a step loses the sample
    states: StateSpace | None = field(default=None, repr=False)  # None: x is the volume
    ends: np.ndarray | None = field(default=None, repr=False)  # (A, X) bool, None: never
    energy_start: int = 0  # energy level an episode starts at
    powered: np.ndarray | None = field(default=None, repr=False)  # (A, X) bool, None: no energy

    @cached_property
    def space(self) -> StateSpace:
        """The observed state space (volumes only when the mission has no resources)."""
        return self.states if self.states is not None else StateSpace(capacity=self.capacity)

    @property
    def start_state(self) -> int:
        """x of an episode's start: an empty chamber, the initial energy, a new sample."""
        return int(self.space.encode(0, self.energy_start, 0))

    def ends_at(self, a: int, x: int) -> bool:
        return self.ends is not None and bool(self.ends[a, x])

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    @property
    def n_volumes(self) -> int:
        """Number of observed states x: the volume levels, times energy levels and ages with
        `[resources]` (the name predates them; every per-state array has this many rows)."""
        return self.capacity + 1 if self.states is None else self.states.size

    @property
    def n_hidden(self) -> int:
        return len(self.hidden_states)

    @property
    def instruments(self) -> np.ndarray:
        return np.flatnonzero(self.kind == ActionKind.INSTRUMENT)

    @property
    def accumulate(self) -> int:
        """Index of the accumulate action, or -1 if the mission has none."""
        idx = np.flatnonzero(self.kind == ActionKind.ACCUMULATE)
        return int(idx[0]) if len(idx) else -1

    def action_index(self, name: str) -> int:
        try:
            return self.action_names.index(name)
        except ValueError:
            raise KeyError(f"unknown action '{name}' (actions: {', '.join(self.action_names)})") from None

    def outcome_table(self, a: int, x: int) -> np.ndarray:
        """P(outcome | y) for action a at volume x: the instrument's table if informative, else a
        single certain outcome (accumulate, declarations, uninformative uses)."""
        if self.kind[a] == ActionKind.INSTRUMENT and self.informative[a, x]:
            return self.obs[a]
        return np.ones((1, self.n_hidden))

    def outcome_label(self, a: int, k: int) -> str:
        """Human-readable outcome, e.g. `o5=12, o7=3` (0-based bin indices)."""
        if self.kind[a] != ActionKind.INSTRUMENT or not self.obs_nodes:
            return "-"
        vals = np.unravel_index(int(k), self.obs_cards[a])
        return ", ".join(f"{n}={int(v)}" for n, v in zip(self.obs_nodes[a], vals))

    @cached_property
    def allowed(self) -> Allowed:
        """Where the rules allow each action (`lifedet.rules.allowed`): every action everywhere
        without rules."""
        return allowed(self.rules, self.action_names, self.declares)

    @cached_property
    def fingerprint(self) -> str:
        return fingerprint(self)


def build_model(mission: Mission, likelihoods: tuple[np.ndarray, ...] | None = None, *,
                cache: bool = True) -> Model:
    """Compile a Mission. `likelihoods` (from a model of the same network) skips the pgmpy step,
    e.g. when only λ or the accumulation rate changes. Without them, a bayesnet mission's
    likelihoods come from the compiled-model cache (`lifedet.modelcache`) when it holds a valid
    entry, else from pgmpy (and are stored); `cache=False`, `--no-cache`, LIFEDET_NO_CACHE=1
    or `lifedet.modelcache.disabled()` bypass it. A mission whose model cannot fit in this
    machine's available memory is refused first (`check_fits`: MissionError on
    `chamber.capacity`), before anything is allocated or inferred."""
    check_fits(mission)
    if likelihoods is None and cache and mission.kind == "bayesnet":
        from lifedet import modelcache

        if modelcache.enabled():
            return modelcache.cached_model(mission, build_model)
    if likelihoods is None:
        from lifedet.bayesnet import instrument_likelihoods
        likelihoods = instrument_likelihoods(mission)
    if len(likelihoods) != len(mission.instruments):
        raise ValueError("likelihoods do not match the mission's instruments")
    if mission.kind == "tabular":
        return _build_tabular(mission, likelihoods)
    return _build_bayesnet(mission, likelihoods)


def _build_bayesnet(m: Mission, liks: tuple[np.ndarray, ...]) -> Model:
    from lifedet.bayesnet import outcome_cards

    V, ny = m.capacity, len(m.hidden_states)
    ni = len(m.instruments)
    names = tuple(i.name for i in m.instruments) + ("accumulate",) + tuple(d.name for d in m.declarations)
    A = len(names)
    kind = np.array([ActionKind.INSTRUMENT] * ni + [ActionKind.ACCUMULATE]
                    + [ActionKind.DECLARE] * len(m.declarations), dtype=np.int64)
    use = np.array([i.use for i in m.instruments] + [0] * (A - ni), dtype=np.int64)
    declares = np.array([-1] * (ni + 1) + [d.declares for d in m.declarations], dtype=np.int64)
    acc = m.accumulation
    vkernel = accumulation_kernel(V, acc.rate, acc.sd_fraction, acc.kernel, acc.support_sd)
    res = m.resources
    space = StateSpace(capacity=V, n_energy=res.energy.levels if res.energy else 1,
                       n_age=res.sample_age.levels if res.sample_age else 1,
                       reserve=res.energy.reserve if res.energy else 0, n_count=m.counter_levels)
    X = space.size
    x = space.volume  # the volume of every observed state (x itself without resources)

    feasible = np.ones((A, X), dtype=bool)
    feasible[:ni] = x[None, :] >= use[:ni, None]
    informative = np.zeros((A, X), dtype=bool)
    if m.choices.informative == "feasible":
        informative[:ni] = feasible[:ni]
    else:  # 'post_volume': the authors' rule, informative only if x - use >= use
        informative[:ni] = (x[None, :] - use[:ni, None]) >= use[:ni, None]

    next_volume = np.tile(np.arange(X), (A, 1))
    next_volume[:ni] = np.maximum(x[None, :] - use[:ni, None], 0)
    next_volume[ni] = -1
    ends = powered = None
    kernel: AccumulationKernel | ProductKernel = vkernel
    if not space.trivial:
        feasible, informative, next_volume, ends, powered, kernel = _resource_dynamics(
            m, space, vkernel, feasible, informative, next_volume)

    rw = m.reward
    reward = np.zeros((A, X, ny))
    if rw.running_cost == "current_volume":
        run = -(1.0 - rw.lam) * x / V
        reward[: ni + 1] = run[None, :, None]
    else:  # 'volume_used'
        reward[:ni] = (-(1.0 - rw.lam) * use[:ni] / V)[:, None, None]
    for j, d in enumerate(m.declarations):
        a = ni + 1 + j
        r = np.full(ny, -rw.lam)
        r[d.declares] = -rw.tau * rw.lam if d.declares == 0 else 0.0
        reward[a] = r[None, :]
    if ends is not None:  # a sample lost to age: its own cost on top of the run's
        reward[ends] += -res.sample_age.loss_cost * rw.lam
    reward[~feasible] = rw.infeasible_penalty  # accumulation is always feasible

    obs = tuple(liks) + (None,) * (A - ni)
    nodes = tuple(i.observes for i in m.instruments) + ((),) * (A - ni)
    cards = tuple(outcome_cards(m, i) for i in range(ni)) + ((),) * (A - ni)
    return Model(name=m.name, hidden_states=m.hidden_states, action_names=names, kind=kind,
                 use=use, declares=declares, obs=obs, informative=informative,
                 feasible=feasible, next_volume=next_volume, acc_kernel=kernel,
                 prior=m.prior.copy(), reward=reward, discount=m.discount,
                 declaration=m.choices.declaration, capacity=V,
                 zero_likelihood=m.choices.zero_likelihood, obs_nodes=nodes,
                 obs_cards=cards, likelihoods=tuple(liks), rules=m.rules,
                 states=None if space.trivial else space, ends=ends, powered=powered,
                 energy_start=res.energy.initial if res.energy else 0)


def _resource_dynamics(m: Mission, space: StateSpace, vkernel: AccumulationKernel,
                       feasible: np.ndarray, informative: np.ndarray, next_volume: np.ndarray):
    """Energy, age and the outcome counter over the product states (`lifedet.resources` states
    the rules): the chamber's masks and successors, with energy drawn, ages advanced, outcomes
    counted and the sample-loss mask."""
    res = m.resources
    ni = len(m.instruments)
    A, X = feasible.shape
    e, g = space.energy, space.age
    draw = np.zeros(A, dtype=np.int64)
    e_next = np.broadcast_to(e, (A, X)).copy()
    powered = None
    if res.energy is not None:
        en = res.energy
        draw[:ni] = [i.energy for i in m.instruments]
        draw[ni] = en.accumulate
        draw[ni + 1:] = en.declare
        avail = np.minimum(e + en.recharge_units, en.capacity)
        powered = avail[None, :] - draw[:, None] >= en.reserve
        powered[ni] = True  # the pump always runs (resources.py)
        feasible = feasible & powered
        informative = informative & powered
        e_next = np.maximum(avail[None, :] - draw[:, None], 0)
    g_next = np.zeros((A, X), dtype=np.int64)
    ends = None
    if res.sample_age is not None:
        g_next[:ni] = g[None, :] + 1
        ends = np.zeros((A, X), dtype=bool)
        ends[:ni] = g[None, :] >= res.sample_age.max_age
        g_next[ends] = 0
    # the outcome counter: up (capped) after an informative run, kept after an uninformative
    # one, 0 for a new sample (accumulation, declaration, a lost run) — `rules.counter_next`
    c_next = np.zeros((A, X), dtype=np.int64)
    c_next[:ni] = np.where(informative[:ni], np.minimum(space.count + 1, space.n_count - 1), space.count)
    if ends is not None:
        c_next[ends] = 0
    vol = np.where(next_volume >= 0, next_volume, 0)
    vol = np.where(np.arange(A)[:, None] < ni, vol, space.volume[None, :])
    next_volume = space.encode(vol, e_next, g_next, c_next).astype(np.int64)
    next_volume[ni] = -1
    # accumulation: volume from the kernel, energy recharged and drawn, a new sample (age 0)
    r = np.arange(space.rest)
    rest_next = space.encode(0, e_next[ni][r], 0).astype(np.int64)  # x = r has volume 0
    return (feasible, informative, next_volume, ends, powered,
            ProductKernel(vkernel, space.rest, rest_next))


def _build_tabular(m: Mission, liks: tuple[np.ndarray, ...]) -> Model:
    ni, nd = len(m.instruments), len(m.declarations)
    names = tuple(i.name for i in m.instruments) + tuple(d.name for d in m.declarations)
    kind = np.array([ActionKind.INSTRUMENT] * ni + [ActionKind.DECLARE] * nd, dtype=np.int64)
    A = ni + nd
    reward = np.stack([np.asarray(r) for r in [i.reward for i in m.instruments] + [d.reward for d in m.declarations]])
    return Model(name=m.name, hidden_states=m.hidden_states, action_names=names, kind=kind,
                 use=np.zeros(A, dtype=np.int64),
                 declares=np.array([-1] * ni + [d.declares for d in m.declarations], dtype=np.int64),
                 obs=tuple(liks) + (None,) * nd, informative=np.array([[True]] * ni + [[False]] * nd),
                 feasible=np.ones((A, 1), dtype=bool), next_volume=np.zeros((A, 1), dtype=np.int64),
                 acc_kernel=deterministic_kernel(0, 0), prior=m.prior.copy(), reward=reward[:, None, :],
                 discount=m.discount, declaration=m.choices.declaration, capacity=0,
                 zero_likelihood=m.choices.zero_likelihood,
                 obs_nodes=tuple(("outcome",) for _ in range(ni)) + ((),) * nd,
                 obs_cards=tuple((len(i.outcomes),) for i in m.instruments) + ((),) * nd,
                 likelihoods=tuple(liks), rules=m.rules)


# ---------------------------------------------------------------------------------------------
# size before building

# What building and solving a model adds to its arrays (measured with `/usr/bin/time -v` on
# `lifedet solve --precision 1e-3` of the default mission at capacities 10,000 and 40,000: peak
# RSS grows by 1.69 KB per volume level, against the estimate's 1.85 KB): the solvers' initial
# bound tables (blind policies, the fast informed bound and its iterates: float64 tables of
# A × X × n_y, up to 7 alive at once) and SARSOP's per-level bounds (envelope and hull objects).
WORKING_TABLES = 7
WORKING_BYTES_PER_LEVEL = 600
# A model may take at most this share of the memory available: the rest is for the operating
# system and the other jobs of a shared machine, and for the estimate's own error.
MEMORY_SHARE = 0.5


def available_memory() -> int | None:
    """Bytes a new allocation can get without swapping: /proc/meminfo `MemAvailable`, else the
    free physical pages (`os.sysconf`); None where neither is known."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def estimate_model_bytes(mission: Mission) -> dict[str, int]:
    """Bytes the model of `mission` needs, from the mission alone (nothing is allocated):
    `arrays` — the per-volume arrays (informative, feasible, next volume: A × X; rewards:
    A × X × n_y), the likelihood tables (outcomes × n_y per instrument) and the kernel
    (a normaliser per level, the base weights of its support); `working` — what building and
    using it adds per level (build temporaries, the solvers' initial bound tables and
    per-level bounds), measured; `total` — their sum."""
    X = mission.n_states
    A = len(mission.instruments) + len(mission.declarations) + int(mission.accumulation is not None)
    ny = len(mission.hidden_states)
    per_volume = A * X * (1 + 1 + 8 + 8 * ny)  # informative, feasible, next_volume, reward
    tables = 0
    for inst in mission.instruments:
        outcomes = 1
        for name in inst.observes:
            node = mission.nodes.get(name) if mission.nodes else None
            outcomes *= int(node.card) if node is not None else 1
        tables += 8 * ny * outcomes
    kernel = 8 * X
    acc = mission.accumulation
    if acc is not None:
        sd = acc.sd_fraction * acc.rate * mission.capacity
        kernel += 16 * int(min(X, 2 * acc.support_sd * sd + 2))
    arrays = per_volume + tables + kernel
    working = X * (WORKING_TABLES * 8 * A * ny + WORKING_BYTES_PER_LEVEL)
    return {"arrays": arrays, "working": working, "total": arrays + working}


def _size(n: float) -> str:
    for unit, scale in (("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MiB", 2 ** 20), ("KiB", 2 ** 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} B"


def check_fits(mission: Mission, available: int | None = None) -> None:
    """Refuse (MissionError on `chamber.capacity`, exit 2) a mission whose model, built and
    solved, would take more than `MEMORY_SHARE` of the memory available here — before anything
    is allocated or inferred. `available` overrides the machine's number (tests)."""
    if mission.kind != "bayesnet":
        return
    need = estimate_model_bytes(mission)
    have = available_memory() if available is None else available
    if have is None or need["total"] <= MEMORY_SHARE * have:
        return
    from lifedet.tomlsource import line_of

    X, A = mission.n_states, len(mission.instruments) + len(mission.declarations) + 1
    states = f"{X} volume levels" if X == mission.n_volumes else \
        f"{X} observed states ({mission.n_volumes} volume levels × {mission.resources.describe()})"
    raise MissionError(
        mission.source, "chamber.capacity",
        f"a model of capacity {mission.capacity} does not fit in memory: it needs an estimated "
        f"{_size(need['total'])} ({states} × {A} actions × {len(mission.hidden_states)} "
        f"hidden classes: {_size(need['arrays'])} of model arrays, {_size(need['working'])} to "
        f"build and solve it); this machine has {_size(have)} available and a model may use "
        f"at most {MEMORY_SHARE:.0%} of it. Use a coarser volume unit (a smaller capacity, "
        f"every instrument's use scaled with it)",
        line_of(mission.text, ("chamber", "capacity")))


# ---------------------------------------------------------------------------------------------
# fingerprint


_CANON_CHUNK = 1 << 16  # entries formatted at a time: the hash streams, memory stays bounded
_ZERO = f"{0.0:.{FINGERPRINT_DIGITS - 1}e}"


def _canon_chunks(a: np.ndarray) -> Iterator[bytes]:
    """The canonical text of an array in pieces: the shape, then every entry (floats to 12
    significant digits) separated by commas. Hashing the pieces in order equals hashing their
    concatenation, `_canon(a)`."""
    a = np.asarray(a)
    yield f"{a.dtype.kind}{a.shape}".encode()
    flat = a.ravel()
    for s in range(0, flat.size, _CANON_CHUNK):
        part = flat[s: s + _CANON_CHUNK]
        if a.dtype.kind == "f":
            # subnormals (e.g. far Normal tails) cannot carry 12 digits and may be flushed to
            # zero on another machine: count them as 0; + 0.0 maps -0.0 to 0.0
            vals = (np.where(np.abs(part) < 1e-300, 0.0, part) + 0.0).tolist()
            text = ",".join(f"{v:.{FINGERPRINT_DIGITS - 1}e}" for v in vals)
        else:
            text = ",".join(str(int(v)) for v in part.tolist())
        yield (("," if s else "") + text).encode()


def _canon(a: np.ndarray) -> bytes:
    return b"".join(_canon_chunks(a))


def _kernel_chunks(k: AccumulationKernel) -> Iterator[bytes]:
    """The kernel's canonical text. Up to `lifedet.kernel.EXACT_LEVELS` volume levels: that of
    the dense (V+1)² matrix, streamed row by row (runs of zeros written as repeated text, each
    distinct probability formatted once), so every fingerprint of a model the dense matrix
    served is unchanged. Beyond, the dense text would be ≥ 75 MB to hash on every command
    (18 bytes per entry), so the parameters and base weights are hashed instead: they determine
    every entry (the normalisers are sums of the base weights)."""
    if not k.exact:
        yield f"acc-kernel-band;{k.kind};V={k.capacity};lo={k.lo};".encode()
        yield from _canon_chunks(k.base)
        return
    X = k.n_volumes
    yield f"f{(X, X)}".encode()
    zero_sep, sep_zero = _ZERO + ",", "," + _ZERO
    lengths = k.lengths(np.arange(X))
    own = k._own_scale(lengths)
    texts: dict[float, list[str]] = {}  # base[j] / norm, formatted, per normaliser

    def fmt(p: np.ndarray) -> list[str]:
        vals = (np.where(np.abs(p) < 1e-300, 0.0, p) + 0.0).tolist()
        return [f"{v:.{FINGERPRINT_DIGITS - 1}e}" for v in vals]

    for x in range(X):
        nxt, p = k.row(x)
        n = len(p)
        if lengths[x] <= 0 or own[x]:
            tok = fmt(p)
        else:
            key = float(k.norm[x])
            tok = texts.get(key, [])
            if len(tok) < n:
                tok = texts[key] = fmt(p)
            tok = tok[:n]
        text = zero_sep * int(nxt[0]) + ",".join(tok) + sep_zero * (X - 1 - int(nxt[-1]))
        yield (("," if x else "") + text).encode()


def fingerprint(model: Model) -> str:
    """sha256 over the model's arrays, floats rounded to 12 significant digits, so that a scipy
    or pgmpy upgrade (last-bit differences) almost never changes it. (Rounding cannot make that
    certain: a value sitting on a 12th-digit boundary can still flip.) Names are not hashed:
    the fingerprint identifies the decision problem, not its labels. The kernel is hashed as
    its dense matrix up to `lifedet.kernel.EXACT_LEVELS` volume levels, by its base weights
    beyond (`_kernel_chunks`)."""
    h = hashlib.sha256()
    h.update(f"lifedet-model-v1;{model.n_hidden};{model.declaration};".encode())
    if model.zero_likelihood != "keep_belief":  # the default is not hashed (older fingerprints stay valid)
        h.update(f"zero_likelihood={model.zero_likelihood};".encode())
    if model.rules:  # absent rules are not hashed (the fingerprints of rule-free models stay)
        h.update(f"rules={model.rules.to_json()};".encode())
    if model.states is not None:  # nor are absent resources
        sp = model.states
        count = f"x{sp.n_count}" if sp.has_count else ""  # absent: fingerprints of resource models stay
        h.update(f"states={sp.n_volume}x{sp.n_energy}x{sp.n_age}{count};reserve={sp.reserve};"
                 f"start={model.energy_start};".encode())
        if model.ends is not None:
            h.update(_canon(model.ends.astype(np.int64)))
    h.update(_canon(np.array([model.discount])))
    for arr in (model.kind, model.use, model.declares, model.informative.astype(np.int64),
                model.feasible.astype(np.int64), model.next_volume, model.acc_kernel,
                model.prior, model.reward):
        if isinstance(arr, ProductKernel):
            h.update(_canon(arr.rest_next))
            arr = arr.base
        chunks = _kernel_chunks(arr) if isinstance(arr, AccumulationKernel) else _canon_chunks(arr)
        for c in chunks:
            h.update(c)
    for o in model.obs:
        h.update(b"none" if o is None else _canon(o))
    return h.hexdigest()
