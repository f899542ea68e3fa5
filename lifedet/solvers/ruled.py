"""SARSOP inside flight rules: the optimum over policies that obey the rules at every belief.

With rules (`lifedet.rules`) an action may be taken only on a closed interval of beliefs at
each level j of the outcome counter, so the constrained value V_R(x, j, b) = max over the
*allowed* actions is no longer convex in b (it jumps where a declaration becomes allowed).
Both of SARSOP's bounds rest on convexity; here each is rebuilt without it.

* **Lower bound: α-vectors with validity intervals.** A vector is a conditional plan; its
  value α·b is what the plan earns from b *where every action it takes is allowed*. In one
  hidden dimension a Bayes update is a translation in log-odds, so the set of beliefs where a
  plan obeys the rules is an interval: the root action's allowed interval intersected with,
  for every outcome, the pre-image of the chosen child's interval under that outcome's shift
  (`_preimage`). Accumulation and resets lead to the prior whatever b was, so they add no
  condition. The lower bound at (x, j, b) is the best vector of that state valid at b; the
  rule-compliant policy acts by that vector's root action, which is allowed at b by
  construction. Every state keeps a vector valid everywhere (a blind policy that never
  declares), so the policy is defined at every belief.
* **Upper bound: a belief-cell abstraction.** Per state the log-odds line is cut into cells of
  width h (anchored at the prior, which is also a point of its own), and each cell carries a
  line (its values at the cell's two ends) that bounds V_R on the whole cell from above. A
  cell's backup takes every action allowed *somewhere* in the cell; an outcome maps the cell
  to an image spanning one or two cells, and the maximum of their lines is a convex upper
  bound on the image, so P(o | b)·V_R(successor) is bounded by a convex function of b and the
  backup is bounded by its values at the cell's ends (the chord through them). Started from
  chords of the fast informed bound (an upper bound of the unconstrained optimum, hence of the
  constrained one), every backup keeps it sound; only cells the trials visit are backed up.

* **Coverage: window plans.** A plan's validity interval is often a sliver (after one of
  HRMS's ~420 outcome groups the posterior lands just inside a declaration threshold, and a
  little further the plan breaks the rule), and a posterior no plan covers falls to a blind plan
  that never declares. `lifedet.solvers.windows` keeps, per state, plans valid on whole windows
  of the log-odds line at every belief where no declaration is allowed, in levels whose windows
  widen so that a level's images after any outcome lie in the next level's windows: every
  undecided belief has a decent plan, at every depth. Dense Gauss–Seidel sweeps (ascending
  volume: instruments lead to lower volumes, already swept) back up every window plan and every
  root (each state's prior) at once, in rounds (`run`) until the root gap is at most the
  precision or both bounds settle: on the default mission one round and no trial at root gap
  1e-3 (`benchmarks/rules.py`). Trials then add a *robust* plan beside each
  best one: after each outcome, among the successor vectors within `ROBUST_SLACK` × precision of
  the best, the one valid furthest on both sides of the posterior (at most γ·slack worse, valid
  on a wider interval). Every vector is a real rule-compliant plan, so the bound stays sound.

Trials are SARSOP's: from the root with the largest gap, the upper bound's action (computed at
the trial's belief from the successors' cells), the outcome with the largest weighted excess
gap; backups along the trial forward and backward; stop at the target root gap, the timeout
or Ctrl-C (the best policy so far is kept).
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.special  # noqa: F401  (belief.expit then uses scipy's ufunc: the same bits, faster on short arrays)

from lifedet import belief as B
from lifedet import native
from lifedet.errors import InputError
from lifedet.model import ActionKind, Model
from lifedet.rules import Allowed
from lifedet.solvers.bounds import blind_lower_bound, fast_informed_bound
from lifedet.solvers.interrupt import stop_on_sigint
from lifedet.solvers.windows import ACCUMULATE, INSTRUMENT, Windows
from lifedet.vocab import StopReason

NAME = "sarsop"
VERSION = "1-rules"
EPS = 1e-14
CELL_WIDTH = 1.0 / 16  # log-odds width of an upper-bound cell
CELL_RANGE = 30.0  # cells cover l in [l_prior − 30, l_prior + 30]; beyond, one outer cell per side
LOWER_RANGE = 16.0  # window plans cover l in [l_prior − 16, l_prior + 16] at most (b from 1e-8 to 1 − 1e-8)
STOP_FRAC = 0.1  # dense lower sweeps stop when a pass raises no root by more than this × precision
ROBUST_SLACK = 0.1  # robust plans may give up this fraction of the target precision per outcome


# ---------------------------------------------------------------------------------------------
# the lower bound of one observed state


class ValidLower:
    """α-vectors of one (volume, counter) state, each valid on [lo, hi] in b = P(class 1)."""

    def __init__(self) -> None:
        self.vec = np.zeros((0, 2))
        self.act = np.zeros(0, dtype=np.int64)
        self.lo = np.zeros(0)
        self.hi = np.zeros(0)
        self.version = 0  # bumped on every change (the cached envelope keys on it)
        self._env: tuple | None = None
        self._logit: tuple | None = None
        self._arrays: tuple | None = None

    def __len__(self) -> int:
        return len(self.act)

    def best(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, value) of the best vector valid at each belief (ties: the lowest row)."""
        b = np.asarray(b, dtype=float)
        val = self.vec[:, 0][None, :] * (1.0 - b)[:, None] + self.vec[:, 1][None, :] * b[:, None]
        ok = (self.lo[None, :] <= b[:, None]) & (b[:, None] <= self.hi[None, :])
        val = np.where(ok, val, -np.inf)
        row = np.argmax(val, axis=1)
        return row, val[np.arange(len(b)), row]

    def value(self, b: float) -> float:
        return float(self.best(np.array([b]))[1][0])

    def robust(self, b: np.ndarray, slack: float) -> np.ndarray:
        """Per belief, among the valid vectors within `slack` of the best there, the row whose
        validity interval reaches furthest on its nearer side (log-odds distance to lo or hi)."""
        b = np.asarray(b, dtype=float)
        val = self.vec[:, 0][None, :] * (1.0 - b)[:, None] + self.vec[:, 1][None, :] * b[:, None]
        ok = (self.lo[None, :] <= b[:, None]) & (b[:, None] <= self.hi[None, :])
        val = np.where(ok, val, -np.inf)
        near = val >= val.max(axis=1, keepdims=True) - slack
        with np.errstate(divide="ignore", invalid="ignore"):
            lb = np.log(b) - np.log1p(-b)
            reach = np.minimum(lb[:, None] - (np.log(self.lo) - np.log1p(-self.lo))[None, :],
                               (np.log(self.hi) - np.log1p(-self.hi))[None, :] - lb[:, None])
        reach = np.where(near, np.nan_to_num(reach, nan=np.inf), -np.inf)
        return np.argmax(reach, axis=1)

    def add(self, vec: np.ndarray, act: int, lo: float, hi: float, b: float, scale: float) -> bool:
        """Insert the vector if it beats the bound at b (where it is valid); drop the vectors it
        dominates (valid on a sub-interval of its own and below it at both ends of theirs)."""
        if not lo <= b <= hi:
            return False
        if len(self) and float(vec[0] * (1 - b) + vec[1] * b) <= self.value(b) + EPS * max(scale, 1.0):
            return False
        if len(self):
            inside = (self.lo >= lo) & (self.hi <= hi)
            v_lo = vec[0] * (1 - self.lo) + vec[1] * self.lo
            v_hi = vec[0] * (1 - self.hi) + vec[1] * self.hi
            own_lo = self.vec[:, 0] * (1 - self.lo) + self.vec[:, 1] * self.lo
            own_hi = self.vec[:, 0] * (1 - self.hi) + self.vec[:, 1] * self.hi
            keep = ~(inside & (v_lo >= own_lo) & (v_hi >= own_hi))
            self.vec, self.act, self.lo, self.hi = self.vec[keep], self.act[keep], self.lo[keep], self.hi[keep]
        self.vec = np.vstack([self.vec, np.asarray(vec, dtype=float)[None, :]])
        self.act = np.append(self.act, act)
        self.lo = np.append(self.lo, lo)
        self.hi = np.append(self.hi, hi)
        self.version += 1
        return True

    def extend(self, vec: np.ndarray, act: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        """Append vectors as they are (`prune` then drops the ones that act nowhere)."""
        self.vec = np.vstack([self.vec, vec])
        self.act = np.append(self.act, act)
        self.lo = np.append(self.lo, lo)
        self.hi = np.append(self.hi, hi)
        self.version += 1

    def logits(self) -> tuple[np.ndarray, np.ndarray]:
        """The validity ends in log-odds (−inf at b = 0, inf at b = 1), cached until the vectors
        change: pre-images are translations of them."""
        if self._logit is None or self._logit[0] != self.version:
            with np.errstate(divide="ignore"):
                llo = np.log(self.lo) - np.log1p(-self.lo)
                lhi = np.log(self.hi) - np.log1p(-self.hi)
            self._logit = (self.version, llo, lhi)
        return self._logit[1], self._logit[2]

    def arrays(self):
        """The vectors, their intervals (in b and log-odds) and their valid envelope by address
        for the compiled kernels (`lifedet.native.Arrays`, `.P` the envelope's length), cached
        until the vectors change."""
        if self._arrays is None or self._arrays[0] != self.version:
            pts, prow, orow = self.envelope()
            llo, lhi = self.logits()
            c = native.Arrays(vec=(self.vec, "f8"), lo=(self.lo, "f8"), hi=(self.hi, "f8"), llo=(llo, "f8"),
                       lhi=(lhi, "f8"), pts=(pts, "f8"), prow=(prow, "i8"), orow=(orow, "i8"))
            c.P = len(pts)
            self._arrays = (self.version, c)
        return self._arrays[1]

    def envelope(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`lifedet.policy.valid_envelope` of the vectors (points, point rows, open rows),
        cached until they change."""
        from lifedet.policy import valid_envelope

        if self._env is None or self._env[0] != self.version:
            self._env = (self.version, *valid_envelope(self.vec, np.arange(len(self)), self.lo, self.hi))
        return self._env[1:]

    def prune(self) -> None:
        """Keep only the vectors that act somewhere (the regions of the valid envelope): the
        best valid vector at every belief, hence the bound and the policy, are unchanged."""
        if len(self) > 1:
            pts, prow, orow = self.envelope()
            keep = np.unique(np.concatenate([prow, orow]))
            new = np.full(len(self), -1, dtype=np.int64)
            new[keep] = np.arange(len(keep))
            self.vec, self.act, self.lo, self.hi = self.vec[keep], self.act[keep], self.lo[keep], self.hi[keep]
            self.version += 1
            self._env = (self.version, pts, new[prow], new[orow])  # the same envelope, renumbered


# ---------------------------------------------------------------------------------------------
# the upper bound: cells with a line each


@dataclass(frozen=True)
class CellGrid:
    """Cells of the log-odds line (the same for every state): 0 is b = 0, 1 the outer cell
    (0, e(g_0)), 2 + i the cell [g_i, g_{i+1}] with g_i = l_prior + (i − K)·h, then the outer
    cell (e(g_2K), 1) and b = 1. `blo`, `bhi` are each cell's ends in b."""

    lprior: float
    h: float
    K: int
    blo: np.ndarray
    bhi: np.ndarray

    @classmethod
    def make(cls, lprior: float, h: float = CELL_WIDTH, span: float = CELL_RANGE) -> "CellGrid":
        K = int(math.ceil(span / h))
        g = lprior + (np.arange(2 * K + 1) - K) * h
        eg = B.expit(g)
        blo = np.concatenate([[0.0, 0.0], eg[:-1], [eg[-1], 1.0]])
        bhi = np.concatenate([[0.0, eg[0]], eg[1:], [1.0, 1.0]])
        return cls(lprior=lprior, h=h, K=K, blo=blo, bhi=bhi)

    @property
    def n(self) -> int:
        return 2 * self.K + 4

    def of_logodds(self, l: np.ndarray) -> np.ndarray:
        """The cell whose closure holds each log-odds value (±inf: the certainty points)."""
        l = np.asarray(l, dtype=float)
        c = np.clip(np.floor((l - self.lprior) * (1.0 / self.h) + self.K), -1, 2 * self.K) + 2
        c = c.astype(np.int64)
        if not np.isfinite(l).all():
            c[l == -np.inf] = 0
            c[l == np.inf] = self.n - 1
        return c

    def of_belief(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=float)
        with np.errstate(divide="ignore"):
            l = np.log(b) - np.log1p(-b)
        return self.of_logodds(l)

    def ends_logodds(self) -> tuple[np.ndarray, np.ndarray]:
        with np.errstate(divide="ignore"):
            lo = np.log(self.blo) - np.log1p(-self.blo)
            hi = np.log(self.bhi) - np.log1p(-self.bhi)
        return lo, hi


def _envelope_at(corners: np.ndarray, b: np.ndarray) -> np.ndarray:
    """max over a of corners[a, x, 0]·(1 − b) + corners[a, x, 1]·b at every (x, belief b):
    one action at a time into one (X, len(b)) array (no (A, X, n) temporary)."""
    out = np.full((corners.shape[1], len(b)), -np.inf)
    tmp = np.empty_like(out)
    for a in range(corners.shape[0]):
        np.multiply(corners[a, :, 0, None], 1.0 - b, out=tmp)
        tmp += corners[a, :, 1, None] * b
        np.maximum(out, tmp, out=out)
    return out


def _range_max(v: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """max(v[i[k]..j[k]]) for every k (inclusive runs, i ≤ j), by a sparse table: level t holds
    the maxima of the runs of length 2^t, and two overlapping ones cover any run."""
    levels = [v]
    while 2 ** len(levels) <= len(v):
        w = 2 ** (len(levels) - 1)
        levels.append(np.maximum(levels[-1][:-w], levels[-1][w:]))
    t = np.floor(np.log2(j - i + 1)).astype(np.int64)
    out = np.empty(len(i))
    for lv in np.unique(t):
        k = t == lv
        out[k] = np.maximum(levels[lv][i[k]], levels[lv][j[k] - 2 ** lv + 1])
    return out


def _line_at(vlo: np.ndarray, vhi: np.ndarray, blo: np.ndarray, bhi: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The line through (blo, vlo) and (bhi, vhi) at b (extended beyond the cell); a point cell
    (blo = bhi) is its value."""
    w = bhi - blo
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(w > 0, (b - blo) / np.where(w > 0, w, 1.0), 0.0)
    return vlo + (vhi - vlo) * t


# ---------------------------------------------------------------------------------------------
# the solver


@dataclass
class _Groups:
    llr: np.ndarray
    S: np.ndarray  # (G, 2) likelihoods per class
    finite: np.ndarray  # (G,) bool

    @cached_property
    def c(self):
        """The arrays by address for the compiled kernels (`lifedet.native.Arrays`)."""
        return native.Arrays(llr=(self.llr, "f8"), S=(self.S, "f8"), finite=(self.finite, "u1"))


def _preimage(lo: np.ndarray, hi: np.ndarray, llr: np.ndarray) -> tuple[float, float]:
    """The beliefs b whose posterior under every shift llr[o] lies in [lo[o], hi[o]]: the
    intersection of the shifted intervals, in log-odds (an interval), as a belief interval."""
    with np.errstate(divide="ignore"):
        l_lo = np.log(lo) - np.log1p(-lo) - llr
        l_hi = np.log(hi) - np.log1p(-hi) - llr
    a, b = float(np.max(l_lo, initial=-np.inf)), float(np.min(l_hi, initial=np.inf))
    return float(B.expit(a)), float(B.expit(b))


class RuledSarsop:
    """Solver state: per solver state s = x·J + j (observed state x, counter level j; J = 1
    when x carries the counter) a `ValidLower` and the lines of every cell, the prior point's
    upper value, counters."""

    def __init__(self, model: Model, allowed: Allowed, seed: int = 0, cell_width: float = CELL_WIDTH):
        if model.n_hidden != 2:
            raise InputError(f"{model.name}: planning inside rules needs two hidden classes; this "
                             f"model has {model.n_hidden}")
        self.m, self.al = model, allowed
        self.rng = np.random.default_rng(seed)
        self.gamma = model.discount
        # the outcome counter: in the model's observed state (x carries it, `lifedet.observed`)
        # or, where the rules imply it, not at all (one level); alo[a, s] ≤ b ≤ ahi[a, s] is
        # where a may be taken at solver state s (the intervals of its counter level)
        counted = model.space.has_count
        self.X, self.J = model.n_volumes, 1 if counted else allowed.levels
        self.S = self.X * self.J
        level = model.space.count if counted else np.tile(np.arange(self.J), self.X)
        self.alo, self.ahi = allowed.lo[:, level], allowed.hi[:, level]
        self.prior_b = float(model.prior[1])
        self.scale = float(np.max(np.abs(model.reward[model.feasible])))
        self.groups: dict[int, _Groups] = {}
        for a in model.instruments:
            g = B.group_outcomes(model.obs[a])
            self.groups[int(a)] = _Groups(g.llr, g.lik, np.isfinite(g.llr))
        self.grid = CellGrid.make(B.logit(self.prior_b), cell_width)
        self.cell_llo, self.cell_lhi = self.grid.ends_logodds()
        self.backups = self.trials = 0
        self.sampled: set[tuple[int, float]] = set()
        self._cache: dict = {}
        self.sweeps = self.lower_sweeps = self.root_sweeps = 0
        self._deps: dict[int, tuple] = {}  # per state: what its root backups read (`_inputs`)
        self._swept: dict[int, tuple] = {}  # ... and what it was at the last sweep
        self.cells_converged = False
        self.prior_lb = np.log(np.array([self.prior_b])) - np.log1p(-np.array([self.prior_b]))
        self._kinds = list(model.kind)  # (read once: indexing an object array per backup is slow)
        # the kernel buffers of a root backup (`_dense_instrument` at the prior; read at once)
        self._at_prior = native.Arrays(lb=(self.prior_lb, "f8"), alpha=(np.empty((1, 2)), "f8"),
                                       lo=(np.empty(1), "f8"), hi=(np.empty(1), "f8"))
        self.dense_lower = True
        self.slack = 0.0  # robust plans (`_lower_backup`): set by `run` from the precision
        self._init_bounds()

    # -- states ----------------------------------------------------------------------------

    def state(self, x: int, j: int) -> int:
        return x * self.J + j

    def allowed_at(self, a: int, s: int, b: float) -> bool:
        return bool(self.m.feasible[a, s // self.J]) and bool(self.alo[a, s] <= b <= self.ahi[a, s])

    def _child(self, a: int, s: int) -> int:
        """The successor state of an instrument use (deterministic volume and counter)."""
        x, j = divmod(s, self.J)
        xp = int(self.m.next_volume[a, x])
        jp = min(j + 1, self.J - 1) if self.m.informative[a, x] else j
        return self.state(xp, jp)

    # -- initial bounds --------------------------------------------------------------------

    def _init_bounds(self) -> None:
        m, G = self.m, self.grid
        blind = blind_lower_bound(m)
        fib = fast_informed_bound(m)
        self.low = [ValidLower() for _ in range(self.S)]
        # per state the blind plans with the beliefs where they obey the rules (every state has
        # one valid everywhere: an instrument's or accumulation's), kept where they act
        self.blinds: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        for s in range(self.S):
            x = s // self.J
            acts = [int(a) for a in np.flatnonzero(m.feasible[:, x])]
            iv = np.array([self._blind_validity(a, s) for a in acts]).reshape(-1, 2)
            keep = iv[:, 0] <= iv[:, 1]
            act = np.array(acts, dtype=np.int64)[keep]
            vec, lo, hi = blind[act, x], iv[keep, 0], iv[keep, 1]
            self.blinds.append((vec, act, lo, hi))
            self.low[s].extend(vec, act, lo, hi)
            self.low[s].prune()
        # upper: chords of the FIB (convex) over every cell, the same at every counter level
        v_lo = _envelope_at(fib, G.blo)  # (X, n)
        v_hi = _envelope_at(fib, G.bhi)
        self.ulo = np.repeat(v_lo, self.J, axis=0)
        self.uhi = np.repeat(v_hi, self.J, axis=0)
        self.uprior = np.max(fib @ m.prior, axis=0).repeat(self.J)  # the prior point per state
        self.points: list[dict[float, float]] = [{} for _ in range(self.S)]  # exact beliefs backed up
        self.cL = np.array([self.low[self.state(x, 0)].value(self.prior_b) for x in range(self.X)])
        self.cU = self.uprior[::self.J].copy()
        self.windows = Windows(self, -LOWER_RANGE, LOWER_RANGE) if self.dense_lower else None

    # -- dense sweeps of the upper bound (every cell at once) --------------------------------

    def _offsets(self, a: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """(dmin, S[2, M], plus[2], minus[2]) of instrument a on the cell grid: every outcome
        group with a finite shift moves a uniform cell [g_i, g_i+1] onto [g_(i+d) + f, g_(i+d+1) + f]
        (d = floor(llr / h), 0 ≤ f < h), the cells i + d and i + d + 1; S sums the groups'
        likelihoods per d. plus/minus: the likelihoods of the outcomes that lead to b = 1 / 0."""
        key = ("off", a)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        g = self.groups[a]
        fin = g.finite
        d = np.floor(g.llr[fin] / self.grid.h).astype(np.int64)
        N = 2 * self.grid.K
        d = np.clip(d, -N - 2, N + 2)  # beyond the grid every shift lands in an outer cell
        dmin = int(d.min()) if len(d) else 0
        M = int(d.max()) - dmin + 1 if len(d) else 1
        S = np.zeros((2, M))
        np.add.at(S.T, d - dmin, g.S[fin])
        plus = g.S[g.llr == np.inf].sum(axis=0)
        minus = g.S[g.llr == -np.inf].sum(axis=0)
        out = (dmin, S, plus, minus)
        self._cache[key] = out
        return out

    def _lines(self, s: int) -> np.ndarray:
        """(n, 2) α-form of every cell's line of state s: its values at b = 0 and b = 1."""
        G = self.grid
        w = G.bhi - G.blo
        with np.errstate(invalid="ignore", divide="ignore"):
            slope = np.where(w > 0, (self.uhi[s] - self.ulo[s]) / np.where(w > 0, w, 1.0), 0.0)
        c0 = self.ulo[s] - slope * G.blo
        return np.stack([c0, c0 + slope], axis=1)

    def _image_bound(self, sp: int, a: int) -> np.ndarray:
        """(N, 2): for every uniform cell i, an α-vector K with K·β(b) ≥ Σ_o P(o | b)·V_R(τ_o(b))
        on the whole cell: each outcome's image spans the cells i + d and i + d + 1 of state sp,
        where the elementwise maximum of their two lines bounds V_R (β ≥ 0), so the sum is a
        correlation of the per-shift likelihoods with those maxima (an FFT per class)."""
        from scipy import fft as sfft

        G = self.grid
        N = 2 * G.K
        dmin, S, plus, minus = self._offsets(a)
        M = S.shape[1]
        c = self._lines(sp)
        cu, c_ol, c_or = c[2:2 + N], c[1], c[G.n - 2]
        pair = np.empty((N + 3, 2))  # positions -2..N: outer-left, (OL, 0), (i, i+1)..., (N-1, OR), OR
        pair[0] = c_ol
        pair[1] = np.maximum(c_ol, cu[0])
        pair[2:N + 2] = np.maximum(cu, np.vstack([cu[1:], c_or[None, :]]))
        pair[N + 2] = c_or
        # K[i] = Σ_m S[:, m] · pair[clip(i + dmin + m, -2, N) + 2]
        pos = np.clip(np.arange(dmin, dmin + N + M - 1), -2, N) + 2
        pad = pair[pos].T  # (2, N + M - 1)
        L = N + M - 1
        nfft = sfft.next_fast_len(L + M - 1, real=True)
        F = sfft.rfft(pad, nfft, axis=1) * sfft.rfft(S[:, ::-1], nfft, axis=1)
        K = sfft.irfft(F, nfft, axis=1)[:, M - 1:M - 1 + N].T
        v1, v0 = self.uhi[sp, G.n - 1], self.ulo[sp, 0]  # the certainty points' values
        K = K + plus[None, :] * v1 + minus[None, :] * v0
        return K

    def sweep_upper(self, halt: Callable[[], bool] = lambda: False) -> float:
        """One Gauss–Seidel pass over the volumes (ascending: instruments lead to lower volumes,
        already updated) backing up every uniform cell at once, and the prior point. The outer
        cells and the certainty points (beliefs within e^−30 of certainty) keep their FIB chords
        (trials back up the cells they visit until the sweeps converge): on the default mission
        backing them up here moved no root bound in its seventh digit and took a quarter of the
        solve. Returns the largest decrease of a root's upper bound, or inf when `halt()` (the
        timeout, Ctrl-C) cut the pass short: every backup done is sound, so a partial pass keeps
        the bound, but it says nothing about convergence."""
        m, G, gamma = self.m, self.grid, self.gamma
        N = 2 * G.K
        blo, bhi = G.blo[2:2 + N], G.bhi[2:2 + N]
        before = self.cU.copy()
        for x in range(self.X):
            if halt():
                return math.inf
            for j in range(self.J):
                s = self.state(x, j)
                best_lo, best_hi = np.full(N, -np.inf), np.full(N, -np.inf)
                for a in range(m.n_actions):
                    if not m.feasible[a, x]:
                        continue
                    ok = (self.alo[a, s] <= bhi) & (blo <= self.ahi[a, s])
                    if not ok.any():
                        continue
                    R = m.reward[a, x]
                    kind = m.kind[a]
                    if kind == INSTRUMENT and not m.ends_at(a, x):  # (a lost run: terminal below)
                        sp = self._child(a, s)
                        q = R + gamma * (self._image_bound(sp, a) if m.informative[a, x]
                                         else self._lines(sp)[2:2 + N])
                    elif kind == ACCUMULATE:
                        q = np.broadcast_to(R + gamma * m.acc_kernel.dot(x, self.cU), (N, 2))
                    elif m.declaration == "terminal":
                        q = np.broadcast_to(R, (N, 2))
                    else:
                        q = np.broadcast_to(R + gamma * self.cU[x], (N, 2))
                    vlo = q[:, 0] * (1 - blo) + q[:, 1] * blo
                    vhi = q[:, 0] * (1 - bhi) + q[:, 1] * bhi
                    best_lo = np.where(ok, np.maximum(best_lo, vlo), best_lo)
                    best_hi = np.where(ok, np.maximum(best_hi, vhi), best_hi)
                old_lo, old_hi = self.ulo[s, 2:2 + N], self.uhi[s, 2:2 + N]
                take = ((best_lo <= old_lo) & (best_hi <= old_hi)) | (best_lo + best_hi < old_lo + old_hi)
                self.ulo[s, 2:2 + N] = np.where(take, best_lo, old_lo)
                self.uhi[s, 2:2 + N] = np.where(take, best_hi, old_hi)
                if j == 0:
                    qU, _ = self._upper_q(s, self.prior_b)
                    u = float(np.max(qU))
                    if u < self.uprior[s]:
                        self.uprior[s] = u
                        self.cU[x] = u
        return float(np.max(before - self.cU))

    # -- dense sweeps of the lower bound (a grid of beliefs per state) ----------------------

    def _lookup(self, sp: int, q: np.ndarray) -> np.ndarray:
        """Rows of state sp's best valid vector at each belief q (any shape), by binary search
        in its valid envelope; rows whose interval misses q by rounding at an end are
        recomputed exactly by `ValidLower.best`."""
        env = self.low[sp]
        pts, prow, orow = env.envelope()
        flat = q.ravel()
        k = np.searchsorted(pts, flat, side="left")
        kc = np.minimum(k, len(pts) - 1)
        rows = np.where(pts[kc] == flat, prow[kc], orow[np.maximum(k - 1, 0)])
        bad = ~((env.lo[rows] <= flat) & (flat <= env.hi[rows]))
        if bad.any():
            rows[bad] = env.best(flat[bad])[0]
        return rows.reshape(q.shape)

    def _root_backup(self, s: int):
        """`_lower_backup` at state s's prior (a root), from the successors' valid envelopes:
        (value, vector, action, lo, hi) of the best allowed action, or None where no plan is
        valid. The sweeps' backup: the envelope lookups are binary searches (`_lookup`, the
        compiled `dense_instrument`), where `_lower_backup` ranks every vector."""
        m, gamma, b = self.m, self.gamma, self.prior_b
        x = s // self.J
        best = None
        for a in range(m.n_actions):
            if not m.feasible[a, x]:
                continue
            lo, hi = float(self.alo[a, s]), float(self.ahi[a, s])
            if not lo <= b <= hi:
                continue
            R = m.reward[a, x]
            kind = self._kinds[a]
            if kind == INSTRUMENT and not m.ends_at(a, x):  # (a lost run: terminal below)
                sp = self._child(a, s)
                env = self.low[sp]
                if m.informative[a, x]:
                    al, plo, phi = self._dense_instrument(sp, self.groups[a], self.prior_lb, R)
                    alpha, lo, hi = al[0].copy(), max(lo, float(plo[0])), min(hi, float(phi[0]))
                else:
                    row = int(self._lookup(sp, np.array([b]))[0])
                    alpha = R + gamma * env.vec[row]
                    lo, hi = max(lo, float(env.lo[row])), min(hi, float(env.hi[row]))
            elif kind == ACCUMULATE:
                alpha = R + gamma * m.acc_kernel.dot(x, self.cL)
            elif m.declaration == "terminal":
                alpha = R
            else:
                alpha = R + gamma * self.cL[x]
            if not lo <= b <= hi:
                continue
            val = float(alpha[0]) * (1.0 - b) + float(alpha[1]) * b
            if best is None or val > best[0]:
                best = (val, np.array(alpha, dtype=float), a, lo, hi)
        return best

    def _dense_instrument(self, sp: int, g: _Groups, lb: np.ndarray, R: np.ndarray):
        """The informative-instrument plans of `_root_backup` at beliefs of log-odds lb: after
        each outcome the successor sp's best valid vector at the posterior; per belief (alpha,
        lo, hi), lo/hi the pre-image of the children's intervals (not yet narrowed by the
        action's own). The compiled twin (`lifedet.native`) computes the same arrays."""
        env = self.low[sp]
        llo, lhi = env.logits()
        fn = native.function("dense_instrument")
        if fn is not None:
            c, gc = env.arrays(), g.c
            n = len(lb)
            if lb is self.prior_lb:  # a root backup: the solver's own buffers (read at once)
                out = self._at_prior
            else:
                out = native.Arrays(lb=(lb, "f8"), alpha=(np.empty((n, 2)), "f8"), lo=(np.empty(n), "f8"),
                                    hi=(np.empty(n), "f8"))
            fn(n, out.lb, len(g.llr), gc.llr, gc.S, gc.finite, c.P, c.pts, c.prow, c.orow, len(env), c.vec,
               c.lo, c.hi, c.llo, c.lhi, float(R[0]), float(R[1]), self.gamma, 0.0, 1.0, out.alpha, out.lo, out.hi)
            return out._keep[1], out._keep[2], out._keep[3]
        post = B.expit(lb[:, None] + g.llr[None, :])  # (n, G)
        rows = self._lookup(sp, post)
        # summed in outcome order (np.cumsum is sequential), as the compiled twin sums
        alpha = R + self.gamma * np.cumsum(g.S[None, :, :] * env.vec[rows], axis=1)[:, -1, :]
        f = g.finite
        l_lo = llo[rows[:, f]] - g.llr[f][None, :]
        l_hi = lhi[rows[:, f]] - g.llr[f][None, :]
        lo = np.maximum(0.0, B.expit(np.max(l_lo, axis=1, initial=-np.inf)))
        hi = np.minimum(1.0, B.expit(np.min(l_hi, axis=1, initial=np.inf)))
        return alpha, lo, hi

    def sweep_lower(self, halt: Callable[[], bool] = lambda: False, windows: bool = True) -> float:
        """One Gauss–Seidel pass over the states (ascending volume, as `sweep_upper`) backing up
        each state's window plans (`lifedet.solvers.windows`: every undecided belief gets a
        plan; not with `windows=False`, a pass ten times cheaper) and its plan at its prior
        (`_root_backup`: the roots). New vectors that beat the bound at their belief
        are added and the state is pruned to the vectors that act somewhere. Returns the
        largest increase of a root's lower bound (inf when `halt()` cut the pass short, as in
        `sweep_upper`)."""
        before = self.cL.copy()
        for x in range(self.X):
            if halt():
                return math.inf
            for j in range(self.J):
                s = self.state(x, j)
                sig = self._inputs(s)
                if not windows and self._swept.get(s) == sig:
                    continue  # nothing its plans at the roots are made of has changed
                self._swept[s] = sig
                best = self._root_backup(s)
                env = self.low[s]
                added = self.windows.backup(s) if self.windows is not None and windows else 0
                gain = best is not None and best[0] > env.value(self.prior_b) + EPS * max(self.scale, 1.0)
                if gain:
                    v, alpha, act, lo, hi = best
                    env.extend(alpha[None, :], np.array([act]), np.array([lo]), np.array([hi]))
                    self.backups += 1
                if gain or added:
                    env.prune()
                    if j == 0:
                        self.cL[x] = env.value(self.prior_b)
        return float(np.max(self.cL - before))

    def _inputs(self, s: int) -> tuple:
        """What `_root_backup` at state s reads: the successors' vectors (their versions) and
        the roots' lower bounds after accumulation or a reset declaration."""
        dep = self._deps.get(s)
        if dep is None:
            m, x = self.m, s // self.J
            kids = sorted({self._child(int(a), s) for a in m.instruments
                           if m.feasible[a, x] and not m.ends_at(int(a), x)})
            roots = [x] if m.declaration != "terminal" else []
            if m.feasible[m.kind == ACCUMULATE, x].any():
                roots += [int(v) for v in m.acc_kernel.row(x)[0]]
            dep = self._deps[s] = (kids, np.unique(np.array(roots, dtype=np.int64)))
        kids, roots = dep
        return tuple(self.low[k].version for k in kids), self.cL[roots].tobytes()

    def _blind_validity(self, a: int, s: int) -> tuple[float, float]:
        """Where "always take a" at solver state s obeys the rules: instruments and accumulation
        everywhere (they are never restricted), a terminal declaration where it is allowed, a
        reset declaration where it is allowed if it is also allowed at the prior after the
        reset (counter level 0)."""
        m, al = self.m, self.al
        lo, hi = float(self.alo[a, s]), float(self.ahi[a, s])
        if m.kind[a] != ActionKind.DECLARE or m.declaration == "terminal":
            return lo, hi
        if al.lo[a, 0] <= self.prior_b <= al.hi[a, 0]:
            return lo, hi
        return 1.0, 0.0

    # -- values ----------------------------------------------------------------------------

    def upper_at(self, s: int, b: np.ndarray) -> np.ndarray:
        """The upper bound at beliefs b of state s: the line of each belief's cell, or a point's
        own backed-up value where b is exactly a belief backed up before (trials revisit the
        same posteriors, bit for bit), and the prior's value at the prior of counter level 0."""
        b = np.asarray(b, dtype=float)
        c = self.grid.of_belief(b)
        v = _line_at(self.ulo[s, c], self.uhi[s, c], self.grid.blo[c], self.grid.bhi[c], b)
        pts = self.points[s]
        if pts:
            for i, bi in enumerate(b.tolist()):
                u = pts.get(bi)
                if u is not None and u < v[i]:
                    v[i] = u
        if s % self.J == 0:
            v = np.where(b == self.prior_b, np.minimum(v, self.uprior[s]), v)
        return v

    # -- backups ---------------------------------------------------------------------------

    def _lower_backup(self, s: int, b: float, slack: float = 0.0):
        """The best rule-compliant plan at (s, b) from the current vectors: (value, vec, act,
        lo, hi) or None. With `slack` > 0 the *robust* plan instead: after each outcome, among
        the vectors valid at the posterior and within `slack` of the best there, the one whose
        validity reaches furthest on both sides (in log-odds) — at most γ·slack worse at b, but
        valid on a wider interval, so the policy near b has a good plan too (the exact best
        plans of trials are valid on slivers, and between them a poor one would act)."""
        m, gamma = self.m, self.gamma
        x, j = divmod(s, self.J)
        bv = np.array([1.0 - b, b])
        best = None
        for a in range(m.n_actions):
            if not self.allowed_at(a, s, b):
                continue
            R = m.reward[a, x]
            kind = m.kind[a]
            lo, hi = float(self.alo[a, s]), float(self.ahi[a, s])
            if kind == INSTRUMENT and not m.ends_at(a, x):  # (a lost run: terminal below)
                sp = self._child(a, s)
                if m.informative[a, x]:
                    g = self.groups[a]
                    post = B.posteriors(b, g.llr)
                    env = self.low[sp]
                    rows = env.robust(post, slack) if slack > 0 else env.best(post)[0]
                    alpha = R + gamma * (g.S * env.vec[rows]).sum(axis=0)
                    f = g.finite
                    plo, phi = _preimage(env.lo[rows[f]], env.hi[rows[f]], g.llr[f])
                    lo, hi = max(lo, plo), min(hi, phi)
                else:
                    env = self.low[sp]
                    rows = env.robust(np.array([b]), slack) if slack > 0 else env.best(np.array([b]))[0]
                    alpha = R + gamma * env.vec[rows[0]]
                    lo, hi = max(lo, float(env.lo[rows[0]])), min(hi, float(env.hi[rows[0]]))
            elif kind == ACCUMULATE:
                alpha = R + gamma * m.acc_kernel.dot(x, self.cL)
            elif m.declaration == "terminal":
                alpha = R.copy()
            else:
                alpha = R + gamma * self.cL[x]
            if not lo <= b <= hi:  # rounding of the pre-image at its ends: no plan here
                continue
            val = float(alpha @ bv)
            if best is None or val > best[0]:
                best = (val, alpha, a, lo, hi)
        return best

    def _upper_q(self, s: int, b: float) -> tuple[np.ndarray, list]:
        """Upper Q of every action allowed at the point b (successors' cells), and the children
        (state, posteriors, probabilities) for the trial."""
        m, gamma = self.m, self.gamma
        x, j = divmod(s, self.J)
        bv = np.array([1.0 - b, b])
        qU = np.full(m.n_actions, -np.inf)
        kids: list = [None] * m.n_actions
        for a in range(m.n_actions):
            if not self.allowed_at(a, s, b):
                continue
            R = m.reward[a, x]
            kind = m.kind[a]
            if kind == INSTRUMENT and not m.ends_at(a, x):  # (a lost run: terminal below)
                sp = self._child(a, s)
                if m.informative[a, x]:
                    g = self.groups[a]
                    post = B.posteriors(b, g.llr)
                    p = (1.0 - b) * g.S[:, 0] + b * g.S[:, 1]
                else:
                    post, p = np.array([b]), np.array([1.0])
                u = self.upper_at(sp, post)
                qU[a] = R @ bv + gamma * float(p @ u)
                kids[a] = ("obs", sp, post, p, u)
            elif kind == ACCUMULATE:
                qU[a] = R @ bv + gamma * m.acc_kernel.dot(x, self.cU)
                kids[a] = ("acc",)
            elif m.declaration == "terminal":
                qU[a] = R @ bv
            else:
                qU[a] = R @ bv + gamma * self.cU[x]
                kids[a] = ("reset",)
        return qU, kids

    def _cell_backup(self, s: int, c: int) -> None:
        """Back up the line of cell c of state s (see the module docstring): per action allowed
        somewhere in the cell, its bound at both ends; the new chord if it is lower."""
        m, gamma, G = self.m, self.gamma, self.grid
        x, j = divmod(s, self.J)
        blo, bhi = float(G.blo[c]), float(G.bhi[c])
        if c in (0, G.n - 1) or blo == bhi:
            ends = np.array([blo])
        else:
            ends = np.array([blo, bhi])
        llo, lhi = float(self.cell_llo[c]), float(self.cell_lhi[c])
        best = np.full(len(ends), -np.inf)
        for a in range(m.n_actions):
            if not m.feasible[a, x] or self.alo[a, s] > bhi or blo > self.ahi[a, s]:
                continue
            R = m.reward[a, x]
            kind = m.kind[a]
            base = R[0] * (1 - ends) + R[1] * ends
            if kind == INSTRUMENT and not m.ends_at(a, x):  # (a lost run: terminal below)
                sp = self._child(a, s)
                if m.informative[a, x]:
                    cont = self._outcome_bound(sp, self.groups[a], ends, llo, lhi)
                else:  # the belief stays put: the same cell of the successor state
                    cont = _line_at(self.ulo[sp, c], self.uhi[sp, c], G.blo[c], G.bhi[c], ends)
            elif kind == ACCUMULATE:
                cont = np.full(len(ends), m.acc_kernel.dot(x, self.cU))
            elif m.declaration == "terminal":
                cont = np.zeros(len(ends))
            else:
                cont = np.full(len(ends), self.cU[x])
            best = np.maximum(best, base + gamma * cont)
        if len(ends) == 1:
            best = np.array([best[0], best[0]])
        if best[0] <= self.ulo[s, c] and best[1] <= self.uhi[s, c]:
            self.ulo[s, c], self.uhi[s, c] = best
        elif best.sum() < self.ulo[s, c] + self.uhi[s, c]:  # crossing chords: keep the lower one
            self.ulo[s, c], self.uhi[s, c] = best

    def _outcome_bound(self, sp: int, g: _Groups, ends: np.ndarray, llo: float, lhi: float) -> np.ndarray:
        """Σ_o P(o | b)·V_R(successor) bounded at each end b of a cell [llo, lhi] (log-odds):
        each outcome's image spans cells k0..k1 of state sp; the maximum of their lines bounds
        V_R on the image (a convex function of the posterior), and P(o | b) times a line of the
        posterior is linear in b, so the bound is convex in b and its ends bound it."""
        G = self.grid
        fin = g.finite
        with np.errstate(invalid="ignore"):  # an outer cell (±inf end) under an infinite shift
            k0 = np.where(fin, G.of_logodds(np.where(fin, llo + g.llr, 0.0)), G.of_logodds(g.llr))
            k1 = np.where(fin, G.of_logodds(np.where(fin, lhi + g.llr, 0.0)), G.of_logodds(g.llr))
        w0 = (1.0 - ends)[:, None] * g.S[None, :, 0]  # (E, G)
        w1 = ends[:, None] * g.S[None, :, 1]
        P = w0 + w1
        with np.errstate(invalid="ignore", divide="ignore"):
            post = np.where(P > 0, w1 / np.where(P > 0, P, 1.0), 0.0)
        out = np.full(post.shape, -np.inf)
        span = k1 - k0
        for d in range(int(min(span.max(initial=0), 1)) + 1):  # the one or two cells of the image
            k = np.minimum(k0 + d, k1)
            v = _line_at(self.ulo[sp, k], self.uhi[sp, k], G.blo[k], G.bhi[k], post)
            out = np.maximum(out, v)
        wide = np.flatnonzero(span > 1)  # an outer cell's image: the largest end value over the run
        if len(wide):
            out[:, wide] = _range_max(np.maximum(self.ulo[sp], self.uhi[sp]), k0[wide], k1[wide])
        return np.sum(np.where(P > 0, P * out, 0.0), axis=1)

    def backup(self, s: int, b: float):
        """Back up both bounds at (s, b): a lower plan, the cell of b (and the prior point)."""
        x, j = divmod(s, self.J)
        self.backups += 1
        best = self._lower_backup(s, b)
        if best is not None:
            _, alpha, a, lo, hi = best
            if self.low[s].add(alpha, a, lo, hi, b, self.scale) and j == 0:
                self.cL[x] = self.low[s].value(self.prior_b)
            if self.slack > 0:
                self._add_robust(s, b, lo, hi)
        if not self.cells_converged:  # after converged dense sweeps a cell backup changes nothing
            self._cell_backup(s, int(self.grid.of_belief(np.array([b]))[0]))
        qU, kids = self._upper_q(s, b)
        a_up = int(np.argmax(qU))
        u = float(qU[a_up])
        if u < self.points[s].get(b, np.inf):
            self.points[s][b] = u
        if j == 0 and b == self.prior_b and u < self.uprior[s]:
            self.uprior[s] = u
            self.cU[x] = u
        return qU, a_up, kids

    def _add_robust(self, s: int, b: float, lo: float, hi: float) -> None:
        """Add the robust plan at (s, b) where it reaches beyond the best plan's [lo, hi] and
        beats the bound there (probed halfway, in log-odds, into each widened side)."""
        rob = self._lower_backup(s, b, self.slack)
        if rob is None:
            return
        _, alpha, a, rlo, rhi = rob
        for inner, outer in ((lo, rlo), (hi, rhi)):
            if outer == inner or not 0.0 < inner < 1.0:
                continue
            li = B.logit(inner)
            lo_ = B.logit(outer) if 0.0 < outer < 1.0 else li + (-8.0 if outer < inner else 8.0)
            probe = float(B.expit(0.5 * (li + lo_)))
            if self.low[s].add(alpha, a, rlo, rhi, probe, self.scale) and s % self.J == 0 \
                    and rlo <= self.prior_b <= rhi:
                self.cL[s // self.J] = self.low[s].value(self.prior_b)

    def gap(self, s: int, b: float, qmax: float | None = None) -> float:
        u = float(self.upper_at(s, np.array([b]))[0])
        if qmax is not None:
            u = min(u, qmax)
        return u - self.low[s].value(b)

    # -- trials ----------------------------------------------------------------------------

    def _argmax(self, score: np.ndarray) -> int:
        best = np.flatnonzero(score == score.max())
        return int(best[0]) if len(best) == 1 else int(self.rng.choice(best))

    def root_gap(self) -> float:
        return float(np.max(self.cU - self.cL))

    def trial(self, max_depth: int = 200) -> None:
        gaps = self.cU - self.cL
        x0 = self._argmax(gaps)
        eps = 0.5 * float(gaps[x0])
        path = []
        s, b, t = self.state(x0, 0), self.prior_b, 0
        while t < max_depth:
            qU, a, kids = self.backup(s, b)
            path.append((s, b))
            self.sampled.add((s, round(b, 12)))
            if self.gap(s, b, float(qU[a])) <= eps * self.gamma ** (-t):
                break
            nxt = self._pick_child(kids[a], s, eps * self.gamma ** (-(t + 1)))
            if nxt is None:
                break
            s, b = nxt
            t += 1
        for s, b in reversed(path[:-1]):
            self.backup(s, b)
        self.trials += 1

    def _pick_child(self, kid, s: int, thresh: float):
        if kid is None:
            return None
        x = s // self.J
        if kid[0] == "obs":
            _, sp, post, p, u = kid
            _, lv = self.low[sp].best(post)
            score = p * ((u - lv) - thresh)
            k = self._argmax(score)
            return (sp, float(post[k])) if score[k] > 0 else None
        if kid[0] == "acc":
            nxt, p = self.m.acc_kernel.row(x)
            score = p * ((self.cU[nxt] - self.cL[nxt]) - thresh)
            k = self._argmax(score)
            return (self.state(int(nxt[k]), 0), self.prior_b) if score[k] > 0 else None
        score = (self.cU[x] - self.cL[x]) - thresh
        return (self.state(x, 0), self.prior_b) if score > 0 else None

    def run(self, precision: float, timeout: float, progress=None, max_trials: int = 10 ** 9,
            max_sweeps: int = 20) -> StopReason:
        """Dense sweeps of the upper bound until the roots' upper bounds settle (a tight upper
        bound everywhere, so trials stop where the lower bound is good), then SARSOP's trials;
        until the root gap is at most `precision`, `timeout` seconds, or Ctrl-C."""
        t0 = time.perf_counter()
        last = -1.0
        reason = StopReason.MAX_ITERATIONS
        self.slack = ROBUST_SLACK * precision
        with stop_on_sigint() as stop:
            def halt() -> bool:
                return stop.requested or time.perf_counter() - t0 > timeout

            # Dense sweeps in rounds until the root gap is at most the precision or both bounds
            # settle (the upper within 1 % of the precision): an upper sweep, then sweeps of
            # the roots alone (they carry the coupling of sample starts through accumulation,
            # at a tenth of the cost) until they stall, a full lower sweep (window plans), and
            # the roots again. On the default mission one round reaches root gap 1e-3.
            lower_done = not self.dense_lower

            def roots() -> bool:
                """Sweeps of the roots until the root gap falls by less than a tenth in one (the
                roots that still move are then not the ones the gap waits for); True once the
                gap meets the precision."""
                for _ in range(max_sweeps):
                    gap = self.root_gap()
                    if gap <= precision:
                        return True
                    if halt():
                        return False
                    self.root_sweeps += 1
                    self.sweep_lower(halt, windows=False)
                    if self.root_gap() > 0.9 * gap:
                        break
                return self.root_gap() <= precision

            for _ in range(max_sweeps):
                if halt():
                    break
                if not self.cells_converged:
                    self.sweeps += 1
                    self.cells_converged = self.sweep_upper(halt) <= 0.01 * precision
                if not lower_done and (roots() or halt()):
                    break
                if not lower_done:
                    self.lower_sweeps += 1
                    lower_done = self.sweep_lower(halt) <= STOP_FRAC * precision
                    if roots():
                        break
                if progress is not None:  # a row per round (on a large model a round takes a while)
                    last = time.perf_counter() - t0
                    progress(self.report(last))
                if self.root_gap() <= precision or (self.cells_converged and lower_done):
                    break
            while self.trials < max_trials:
                if self.root_gap() <= precision:
                    reason = StopReason.PRECISION
                    break
                if time.perf_counter() - t0 > timeout:
                    reason = StopReason.TIMEOUT
                    break
                if stop.requested:
                    reason = StopReason.INTERRUPTED
                    break
                self.trial()
                now = time.perf_counter() - t0
                if progress is not None and now - last >= 0.5:
                    progress(self.report(now))
                    last = now
        if progress is not None:
            progress(self.report(time.perf_counter() - t0))  # (the last round has its row)
        return reason

    def report(self, wall: float) -> dict:
        return {"time": wall, "trials": self.trials, "backups": self.backups, "sweeps": self.sweeps,
                "lower_sweeps": self.lower_sweeps, "root_sweeps": self.root_sweeps,
                "lower": float(self.cL[self.m.start_state]), "upper": float(self.cU[self.m.start_state]), "gap": self.root_gap(),
                "alphas": int(sum(len(e) for e in self.low))}

    def prune(self) -> None:
        """`ValidLower.prune` every state: the policy is unchanged."""
        for env in self.low:
            env.prune()

    def policy_arrays(self):
        """(alpha, action, volume, counter, valid_lo, valid_hi), rows sorted by state; only the
        vectors that act somewhere (`prune`)."""
        self.prune()
        al, ac, vo, co, lo, hi = [], [], [], [], [], []
        for s, env in enumerate(self.low):
            x, j = divmod(s, self.J)
            al.append(env.vec), ac.append(env.act), lo.append(env.lo), hi.append(env.hi)
            vo.append(np.full(len(env), x)), co.append(np.full(len(env), j))
        cat = np.concatenate
        return (cat(al), cat(ac), cat(vo).astype(np.int64), cat(co).astype(np.int64), cat(lo), cat(hi))


def planning_allowed(model: Model) -> Allowed:
    """The intervals the solver plans with. With an outcome rule the model's observed state
    carries the counter (`lifedet.rules.counter_in_state`), and every level's intervals apply
    at the states of that level; where the confidence rules imply the rule (k = 1, no
    declaration allowed at the prior) the state has no counter and the top level's intervals
    apply everywhere. A tabular model cannot carry the counter: an InputError then (the
    verifier proves the property either way)."""
    from lifedet.rules import Allowed, counter_in_state

    if model.states is not None and model.declaration != "terminal":
        # terminal: a sample lost to age ends the episode like a terminal declaration, and the
        # successors of every run are the model's own; a reset would need the next state's
        # prior, which these backups take at the same x
        raise InputError(f"{model.name}: planning inside flight rules with [resources] or an outcome "
                         "counter needs declaration = \"terminal\"; solve without the rules and prove "
                         "them with the verifier")
    al = model.allowed
    k = model.rules.min_outcomes
    if k == 0 or model.space.has_count:
        return al
    top = al.levels - 1
    if counter_in_state(model.rules, model.action_names, model.declares, float(model.prior[1])) == 1:
        # implied (k = 1, no declaration allowed at the prior): the top level's intervals
        return Allowed(lo=al.lo[:, top:top + 1].copy(), hi=al.hi[:, top:top + 1].copy(), rules=al.rules)
    raise InputError(f"{model.name}: rules.min_outcomes_before_declaration = {k} on a tabular model: "
                     "its state cannot carry the outcome counter, so lifedet plans the rule only where "
                     "confidence rules imply it (k = 1 and no declaration allowed at the prior). Drop "
                     "the rule and prove evidence_before_declaration with the verifier")


GRID_SWEEPS = 500  # the grid solver inside rules: dense sweeps of each bound, at most


def solution(model: Model, *, precision: float, timeout: float, seed: int = 0, progress=None):
    """SARSOP inside the model's rules, as a `Solution` (with validity intervals)."""
    return _solve(model, precision=precision, timeout=timeout, seed=seed, progress=progress,
                  name=NAME, trials=True)


def grid_solution(model: Model, *, precision: float, timeout: float, seed: int = 0, progress=None):
    """The dense grid solver inside the model's rules (`--solver grid`): the same two bounds as
    the ruled SARSOP, but only swept densely — the upper bound over every cell of every state,
    the lower bound's window plans and roots of every state — until the root gap is at most
    `precision` or the sweeps settle (or the timeout), with no trials. A fixed grid: its root
    gap is what that grid resolves, reported as is (stop reason `max_iterations` when it
    stays above `precision`)."""
    return _solve(model, precision=precision, timeout=timeout, seed=seed, progress=progress,
                  name="grid", trials=False)


def _solve(model: Model, *, precision: float, timeout: float, seed: int, progress, name: str,
           trials: bool):
    from lifedet.solvers.solution import Solution

    t0 = time.perf_counter()
    s = RuledSarsop(model, planning_allowed(model), seed=seed)
    t_init = time.perf_counter() - t0
    rest = max(timeout - t_init, 0.0)  # the timeout bounds the whole solve
    if trials:
        reason = s.run(precision, rest, progress)
    else:
        reason = s.run(precision, rest, progress, max_trials=0, max_sweeps=GRID_SWEEPS)
        if reason == StopReason.MAX_ITERATIONS and s.root_gap() <= precision:
            reason = StopReason.PRECISION
        elif time.perf_counter() - t0 > timeout:
            reason = StopReason.TIMEOUT
    alpha, action, volume, counter, lo, hi = s.policy_arrays()
    return Solution(solver=name, version=VERSION, start=model.start_state, alpha=alpha, action=action, volume=volume,
                    root_lower=s.cL.copy(), root_upper=s.cU.copy(),
                    iterations={"trials": s.trials, "backups": s.backups, "distinct_beliefs": len(s.sampled),
                                "upper_sweeps": s.sweeps, "lower_sweeps": s.lower_sweeps,
                                "root_sweeps": s.root_sweeps},
                    stop_reason=reason, wall_s=time.perf_counter() - t0,
                    options={"precision": precision, "timeout": timeout, "seed": seed,
                             "rules": model.rules.as_dict(), "cell_width": s.grid.h},
                    timing={"init_s": round(t_init, 6)}, valid_lo=lo, valid_hi=hi)
