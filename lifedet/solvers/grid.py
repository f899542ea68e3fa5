"""Certified dense-grid reference solver for two hidden classes.

At every volume the belief is gridded uniformly in log-odds, l_k = l_prior + (k − k0)·h with
h a power of two (so the prior is a grid point and offsets are exact), plus the two certainty
points b = 0 and b = 1. Two bounds are iterated together (Gauss–Seidel over volumes):

* **upper**: values at the grid points, interpolated by chords in b. The optimal value is
  convex in b, so chords of an upper bound are an upper bound; the Bellman backup of an upper
  bound is an upper bound. Initialised from the fast informed bound.
* **lower**: one alpha vector per grid point, backed up from the current vectors (every backup
  of valid lower-bound vectors is a valid lower-bound vector, whatever vector it picks for each
  outcome). Initialised from blind policies.

The optimum lies in [lower, upper] at every belief, so the solver's answer is an interval.
Speed comes from the log-odds grid: a Bayes update is the shift l ↦ l + llr(o), so every
posterior of grid point j under outcome o falls in segment j + ⌊llr(o)/h⌋ — the same offset
for every j. Outcomes are summed per offset, and the backup over all grid points becomes one
correlation per hidden class, done by FFT.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft

from lifedet import belief as B
from lifedet.errors import InputError
from lifedet.model import ActionKind, Model
from lifedet.policy import envelope
from lifedet.solvers.bounds import blind_lower_bound, fast_informed_bound
from lifedet.solvers.interrupt import stop_on_sigint
from lifedet.solvers.solution import Solution
from lifedet.vocab import StopReason

NAME = "grid"
VERSION = "1"


@dataclass(frozen=True)
class GridResult:
    alpha: np.ndarray  # pruned lower-bound vectors (policy rows)
    action: np.ndarray
    volume: np.ndarray
    root_lower: np.ndarray  # (X,) at the prior
    root_upper: np.ndarray  # (X,)
    sweeps: int
    wall_s: float
    stop_reason: StopReason
    grid_points: int
    spacing: float

    @property
    def root_gap(self) -> float:
        return float(np.max(self.root_upper - self.root_lower))


@dataclass
class _Instrument:
    """Outcome offsets of one instrument on the grid: dense per-offset likelihood sums."""

    dmin: int
    S: np.ndarray  # (2, M) summed likelihoods per offset d = dmin..dmin+M-1
    plus: np.ndarray  # (2,) outcomes impossible under class 0 (posterior b = 1)
    minus: np.ndarray  # (2,) outcomes impossible under class 1 (posterior b = 0)
    nfft: int = 0
    FS: np.ndarray | None = None  # rfft of reversed S, per class


def _offsets(model: Model, a: int, h: float, G: int) -> _Instrument:
    g = B.group_outcomes(model.obs[a])
    fin = np.isfinite(g.llr)
    d = np.floor(g.llr[fin] / h).astype(np.int64)
    d = np.clip(d, -G - 1, G + 1)  # beyond the grid every offset clips to the same segment
    dmin = int(d.min()) if len(d) else 0
    M = int(d.max()) - dmin + 1 if len(d) else 1
    S = np.zeros((2, M))
    np.add.at(S.T, d - dmin, g.lik[fin])
    plus = g.lik[g.llr == np.inf].sum(axis=0) if np.any(g.llr == np.inf) else np.zeros(2)
    minus = g.lik[g.llr == -np.inf].sum(axis=0) if np.any(g.llr == -np.inf) else np.zeros(2)
    inst = _Instrument(dmin=dmin, S=S, plus=plus, minus=minus)
    L = G + M - 1  # padded segment array length
    inst.nfft = sfft.next_fast_len(L + M - 1, real=True)
    inst.FS = sfft.rfft(S[:, ::-1], inst.nfft, axis=1)
    return inst


def _correlate(inst: _Instrument, seg: np.ndarray, G: int) -> np.ndarray:
    """C[..., y, j] = Σ_d S[y, d] · seg[..., y, clip(j + d + 1, 0, G)] for j = 0..G-1.

    `seg` has shape (..., 2, G+1): one row per segment of the padded grid (segment 0 = [b=0,
    first grid point], segment G = [last grid point, b=1])."""
    M = inst.S.shape[1]
    t = np.arange(inst.dmin + 1, inst.dmin + G + M)  # segment index needed for each padded slot
    pad = seg[..., np.clip(t, 0, G)]
    F = sfft.rfft(pad, inst.nfft, axis=-1)
    out = sfft.irfft(F * inst.FS, inst.nfft, axis=-1)
    return out[..., M - 1: M - 1 + G]


def solve(model: Model, *, precision: float, timeout: float, points: int = 4001,
          spacing: float = 1.0 / 64, tol: float = 1e-13, max_sweeps: int = 100_000,
          progress=None) -> GridResult:
    """Iterate both bounds until the root gap is at most `precision`, a sweep changes nothing
    by more than `tol`, or `timeout` seconds pass (precision 0 iterates to convergence).
    `progress(sweep, wall, root_lower, root_upper)` is called after each sweep; Ctrl-C stops
    after the current volume update with valid bounds."""
    if model.n_hidden != 2:
        raise InputError(f"{model.name}: the grid solver handles two hidden classes; this "
                         f"model has {model.n_hidden} ({', '.join(model.hidden_states)})")
    if points < 3:
        raise ValueError("points must be >= 3")
    if spacing <= 0 or math.frexp(spacing)[0] != 0.5:
        raise ValueError("spacing must be a power of two (exact grid offsets)")
    t0 = time.perf_counter()
    X, A, G, gamma = model.n_volumes, model.n_actions, points, model.discount
    h = spacing
    lp = B.prior_logodds(model.prior)
    k0 = int(np.clip(round((G - 1) / 2 - lp / h), 0, G - 1))  # prior's grid index
    l = lp + (np.arange(G) - k0) * h
    bel = np.zeros((G + 2, 2))  # padded points: 0 -> b=0, 1..G grid, G+1 -> b=1
    bel[0] = (1.0, 0.0)
    bel[G + 1] = (0.0, 1.0)
    bel[1:G + 1, 0] = B.expit(-l)
    bel[1:G + 1, 1] = B.expit(l)
    prior_pt = k0 + 1  # padded index of the prior
    mid = np.zeros((G + 1, 2))  # a belief inside each segment, where lower vectors are chosen
    mid[0], mid[G] = bel[0], bel[G + 1]
    lm = l[:-1] + h / 2
    mid[1:G, 0], mid[1:G, 1] = B.expit(-lm), B.expit(lm)

    insts = {int(a): _offsets(model, int(a), h, G) for a in model.instruments}

    # upper: values at padded points; lower: a vector per padded point
    fib = fast_informed_bound(model)
    U = np.max(fib @ bel.T, axis=0)  # (X, G+2)
    blind = blind_lower_bound(model)
    vals = np.einsum("axy,py->axp", blind, bel)
    vals[~model.feasible] = -np.inf  # never start from an infeasible action's vector
    best = np.argmax(vals, axis=0)  # (X, G+2)
    Lvec = blind[best, np.arange(X)[:, None]]  # (X, G+2, 2)
    Lact = best.copy()

    def sweep(stop) -> float:
        """One Gauss–Seidel pass over volumes (ascending: instruments lead to lower volumes,
        which are then already updated). Returns the largest change of either bound."""
        dmax = 0.0
        for x in range(X):
            if stop.requested:
                return math.inf
            cand_u = np.full((A, G + 2), -np.inf)
            cand_v = np.zeros((A, G + 2, 2))
            for a in range(A):
                if not model.feasible[a, x]:
                    continue
                cand_u[a], cand_v[a] = backup(a, x)
            newU = np.minimum(U[x], cand_u.max(axis=0))
            lv = np.einsum("apy,py->ap", cand_v, bel)
            lv[~model.feasible[:, x]] = -np.inf
            a_best = np.argmax(lv, axis=0)
            new_val = lv[a_best, np.arange(G + 2)]
            old_val = np.einsum("py,py->p", Lvec[x], bel)
            better = new_val > old_val
            dmax = max(dmax, float(np.max(U[x] - newU)),
                       float(np.max(np.where(better, new_val - old_val, 0.0))))
            U[x] = newU
            Lvec[x, better] = cand_v[a_best[better], np.flatnonzero(better)]
            Lact[x, better] = a_best[better]
            _spread(Lvec[x], Lact[x], bel)
        return dmax

    def backup(a: int, x: int) -> tuple[np.ndarray, np.ndarray]:
        """(upper value at every padded point, lower-bound vector for every padded point)."""
        R = model.reward[a, x]
        k = model.kind[a]
        if k == ActionKind.INSTRUMENT and not model.ends_at(a, x):
            xp = model.next_volume[a, x]
            if not model.informative[a, x]:  # the single uninformative outcome: b stays put
                return bel @ R + gamma * U[xp], R + gamma * Lvec[xp]
            inst = insts[a]
            stack = np.stack([_chords(bel, U[xp]).T, _best_at(Lvec[xp], mid).T])  # (2, 2, G+1)
            C = _correlate(inst, stack, G)  # (2 bounds, 2 classes, G)
            C += inst.plus[:, None] * stack[:, :, G][..., None] + inst.minus[:, None] * stack[:, :, 0][..., None]
            vu, vl = np.empty((G + 2, 2)), np.empty((G + 2, 2))
            vu[1:G + 1], vl[1:G + 1] = C[0].T, C[1].T
            # certainty points stay certain: there the class's own value continues
            vu[0], vu[G + 1] = (U[xp, 0], 0.0), (0.0, U[xp, G + 1])
            vl[0] = _best_at(Lvec[xp], bel[[0]])[0]
            vl[G + 1] = _best_at(Lvec[xp], bel[[G + 1]])[0]
            return np.einsum("py,py->p", bel, R + gamma * vu), R + gamma * vl
        if k == ActionKind.ACCUMULATE:  # a fresh sample (prior belief) at each new volume
            cu = model.acc_kernel.dot(x, U[:, prior_pt])
            cl = model.acc_kernel.dot(x, Lvec[:, prior_pt] @ model.prior)
            return bel @ R + gamma * cu, np.broadcast_to(R + gamma * cl, (G + 2, 2))
        if model.declaration == "terminal":  # a declaration, or a sample lost to age
            return bel @ R, np.broadcast_to(R, (G + 2, 2))
        xn = model.next_volume[a, x]  # reset: the prior at the next observed state
        cu, cl = U[xn, prior_pt], Lvec[xn, prior_pt] @ model.prior
        return bel @ R + gamma * cu, np.broadcast_to(R + gamma * cl, (G + 2, 2))

    sweeps, reason = 0, StopReason.MAX_ITERATIONS
    with stop_on_sigint() as stop:
        while sweeps < max_sweeps:
            dmax = sweep(stop)
            sweeps += 1
            root_lower = Lvec[:, prior_pt] @ model.prior
            root_upper = U[:, prior_pt]
            wall = time.perf_counter() - t0
            if progress is not None:
                progress(sweeps, wall, root_lower, root_upper)
            if stop.requested:
                reason = StopReason.INTERRUPTED
                break
            if float(np.max(root_upper - root_lower)) <= precision:
                reason = StopReason.PRECISION
                break
            if dmax < tol:
                reason = StopReason.CONVERGED
                break
            if wall > timeout:
                reason = StopReason.TIMEOUT
                break
    alpha, action, volume = _prune(Lvec, Lact)
    root_lower = np.array([np.max(alpha[volume == x] @ model.prior) for x in range(X)])
    return GridResult(alpha=alpha, action=action, volume=volume, root_lower=root_lower,
                      root_upper=U[:, prior_pt].copy(), sweeps=sweeps,
                      wall_s=time.perf_counter() - t0, stop_reason=reason, grid_points=G,
                      spacing=h)


def _chords(bel: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Alpha of the chord through consecutive points: α·bel[s] = u[s], α·bel[s+1] = u[s+1]."""
    p, q = bel[:-1], bel[1:]
    us, ut = u[:-1], u[1:]
    det = p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]
    a0 = (us * q[:, 1] - ut * p[:, 1]) / det
    a1 = (p[:, 0] * ut - q[:, 0] * us) / det
    return np.stack([a0, a1], axis=1)


