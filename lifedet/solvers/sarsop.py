"""SARSOP (Kurniawati, Hsu & Lee, RSS 2008) on the mixed-observability model.

The volume is observed exactly and two classes are hidden, so every bound lives on the
interval b ∈ [0, 1] of one volume level:

* lower bound Γ_x — alpha vectors of volume x, kept as their exact upper envelope (pruning of
  dominated vectors is exact in one dimension); initialised from blind policies;
* upper bound — points (b, v) of volume x, kept as their lower convex hull and interpolated by
  chords; initialised from the fast informed bound (its kinks and corners). For two classes
  this is the LP interpolation that SARSOP's sawtooth approximates, and it is never looser.

The loop is the paper's: sample a trial from the root with the largest gap, following the
upper-bound action and the outcome with the largest weighted excess uncertainty, until the gap
at depth t is below ε·γ^−t with ε = 0.5 × the root gap; back up along the trial forward and
backward; stop at the target root gap or the timeout. Backups are vectorised over outcome
groups (outcomes with equal log-likelihood ratio share a posterior: 5750 HRMS outcomes collapse
to about 420), and the Bayes update is an addition in log-odds.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from lifedet import belief as B
from lifedet.errors import InputError
from lifedet.model import ActionKind, Model
from lifedet.solvers.bounds import blind_lower_bound, fast_informed_bound
from lifedet.solvers.interrupt import stop_on_sigint
from lifedet.solvers.solution import Solution
from lifedet.vocab import StopReason

NAME = "sarsop"
VERSION = "1"
EPS = 1e-14  # improvements smaller than this (relative to the value scale) are ignored


# ---------------------------------------------------------------------------------------------
# the two bounds of one volume level


class LowerEnvelope:
    """Upper envelope of alpha vectors on b ∈ [0, 1]: piece k is `vec[k]` on [edges[k], edges[k+1]]."""

    def __init__(self, vec: np.ndarray, act: int):
        self.edges = np.array([0.0, 1.0])
        self.vec = np.asarray(vec, dtype=float)[None, :]
        self.act = np.array([act], dtype=np.int64)

    def lookup(self, b: np.ndarray) -> np.ndarray:
        return np.searchsorted(self.edges[1:-1], b, side="right")

    def value(self, b):
        v = self.vec[self.lookup(b)]
        return v[..., 0] * (1.0 - b) + v[..., 1] * b

    def add(self, vec: np.ndarray, act: int, scale: float) -> bool:
        """Insert a line where it beats the envelope by more than the tolerance; True if the
        envelope rose. The envelope is convex and the line linear, so the line wins on one
        interval [lo, hi], which replaces the pieces there."""
        c0, c1 = float(vec[0]), float(vec[1])
        e, V = self.edges, self.vec
        m = len(V)
        pv = np.vstack([V, V[-1:]])  # the piece starting at each edge (the last edge: last piece)
        gain = (c0 * (1 - e) + c1 * e) - (pv[:, 0] * (1 - e) + pv[:, 1] * e)
        win = np.flatnonzero(gain > EPS * max(scale, 1.0))
        if len(win) == 0:
            return False
        i, j = int(win[0]), int(win[-1])
        lo = 0.0 if i == 0 else _crossing(V[i - 1], c0, c1, e[i - 1], e[i])
        hi = 1.0 if j == m else _crossing(V[j], c0, c1, e[j], e[j + 1])
        edges = np.concatenate((e[:i], [lo, hi], e[j + 1:]))
        vecs = np.concatenate((V[:i], [[c0, c1]], V[j:]))
        acts = np.concatenate((self.act[:i], [act], self.act[j:]))
        keep = np.diff(edges) > 0
        if not keep.all():
            edges = np.concatenate((edges[:1], edges[1:][keep]))
            vecs, acts = vecs[keep], acts[keep]
        self.edges, self.vec, self.act = edges, vecs, acts
        return True


def _crossing(v: np.ndarray, c0: float, c1: float, lo: float, hi: float) -> float:
    """Where the line (c0, c1) crosses vector v, clipped to the piece [lo, hi]."""
    ds = (c1 - c0) - (v[1] - v[0])
    if ds == 0:
        return lo
    return float(min(max((v[0] - c0) / ds, lo), hi))


class UpperHull:
    """Lower convex hull of upper-bound points (b, v), b = 0 and 1 always present."""

    def __init__(self, v0: float, v1: float):
        self.b = np.array([0.0, 1.0])
        self.v = np.array([v0, v1], dtype=float)

    def value(self, b):
        return np.interp(b, self.b, self.v)

    def add(self, b: float, v: float, scale: float) -> bool:
        """Insert (b, v) if it lowers the bound there; neighbours that leave the hull go."""
        tol = EPS * max(scale, 1.0)
        k = int(np.searchsorted(self.b, b))
        if k < len(self.b) and self.b[k] == b:
            if v < self.v[k] - tol:
                self.v[k] = v
                self._repair(k)
                return True
            return False
        if v >= float(np.interp(b, self.b, self.v)) - tol:
            return False
        self.b = np.insert(self.b, k, b)
        self.v = np.insert(self.v, k, v)
        self._repair(k)
        return True

    def _repair(self, k: int) -> None:
        b, v = list(self.b), list(self.v)
        # left: remove points not strictly below the chord from their left neighbour to k
        while k >= 2 and _not_below(b[k - 2], v[k - 2], b[k - 1], v[k - 1], b[k], v[k]):
            del b[k - 1], v[k - 1]
            k -= 1
        while k <= len(b) - 3 and _not_below(b[k], v[k], b[k + 1], v[k + 1], b[k + 2], v[k + 2]):
            del b[k + 1], v[k + 1]
        self.b, self.v = np.array(b), np.array(v)


def _not_below(b0, v0, b1, v1, b2, v2) -> bool:
    """True if the middle point is on or above the chord of its neighbours (then redundant)."""
    return (v1 - v0) * (b2 - b0) >= (v2 - v0) * (b1 - b0)


# ---------------------------------------------------------------------------------------------
# the solver state


@dataclass
class _Groups:
    llr: np.ndarray
    S0: np.ndarray
    S1: np.ndarray
    S: np.ndarray


class Sarsop:
    """Mutable solver state for one run: the bounds of every volume, caches of their values at
    the prior, counters. `run()` is the main loop."""

    def __init__(self, model: Model, seed: int = 0):
        if model.n_hidden != 2:
            raise InputError(f"{model.name}: the SARSOP solver handles two hidden classes; this "
                             f"model has {model.n_hidden} ({', '.join(model.hidden_states)})")
        self.m = model
        self.rng = np.random.default_rng(seed)
        self.gamma = model.discount
        self.X = model.n_volumes
        self.prior_b = float(model.prior[1])
        self.scale = float(np.max(np.abs(model.reward[model.feasible])))
        self.groups: dict[int, _Groups] = {}
        for a in model.instruments:
            g = B.group_outcomes(model.obs[a])
            self.groups[int(a)] = _Groups(g.llr, g.lik[:, 0].copy(), g.lik[:, 1].copy(), g.lik)
        self.backups = 0
        self.trials = 0
        self.sampled: set[tuple[int, float]] = set()  # distinct beliefs visited (12 decimals)
        self._init_bounds()

    # -- initial bounds --------------------------------------------------------------------

    def _init_bounds(self) -> None:
        m = self.m
        blind = blind_lower_bound(m)
        fib = fast_informed_bound(m)
        self.low: list[LowerEnvelope] = []
        self.up: list[UpperHull] = []
        for x in range(self.X):
            feas = np.flatnonzero(m.feasible[:, x])
            # start from the best blind vector at the prior, then add the others
            order = feas[np.argsort(-(blind[feas, x] @ m.prior), kind="stable")]
            env = LowerEnvelope(blind[order[0], x], int(order[0]))
            for a in order[1:]:
                env.add(blind[a, x], int(a), self.scale)
            self.low.append(env)
            q = fib[:, x, :]  # FIB lines; the bound is their upper envelope, convex
            hull = UpperHull(float(q[:, 0].max()), float(q[:, 1].max()))
            for b in _kinks(q):
                hull.add(b, float(np.max(q[:, 0] * (1 - b) + q[:, 1] * b)), self.scale)
            self.up.append(hull)
        self.cL = np.array([self.low[x].value(self.prior_b) for x in range(self.X)])
        self.cU = np.array([self.up[x].value(self.prior_b) for x in range(self.X)])

    # -- backup ----------------------------------------------------------------------------

    def _posteriors(self, a: int, b: float) -> tuple[np.ndarray, np.ndarray]:
        """Posterior b and probability of every outcome group of instrument a at belief b:
        in log-odds the update is l + llr(group); certainty groups give exactly 0 or 1."""
        g = self.groups[a]
        return B.posteriors(b, g.llr), (1.0 - b) * g.S0 + b * g.S1

    def backup(self, x: int, b: float) -> tuple[np.ndarray, int, list]:
        """Point-based backup at (x, b): improves both bounds there. Returns (Q_upper per
        action, best upper action, children per action for sampling)."""
        m, gamma = self.m, self.gamma
        A = m.n_actions
        qU = np.full(A, -np.inf)
        best_vec, best_val, best_act = None, -np.inf, -1
        bv = np.array([1.0 - b, b])
        kids: list = [None] * A
        for a in range(A):
            if not m.feasible[a, x]:
                continue
            R = m.reward[a, x]
            kind = m.kind[a]
            ends = kind == ActionKind.DECLARE or m.ends_at(a, x)  # the sample is over
            if ends and m.declaration == "terminal":
                alpha = R.copy()
                qU[a] = R @ bv
            elif ends:  # reset: a new sample (the prior) at the next observed state
                xp = int(m.next_volume[a, x])
                alpha = R + gamma * self.cL[xp]
                qU[a] = R @ bv + gamma * self.cU[xp]
                kids[a] = ("reset", xp)
            elif kind == ActionKind.INSTRUMENT:
                xp = int(m.next_volume[a, x])
                if m.informative[a, x]:
                    post, p = self._posteriors(a, b)
                    S = self.groups[a].S
                else:  # the single uninformative outcome: the belief stays put
                    post, p, S = np.array([b]), np.array([1.0]), np.ones((1, 2))
                env, hull = self.low[xp], self.up[xp]
                vecs = env.vec[env.lookup(post)]
                uvals = hull.value(post)
                alpha = R + gamma * (S * vecs).sum(axis=0)
                qU[a] = R @ bv + gamma * float(p @ uvals)
                lvals = vecs[:, 0] * (1.0 - post) + vecs[:, 1] * post
                kids[a] = ("obs", xp, post, p, uvals - lvals)
            else:  # accumulate
                K = m.acc_kernel
                alpha = R + gamma * K.dot(x, self.cL)
                qU[a] = R @ bv + gamma * K.dot(x, self.cU)
                kids[a] = ("acc",)
            val = float(alpha @ bv)
            if val > best_val:
                best_vec, best_val, best_act = alpha, val, a
        self.backups += 1
        assert best_vec is not None, "no feasible action at a volume (the model guarantees accumulate)"
        if self.low[x].add(best_vec, best_act, self.scale):
            self.cL[x] = self.low[x].value(self.prior_b)
        a_up = int(np.argmax(qU))
        if self.up[x].add(b, float(qU[a_up]), self.scale):
            self.cU[x] = self.up[x].value(self.prior_b)
        return qU, a_up, kids

    def gap(self, x: int, b: float) -> float:
        return float(self.up[x].value(b) - self.low[x].value(b))

    # -- trials ----------------------------------------------------------------------------

    def _argmax(self, score: np.ndarray) -> int:
        """Index of the largest score, ties broken by the run's seeded generator."""
        best = np.flatnonzero(score == score.max())
        return int(best[0]) if len(best) == 1 else int(self.rng.choice(best))

    def trial(self, max_depth: int = 200) -> None:
        """One SARSOP trial from the root with the largest gap; backups forward and backward."""
        gaps = self.cU - self.cL
        x0 = self._argmax(gaps)
        eps = 0.5 * float(gaps[x0])
        path = []
        x, b, t = x0, self.prior_b, 0
        while t < max_depth:
            qU, a, kids = self.backup(x, b)
            path.append((x, b))
            self.sampled.add((x, round(b, 12)))
            if self.gap(x, b) <= eps * self.gamma ** (-t):
                break
            nxt = self._pick_child(kids[a], x, eps * self.gamma ** (-(t + 1)))
            if nxt is None:
                break
            x, b = nxt
            t += 1
        for x, b in reversed(path[:-1]):
            self.backup(x, b)
        self.trials += 1

    def _pick_child(self, kid, x: int, thresh: float):
        if kid is None:
            return None
        if kid[0] == "obs":
            _, xp, post, p, gaps = kid
            score = p * (gaps - thresh)
            k = self._argmax(score)
            if score[k] <= 0:
                return None
            return xp, float(post[k])
        if kid[0] == "acc":  # scored on the kernel's positive entries; the others score 0
            nxt, p = self.m.acc_kernel.row(x)
            score = p * ((self.cU[nxt] - self.cL[nxt]) - thresh)
            if score.max() > 0 or len(p) == self.X:
                k = self._argmax(score)
                return (int(nxt[k]), self.prior_b) if score[k] > 0 else None
            # no child: the entries of probability 0 tie at 0 with any score-0 entry, and that
            # tie is drawn as on the whole row, so the seeded stream stays the same
            ties = self.X - len(p) + int(np.count_nonzero(score == 0))
            if ties > 1:
                self.rng.choice(ties)
            return None
        xp = kid[1]  # reset: the prior at the next observed state
        score = (self.cU[xp] - self.cL[xp]) - thresh
        return (xp, self.prior_b) if score > 0 else None

    # -- main loop -------------------------------------------------------------------------

    def root_gap(self) -> float:
        return float(np.max(self.cU - self.cL))

    def run(self, precision: float, timeout: float, progress=None, max_trials: int = 10**9) -> StopReason:
        """Trials until the root gap is at most `precision`, `timeout` seconds, or Ctrl-C."""
        t0 = time.perf_counter()
        last_report = -1.0
        reason = StopReason.MAX_ITERATIONS
        with stop_on_sigint() as stop:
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
                if progress is not None and now - last_report >= 0.5:
                    progress(self.report(now))
                    last_report = now
        if progress is not None:
            progress(self.report(time.perf_counter() - t0))
        return reason

    def report(self, wall: float) -> dict:
        return {"time": wall, "trials": self.trials, "backups": self.backups,
                "lower": float(self.cL[self.m.start_state]), "upper": float(self.cU[self.m.start_state]), "gap": self.root_gap(),
                "alphas": int(sum(len(e.vec) for e in self.low))}

    def policy_arrays(self):
        al, ac, vo = [], [], []
        for x, env in enumerate(self.low):
            al.append(env.vec), ac.append(env.act), vo.append(np.full(len(env.act), x))
        return np.concatenate(al), np.concatenate(ac), np.concatenate(vo).astype(np.int64)


def _kinks(q: np.ndarray) -> list[float]:
    """Breakpoints in (0, 1) of the upper envelope of lines q[a,0](1−b) + q[a,1]b."""
    from lifedet.policy import envelope

    finite = np.all(np.isfinite(q), axis=1) & (q.max(axis=1) > -1e300)
    pts, _, _ = envelope(q[finite])
    return [float(p) for p in pts[1:-1]]


def solution(model: Model, *, precision: float, timeout: float, seed: int = 0,
             progress=None) -> Solution:
    t0 = time.perf_counter()
    s = Sarsop(model, seed=seed)
    t_init = time.perf_counter() - t0
    reason = s.run(precision, timeout, progress)
    alpha, action, volume = s.policy_arrays()
    return Solution(solver=NAME, version=VERSION, start=model.start_state, alpha=alpha, action=action, volume=volume,
                    root_lower=s.cL.copy(), root_upper=s.cU.copy(),
                    iterations={"trials": s.trials, "backups": s.backups,
                                "distinct_beliefs": len(s.sampled)},
                    stop_reason=reason, wall_s=time.perf_counter() - t0,
                    options={"precision": precision, "timeout": timeout, "seed": seed},
                    timing={"init_s": round(t_init, 6)})
