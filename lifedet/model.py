"""The mixed-observability model (MOMDP) compiled from a Mission into numpy arrays.

Conventions (every other module relies on them):

* volume levels x = 0..V (V = mission capacity), observed exactly; hidden class y in the
  mission's order (abiotic, biotic for the Orbilander). A belief is (x, b) with b a vector over y.
* actions: the instruments in mission order, then `accumulate`, then one declaration per hidden
  class (BN missions: 0–5 instruments, 6 accumulate, 7 declare abiotic, 8 declare biotic).
  Tabular missions: their observe actions, then their declarations, no accumulation.
* arrays are indexed `[a, x]` or `[a, x, y]`; `acc_kernel[x, x']`; `obs[a]` is (K_a, n_y) with
  `obs[a][k, y] = P(outcome k | y)`.

Dynamics per action at volume x:

* instrument a: x' = max(x − use_a, 0), y unchanged; if `informative[a, x]` the outcome is
  drawn from `obs[a]`, otherwise the single uninformative outcome. Infeasible uses
  (x < use_a) are penalised and still consume the chamber (the authors' model).
* accumulate: x' ~ acc_kernel[x], and y is redrawn from the prior (a new sample), so the
  belief becomes the prior whatever it was.
* declaration: ends the episode (`terminal`) or resets to the prior at the same volume
  (`reset`, for continuing test problems such as Tiger).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from enum import IntEnum
from functools import cached_property
from typing import Any

import numpy as np

from lifedet.mission import Mission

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
    acc_kernel: np.ndarray = field(repr=False)  # (X, X) P(x' | x, accumulate)
    prior: np.ndarray = field(repr=False)  # (n_y,)
    reward: np.ndarray = field(repr=False)  # (A, X, n_y) R(x, y, a), pre-transition state
    discount: float
    declaration: str  # 'terminal' | 'reset'
    capacity: int
    zero_likelihood: str  # the mission's rule for outcomes of probability 0 (lifedet.belief)
    obs_nodes: tuple[tuple[str, ...], ...] = ()  # per action: observed node names (for traces)
    obs_cards: tuple[tuple[int, ...], ...] = ()  # per action: their cardinalities
    likelihoods: tuple[np.ndarray, ...] = field(default=(), repr=False)  # per instrument, for reuse

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    @property
    def n_volumes(self) -> int:
        return self.capacity + 1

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
    def fingerprint(self) -> str:
        return fingerprint(self)


def build_model(mission: Mission, likelihoods: tuple[np.ndarray, ...] | None = None, *,
                cache: bool = True) -> Model:
    """Compile a Mission. `likelihoods` (from a model of the same network) skips the pgmpy step,
    e.g. when only λ or the accumulation rate changes. Without them, a bayesnet mission's
    likelihoods come from the compiled-model cache (`lifedet.modelcache`) when it holds a valid
    entry, else from pgmpy (and are stored); `cache=False`, `--no-cache`, LIFEDET_NO_CACHE=1
    or `lifedet.modelcache.disabled()` bypass it."""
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

    V, X, ny = m.capacity, m.capacity + 1, len(m.hidden_states)
    ni = len(m.instruments)
    names = tuple(i.name for i in m.instruments) + ("accumulate",) + tuple(d.name for d in m.declarations)
    A = len(names)
    kind = np.array([ActionKind.INSTRUMENT] * ni + [ActionKind.ACCUMULATE]
                    + [ActionKind.DECLARE] * len(m.declarations), dtype=np.int64)
    use = np.array([i.use for i in m.instruments] + [0] * (A - ni), dtype=np.int64)
    declares = np.array([-1] * (ni + 1) + [d.declares for d in m.declarations], dtype=np.int64)
    x = np.arange(X)

    feasible = np.ones((A, X), dtype=bool)
    feasible[:ni] = x[None, :] >= use[:ni, None]
    informative = np.zeros((A, X), dtype=bool)
    if m.choices.informative == "feasible":
        informative[:ni] = feasible[:ni]
    else:  # 'post_volume': the authors' rule, informative only if x - use >= use
        informative[:ni] = (x[None, :] - use[:ni, None]) >= use[:ni, None]

    next_volume = np.tile(x, (A, 1))
    next_volume[:ni] = np.maximum(x[None, :] - use[:ni, None], 0)
    next_volume[ni] = -1

    acc = m.accumulation
    kernel = accumulation_kernel(V, acc.rate, acc.sd_fraction, acc.kernel, acc.support_sd)

    rw = m.reward
    reward = np.zeros((A, X, ny))
    if rw.running_cost == "current_volume":
        run = -(1.0 - rw.lam) * x / V
        reward[: ni + 1] = run[None, :, None]
    else:  # 'volume_used'
        reward[:ni] = (-(1.0 - rw.lam) * use[:ni] / V)[:, None, None]
    reward[:ni][~feasible[:ni]] = rw.infeasible_penalty
    for j, d in enumerate(m.declarations):
        a = ni + 1 + j
        r = np.full(ny, -rw.lam)
        r[d.declares] = -rw.tau * rw.lam if d.declares == 0 else 0.0
        reward[a] = r[None, :]

    obs = tuple(liks) + (None,) * (A - ni)
    nodes = tuple(i.observes for i in m.instruments) + ((),) * (A - ni)
    cards = tuple(outcome_cards(m, i) for i in range(ni)) + ((),) * (A - ni)
    return Model(name=m.name, hidden_states=m.hidden_states, action_names=names, kind=kind,
                 use=use, declares=declares, obs=obs, informative=informative,
                 feasible=feasible, next_volume=next_volume, acc_kernel=kernel,
                 prior=m.prior.copy(), reward=reward, discount=m.discount,
                 declaration=m.choices.declaration, capacity=V,
                 zero_likelihood=m.choices.zero_likelihood, obs_nodes=nodes,
                 obs_cards=cards, likelihoods=tuple(liks))


def _build_tabular(m: Mission, liks: tuple[np.ndarray, ...]) -> Model:
    ni, nd = len(m.instruments), len(m.declarations)
    names = tuple(i.name for i in m.instruments) + tuple(d.name for d in m.declarations)
    kind = np.array([ActionKind.INSTRUMENT] * ni + [ActionKind.DECLARE] * nd, dtype=np.int64)
    A = ni + nd
    reward = np.stack([i.reward for i in m.instruments] + [d.reward for d in m.declarations])
    return Model(name=m.name, hidden_states=m.hidden_states, action_names=names, kind=kind,
                 use=np.zeros(A, dtype=np.int64),
                 declares=np.array([-1] * ni + [d.declares for d in m.declarations], dtype=np.int64),
                 obs=tuple(liks) + (None,) * nd, informative=np.array([[True]] * ni + [[False]] * nd),
                 feasible=np.ones((A, 1), dtype=bool), next_volume=np.zeros((A, 1), dtype=np.int64),
                 acc_kernel=np.ones((1, 1)), prior=m.prior.copy(), reward=reward[:, None, :],
                 discount=m.discount, declaration=m.choices.declaration, capacity=0,
                 zero_likelihood=m.choices.zero_likelihood,
                 obs_nodes=tuple(("outcome",) for _ in range(ni)) + ((),) * nd,
                 obs_cards=tuple((len(i.outcomes),) for i in m.instruments) + ((),) * nd,
                 likelihoods=tuple(liks))


DEFAULT_SUPPORT_SD = 12.0


def accumulation_kernel(V: int, rate: float, sd_fraction: float, kernel: str,
                        support_sd: float = DEFAULT_SUPPORT_SD) -> np.ndarray:
    """P(x' | x, accumulate), shape (V+1, V+1).

    `truncated_normal`: integer increments d with |d − μ| ≤ support_sd·σ and 0 ≤ d ≤ V − x,
    P(d) ∝ N(d; μ, σ²) renormalised over that set (overflowing increments are removed, not
    clipped onto the capacity), μ = rate·V, σ = sd_fraction·μ. When the set is empty (the free
    volume lies below μ − support_sd·σ) the chamber fills: d = V − x with probability 1.
    The support is explicit so that which volumes are reachable is a property of the model,
    not of where floats underflow: at 12 σ the weights kept are ≥ 5e-32 of the mode's (far
    from subnormal) and the mass dropped is below 1e-32 (docs/model.md §6).
    `deterministic`: x' = min(x + round(μ), V).
    """
    X = V + 1
    K = np.zeros((X, X))
    mu = rate * V
    if kernel == "deterministic":
        step = int(round(mu))
        K[np.arange(X), np.minimum(np.arange(X) + step, V)] = 1.0
        return K
    sigma = sd_fraction * mu
    d = np.arange(X)
    z = (d - mu) / sigma
    logw = -0.5 * z ** 2
    inside = np.abs(z) <= support_sd
    for x in range(X):
        ok = inside[: X - x]
        if not ok.any():
            K[x, V] = 1.0
            continue
        lw = np.where(ok, logw[: X - x], -np.inf)
        w = np.exp(lw - lw.max())
        K[x, x:] = w / w.sum()
    return K


# ---------------------------------------------------------------------------------------------
# fingerprint


def _canon(a: np.ndarray) -> bytes:
    a = np.asarray(a)
    head = f"{a.dtype.kind}{a.shape}".encode()
    if a.dtype.kind == "f":
        # subnormals (e.g. far Normal tails in the kernel) cannot carry 12 digits and may be
        # flushed to zero on another machine: count them as 0; + 0.0 maps -0.0 to 0.0
        flat = (np.where(np.abs(a) < 1e-300, 0.0, a).ravel() + 0.0).tolist()
        return head + ",".join(f"{v:.{FINGERPRINT_DIGITS - 1}e}" for v in flat).encode()
    return head + ",".join(str(int(v)) for v in a.ravel().tolist()).encode()


def fingerprint(model: Model) -> str:
    """sha256 over the model's arrays, floats rounded to 12 significant digits, so that a scipy
    or pgmpy upgrade (last-bit differences) almost never changes it. (Rounding cannot make that
    certain: a value sitting on a 12th-digit boundary can still flip.) Names are not hashed:
    the fingerprint identifies the decision problem, not its labels."""
    h = hashlib.sha256()
    h.update(f"lifedet-model-v1;{model.n_hidden};{model.declaration};".encode())
    if model.zero_likelihood != "keep_belief":  # the default is not hashed (older fingerprints stay valid)
        h.update(f"zero_likelihood={model.zero_likelihood};".encode())
    h.update(_canon(np.array([model.discount])))
    for arr in (model.kind, model.use, model.declares, model.informative.astype(np.int64),
                model.feasible.astype(np.int64), model.next_volume, model.acc_kernel,
                model.prior, model.reward):
        h.update(_canon(arr))
    for o in model.obs:
        h.update(b"none" if o is None else _canon(o))
    return h.hexdigest()