def _best_at(vecs: np.ndarray, beliefs: np.ndarray) -> np.ndarray:
    """For each belief, the better of the vectors stored at the two nearest padded points
    (segment s lies between points s and s+1). With one belief per point, the point's own."""
    if len(beliefs) == 1:
        v = vecs @ beliefs[0]
        return vecs[[int(np.argmax(v))]]
    left, right = vecs[:-1], vecs[1:]
    vl = np.einsum("sy,sy->s", left, beliefs)
    vr = np.einsum("sy,sy->s", right, beliefs)
    return np.where((vr > vl)[:, None], right, left)


def _spread(vecs: np.ndarray, acts: np.ndarray, bel: np.ndarray) -> None:
    """Let each point adopt a neighbour's vector where it is better there (in place)."""
    for shift in (1, -1):
        nb = np.roll(vecs, shift, axis=0)
        nba = np.roll(acts, shift)
        own = np.einsum("py,py->p", vecs, bel)
        other = np.einsum("py,py->p", nb, bel)
        take = other > own
        take[0 if shift == 1 else -1] = False
        vecs[take] = nb[take]
        acts[take] = nba[take]


def _prune(Lvec: np.ndarray, Lact: np.ndarray):
    """Keep, per volume, only the distinct vectors on the upper envelope."""
    al, ac, vo = [], [], []
    for x in range(Lvec.shape[0]):
        key = np.concatenate([Lvec[x], Lact[x][:, None].astype(float)], axis=1)
        uniq = np.unique(key, axis=0)
        vecs, acts = uniq[:, :2], uniq[:, 2].astype(np.int64)
        _, prow, orow = envelope(vecs)
        keep = np.unique(np.concatenate([prow, orow]))
        al.append(vecs[keep])
        ac.append(acts[keep])
        vo.append(np.full(len(keep), x))
    return np.concatenate(al), np.concatenate(ac), np.concatenate(vo).astype(np.int64)


def solution(model: Model, *, precision: float, timeout: float, seed: int = 0, progress=None) -> Solution:
    """`solve` as a `Solution` (the registry's interface; the grid is deterministic: no seed)."""
    def grid_progress(sweep, wall, lo, up):
        if progress is not None:
            progress({"time": wall, "sweeps": sweep, "lower": float(lo[0]),
                      "upper": float(up[0]), "gap": float((up - lo).max())})

    r = solve(model, precision=precision, timeout=timeout, progress=grid_progress)
    return Solution(solver=NAME, version=VERSION, start=model.start_state, alpha=r.alpha, action=r.action, volume=r.volume,
                    root_lower=r.root_lower, root_upper=r.root_upper, iterations={"sweeps": r.sweeps},
                    stop_reason=r.stop_reason, wall_s=r.wall_s,
                    options={"precision": precision, "timeout": timeout if math.isfinite(timeout) else None,
                             "grid_points": r.grid_points, "spacing": r.spacing})
