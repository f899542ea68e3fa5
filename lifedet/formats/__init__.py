"""Interop files: the model as other POMDP solvers read it, and their policies read back.

* `pomdp` — Tony Cassandra's `.pomdp` text format, flat (the volume folded into the state and
  into the observation), writer and reader; a reader result that fits lifedet's solvers becomes
  an equivalent `kind = "tabular"` mission.
* `pomdpx` — APPL's `.pomdpx` XML, factored as a MOMDP (volume fully observable, life hidden).
* `appl_policy` — APPL's `.policy` XML (alpha vectors) onto a lifedet `AlphaVectorPolicy`.

Both writers encode one and the same flat model, `flat_model(model)` (this module), so a file
read back can be compared with it array by array. Its layout:

* state s = m·x + j for volume x and j = hidden class (mission order), plus j = n_hidden for the
  per-volume `terminal` state when declarations are terminal (m = n_hidden + 1, the authors'
  3·(V+1) states); m = n_hidden when declarations reset;
* observation o = K·x' + k for the volume x' after the action and outcome k, K = the largest
  outcome count of any instrument; k = 0 is also the single outcome of an uninformative use,
  of accumulation, of a declaration and of a terminal state;
* terminal states loop onto themselves with probability 1 and reward 0 under every action —
  how APPL detects an absorbing state.

One departure, forced by both formats (an observation depends on the end state only): an
instrument's outcome at end volume x' is drawn as for the informative use that leads there,
if any. Under `choices.informative = "feasible"` this makes an *infeasible* use (x < use, which
also lands on x' = 0) informative. Such a use costs `infeasible_penalty` (−10000), is never
optimal and never in a policy, so every optimal value and every feasible action's value are
unchanged. Probabilities below `PROB_FLOOR` are not written (each row renormalised), which
changes no entry by more than ~1e-13.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from lifedet.model import ActionKind, Model

PROB_FLOOR = 1e-15  # probabilities below this are dropped (the row renormalised) before writing
APPL_DROP = 1e-6  # APPL's .pomdpx parser removes entries with |value| <= this, without renormalising
INITIAL_CHOICES = ("start", "uniform")


# ---------------------------------------------------------------------------------------------
# numbers and names


def format_numbers(values: np.ndarray) -> np.ndarray:
    """Plain positional decimals that round-trip float64 (shortest such digits), always with a
    digit on both sides of the point: `0.5`, `1.0`, `-10000.0`, `0.000000123`. Never `.5` or
    `1e-05` (Cassandra's grammar wants digits around the point; old parsers reject exponents).
    Formats each distinct value once, so a table repeated over 101 volumes costs one pass."""
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 0:
        return np.array([], dtype=str)
    if not np.all(np.isfinite(v)):
        raise ValueError("cannot write NaN or infinite numbers")
    uniq, inv = np.unique(v + 0.0, return_inverse=True)  # + 0.0: -0.0 becomes 0.0
    strs = np.array([np.format_float_positional(u, unique=True, trim="0") for u in uniq.tolist()])
    return strs[inv]


_NAME_BAD = re.compile(r"[^A-Za-z0-9_.\-]")
RESERVED = {"*", "-", "null", "identity", "uniform", "reward", "cost", "include", "exclude",
            "start", "discount", "values", "states", "actions", "observations", "T", "O", "R"}


def safe_names(names: tuple[str, ...] | list[str], prefix: str) -> list[str]:
    """Names both formats accept as tokens: letters first, then letters, digits, `_ . -`;
    unique; keywords avoided. Only characters outside that set change."""
    out: list[str] = []
    seen: set[str] = set()
    for i, n in enumerate(names):
        s = _NAME_BAD.sub("_", str(n)) or f"{prefix}{i}"
        if not s[0].isalpha():
            s = f"{prefix}{s}"
        if s in RESERVED:
            s = f"{prefix}{s}"
        base, k = s, 1
        while s in seen:
            k += 1
            s = f"{base}_{k}"
        seen.add(s)
        out.append(s)
    return out


def clean_distribution(p: np.ndarray) -> np.ndarray:
    """Rows of `p` (last axis) with entries below PROB_FLOOR set to 0, renormalised to sum 1."""
    q = np.where(np.asarray(p, dtype=float) < PROB_FLOOR, 0.0, p)
    s = q.sum(axis=-1, keepdims=True)
    return q / np.where(s > 0, s, 1.0)


# ---------------------------------------------------------------------------------------------
# the flat model both writers encode


@dataclass(frozen=True)
class Layout:
    """Where (volume, hidden class) and (volume, outcome) sit in the flat state and observation
    spaces; see the module docstring."""

    n_volumes: int
    n_hidden: int
    terminal: bool
    n_outcomes: int  # K: outcome slots per volume in the observation index

    @property
    def per_volume(self) -> int:
        return self.n_hidden + int(self.terminal)

    @property
    def n_states(self) -> int:
        return self.n_volumes * self.per_volume

    @property
    def n_observations(self) -> int:
        return self.n_volumes * self.n_outcomes

    def state(self, x: np.ndarray | int | np.integer, j: np.ndarray | int | np.integer) -> np.ndarray:
        return np.asarray(x) * self.per_volume + np.asarray(j)


def layout(model: Model) -> Layout:
    ks = [model.obs[a].shape[0] for a in model.instruments]
    return Layout(n_volumes=model.n_volumes, n_hidden=model.n_hidden,
                  terminal=model.declaration == "terminal", n_outcomes=max([1, *ks]))


def informative_end(model: Model) -> np.ndarray:
    """(A, X) bool: does action a, ending at volume x', return its outcome table? True when some
    informative use of a ends at x' (see the module docstring); for an end volume no use of a
    reaches, True when a is informative anywhere (the value is never used; this keeps an
    instrument's table independent of the volume where the rule allows)."""
    A, X = model.n_actions, model.n_volumes
    out = np.zeros((A, X), dtype=bool)
    for a in model.instruments:
        reach = np.zeros(X, dtype=bool)
        nxt = model.next_volume[a]
        reach[nxt] = True
        out[a, nxt[model.informative[a]]] = True
        out[a, ~reach] = bool(model.informative[a].any())
    return out


@dataclass(frozen=True)
class FlatModel:
    """The flat POMDP: per action a sparse T[a] (S × S) and O[a] (S × n_obs, end state rows),
    R (A × S) immediate reward on the start state, the initial distribution."""

    layout: Layout
    discount: float
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    T: tuple[sp.csr_matrix, ...]
    O: tuple[sp.csr_matrix, ...]
    R: np.ndarray
    start: np.ndarray


def life_names(model: Model) -> list[str]:
    """The hidden-class names as written, plus the terminal value when declarations end."""
    hidden = safe_names(model.hidden_states, "y")
    if model.declaration != "terminal":
        return hidden
    return [*hidden, "terminal" if "terminal" not in hidden else "terminal_state"]


def initial_distribution(model: Model, initial: str) -> np.ndarray:
    """(X, n_hidden): `start` = the operational start (volume 0, the prior); `uniform` = every
    volume level equally likely, each at the prior (one APPL root per volume)."""
    if initial not in INITIAL_CHOICES:
        raise ValueError(f"initial must be one of {INITIAL_CHOICES}, got {initial!r}")
    d = np.zeros((model.n_volumes, model.n_hidden))
    if initial == "start":
        d[0] = model.prior
    else:
        d[:] = model.prior[None, :] / model.n_volumes
    return d


def flat_model(model: Model, initial: str = "start") -> FlatModel:
    """The model as one flat POMDP (probabilities already cleaned: PROB_FLOOR, renormalised)."""
    L = layout(model)
    X, ny, m, S = L.n_volumes, L.n_hidden, L.per_volume, L.n_states
    x = np.arange(X)
    prior = clean_distribution(model.prior)
    kernel = clean_distribution(model.acc_kernel.dense())  # interop files are dense per row anyway
    inf_end = informative_end(model)
    Ts, Os = [], []
    term = L.state(x, ny) if L.terminal else np.array([], dtype=np.int64)
    for a in range(model.n_actions):
        rows, cols, vals = [], [], []
        kind = model.kind[a]
        for y in range(ny):
            src = L.state(x, y)
            if kind == ActionKind.INSTRUMENT:
                rows.append(src)
                cols.append(L.state(model.next_volume[a], y))
                vals.append(np.ones(X))
            elif kind == ActionKind.DECLARE and L.terminal:
                rows.append(src)
                cols.append(term)
                vals.append(np.ones(X))
            else:  # accumulate: x' ~ kernel, y' ~ prior; reset declaration: same x, y' ~ prior
                kx = kernel if kind == ActionKind.ACCUMULATE else np.eye(X)
                xi, xj = np.nonzero(kx)
                for y2 in np.flatnonzero(prior):
                    rows.append(L.state(xi, y))
                    cols.append(L.state(xj, y2))
                    vals.append(kx[xi, xj] * prior[y2])
        if L.terminal:
            rows.append(term)
            cols.append(term)
            vals.append(np.ones(X))
        Ts.append(sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                shape=(S, S)))
        # observations, indexed by the end state
        orow, ocol, oval = [], [], []
        table = clean_distribution(model.obs[a].T).T if kind == ActionKind.INSTRUMENT else None
        for xe in range(X):
            base = xe * L.n_outcomes
            for y in range(ny):
                s_end = L.state(xe, y)
                if table is not None and inf_end[a, xe]:
                    k = np.flatnonzero(table[:, y])
                    orow.append(np.full(len(k), s_end))
                    ocol.append(base + k)
                    oval.append(table[k, y])
                else:
                    orow.append(np.array([s_end]))
                    ocol.append(np.array([base]))
                    oval.append(np.ones(1))
            if L.terminal:
                orow.append(np.array([L.state(xe, ny)]))
                ocol.append(np.array([base]))
                oval.append(np.ones(1))
        Os.append(sp.csr_matrix((np.concatenate(oval), (np.concatenate(orow), np.concatenate(ocol))),
                                shape=(S, L.n_observations)))
    R = np.zeros((model.n_actions, X, m))
    R[:, :, :ny] = model.reward
    start = np.zeros((X, m))
    start[:, :ny] = initial_distribution(model, initial)
    per_volume = life_names(model)
    names = [f"v{xv}_{h}" for xv in range(X) for h in per_volume]
    return FlatModel(layout=L, discount=float(model.discount), state_names=tuple(names),
                     action_names=tuple(safe_names(model.action_names, "a")), T=tuple(Ts), O=tuple(Os),
                     R=R.reshape(model.n_actions, S), start=start.ravel())
