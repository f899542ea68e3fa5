"""Window plans: rule-compliant plans valid on whole windows of the log-odds line, so that every
undecided belief has a decent plan (the coverage of the ruled lower bound, `lifedet.solvers.ruled`).

A plan backed up at one belief is valid on its validity interval only, often a sliver: after one
of HRMS's ~420 outcome groups the posterior lands just inside a declaration threshold, and a
little further the plan breaks the rule. A posterior that no plan covers falls to a blind plan
that never declares (on the default mission −1.7, against an optimum near −0.1), and the roots'
lower bounds lose P(outcome) × 1.6 for every such posterior, at every depth of the tree.

Window plans guarantee coverage. Level k of a state holds, for every centre c of a log-odds grid
with spacing h/2, a plan valid on at least the window [c − r_k, c + r_k], r_k = h/2 + k·h/4.
After outcome o the window's image is the window of the same width centred at m = c + llr_o, and
the child's level-(k + 1) window at the grid centre nearest m contains it (that centre is within
h/4 = r_(k+1) − r_k of m). So after every outcome a level-k plan can take the child's
level-(k + 1) plan, or any child vector valid on the whole image (a declaration allowed there, the
child's best plan at the posterior where it is valid on the image, a blind plan); it is then valid
on its whole window by construction. The top level has only the latter. Values fall with the
level, but level k is reached only after k undecided outcomes.

The plans join the state's `ValidLower` (the policy may act by them); each is a real conditional
plan, its validity the exact pre-image of its children's intervals, so the bound stays sound.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from lifedet import belief as B
from lifedet import native
from lifedet.model import ActionKind

if TYPE_CHECKING:
    from lifedet.solvers.ruled import RuledSarsop

# the action kinds the hot loops compare with (an enum's class attribute costs a microsecond)
INSTRUMENT, ACCUMULATE = ActionKind.INSTRUMENT, ActionKind.ACCUMULATE

WIDTH = 0.5  # h: the width of a level-0 window, in log-odds
LEVELS = 4  # levels 0 .. LEVELS − 1
MARGIN = 1.0  # the centres cover the undecided beliefs and this much (log-odds) beyond


def _logit(b: np.ndarray) -> np.ndarray:
    """log-odds as `ValidLower.logits` computes them (−inf at 0, inf at 1)."""
    with np.errstate(divide="ignore"):
        return np.log(b) - np.log1p(-b)


class Windows:
    """The window plans of every solver state: per state s, level k and centre i a vector
    alpha[s, k, i] valid on [lo, hi] ⊇ its window (ok[s, k, i]: a plan exists)."""

    def __init__(self, sv: RuledSarsop, lo_range: float, hi_range: float):
        m = sv.m
        self.sv = sv
        self.step = WIDTH / 2
        self.r = WIDTH / 2 + np.arange(LEVELS) * (WIDTH / 4)
        lp = B.logit(sv.prior_b)
        k = np.arange(int(np.floor(lo_range / self.step)), int(np.ceil(hi_range / self.step)) + 1)
        grid = lp + k * self.step
        # undecided: no declaration allowed at some state; the centres span those beliefs ± MARGIN
        b = B.expit(grid)
        decl = np.flatnonzero(m.kind == ActionKind.DECLARE)
        allowed = np.zeros((sv.S, len(grid)), dtype=bool)
        for d in decl:
            allowed |= (sv.alo[d][:, None] <= b[None, :]) & (b[None, :] <= sv.ahi[d][:, None])
        und = np.flatnonzero((~allowed).any(axis=0))
        if len(und) == 0:
            und = np.array([int(np.argmin(np.abs(grid - lp)))])
        pad = int(np.ceil(MARGIN / self.step))
        lo_i, hi_i = max(int(und[0]) - pad, 0), min(int(und[-1]) + pad, len(grid) - 1)
        self.C = grid[lo_i:hi_i + 1]
        self.C0 = float(self.C[0])
        self.bc = B.expit(self.C)
        L, M = LEVELS, len(self.C)
        self.wlo = self.C[None, :] - self.r[:, None]  # (L, M) window ends, log-odds
        self.whi = self.C[None, :] + self.r[:, None]
        self.alpha = np.zeros((sv.S, L, M, 2))
        self.lo = np.ones((sv.S, L, M))
        self.hi = np.zeros((sv.S, L, M))
        self.llo = np.full((sv.S, L, M), np.inf)
        self.lhi = np.full((sv.S, L, M), -np.inf)
        self.ok = np.zeros((sv.S, L, M), dtype=bool)
        self.act = np.zeros((sv.S, L, M), dtype=np.int64)
        self._image_cache: dict[int, tuple] = {}
        self._still = (np.zeros(1), np.ones((1, 2)), np.ones(1, dtype=bool))  # a run that keeps the belief
        # the blind plans of every state with their validity in log-odds (`RuledSarsop.blinds`)
        self.blind = [(np.ascontiguousarray(vec), _logit(lo), _logit(hi)) for vec, _, lo, hi in sv.blinds]
        self._blind_c = []
        for bv, bl, bh in self.blind:
            c = native.Arrays(vec=(bv, "f8"), lo=(bl, "f8"), hi=(bh, "f8"))
            c.n = len(bv)
            self._blind_c.append(c)

    # -- one state ---------------------------------------------------------------------------

    def backup(self, s: int) -> int:
        """Back up every window plan of state s from its children's (call in the order of the
        dense sweeps: children first); add the new ones to the state's `ValidLower`. Returns
        the number of plans added."""
        sv, m = self.sv, self.sv.m
        x = s // sv.J
        L, M = self.wlo.shape
        bv = np.stack([1.0 - self.bc, self.bc], axis=-1)  # (M, 2)
        best_v = np.full((L, M), -np.inf)
        best_a = np.zeros((L, M, 2))
        best_act = np.zeros((L, M), dtype=np.int64)
        best_lo = np.full((L, M), np.inf)
        best_hi = np.full((L, M), -np.inf)
        for a in map(int, np.flatnonzero(m.feasible[:, x])):
            la, ha = _logit(np.array([sv.alo[a, s], sv.ahi[a, s]]))
            inside = (la <= self.wlo) & (self.whi <= ha)
            if not inside.any():
                continue
            R = m.reward[a, x]
            kind = m.kind[a]
            if kind == INSTRUMENT and not m.ends_at(a, x):
                sp = sv._child(a, s)
                if m.informative[a, x]:
                    g = sv.groups[a]
                    alpha, llo, lhi = self._after_outcomes(sp, g.llr, g.S, g.finite, R)
                else:  # the belief stays: the image is the window itself
                    alpha, llo, lhi = self._after_outcomes(sp, *self._still, R)
            elif kind == ACCUMULATE:
                alpha = np.broadcast_to(R + sv.gamma * m.acc_kernel.dot(x, sv.cL), (L, M, 2))
                llo, lhi = np.full((L, M), -np.inf), np.full((L, M), np.inf)
            elif m.declaration == "terminal":
                alpha = np.broadcast_to(R, (L, M, 2))
                llo, lhi = np.full((L, M), -np.inf), np.full((L, M), np.inf)
            else:  # a reset declaration: then the root's plan at the prior (valid there)
                alpha = np.broadcast_to(R + sv.gamma * sv.cL[x], (L, M, 2))
                llo, lhi = np.full((L, M), -np.inf), np.full((L, M), np.inf)
            llo, lhi = np.maximum(llo, la), np.minimum(lhi, ha)
            val = alpha[..., 0] * bv[None, :, 0] + alpha[..., 1] * bv[None, :, 1]
            win = inside & (llo <= self.wlo) & (self.whi <= lhi) & (val > best_v)
            best_v = np.where(win, val, best_v)
            best_a = np.where(win[..., None], alpha, best_a)
            best_act = np.where(win, a, best_act)
            best_lo, best_hi = np.where(win, llo, best_lo), np.where(win, lhi, best_hi)
        ok = np.isfinite(best_v)
        # the stored validity in b, and back in log-odds as the children's lookups compute it
        # (a round trip can narrow it by an ulp; the window must still lie inside)
        # (clipped to the action's allowed interval in b: its log-odds round trip may leave it
        # by an ulp, and a declaration a hair below its threshold breaks the rule)
        lo = np.maximum(B.expit(best_lo), sv.alo[best_act, s])
        hi = np.minimum(B.expit(best_hi), sv.ahi[best_act, s])
        rlo, rhi = _logit(lo), _logit(hi)
        ok &= (rlo <= self.wlo) & (self.whi <= rhi)
        self.alpha[s], self.act[s], self.ok[s] = best_a, best_act, ok
        self.lo[s], self.hi[s], self.llo[s], self.lhi[s] = lo, hi, rlo, rhi
        if not ok.any():
            return 0
        sv.low[s].extend(best_a[ok], best_act[ok], lo[ok], hi[ok])
        return int(ok.sum())

    def _images(self, llr: np.ndarray, S: np.ndarray, finite: np.ndarray):
        """Per centre and outcome the image centre (±inf: certainty), the posterior, the next
        level's centre nearest it and whether that centre exists — the same at every state, so
        computed once per outcome set —, and with them the outcome set, by address for the
        compiled kernel: ((mid, post, idx, exists), `native.Arrays`)."""
        hit = self._image_cache.get(id(llr))
        if hit is not None and hit[0] is llr:
            return hit[1]
        M = len(self.C)
        mid = np.ascontiguousarray(self.C[:, None] + llr[None, :])  # (M, G)
        post = np.ascontiguousarray(B.expit(mid))
        with np.errstate(invalid="ignore"):
            idx = np.rint((mid - self.C0) / self.step)
        exists = np.isfinite(idx) & (idx >= 0) & (idx < M)
        idx = np.where(exists, idx, 0).astype(np.int64)
        c = native.Arrays(mid=(mid, "f8"), post=(post, "f8"), idx=(idx, "i8"), exists=(exists, "u1"),
                          r=(self.r, "f8"), S=(S, "f8"), finite=(finite, "u1"), llr=(llr, "f8"))
        out = ((mid, post, idx, exists), c)
        self._image_cache[id(llr)] = (llr, out)
        return out

    def _after_outcomes(self, sp: int, llr: np.ndarray, S: np.ndarray, finite: np.ndarray,
                        R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per level and centre the plan "take the instrument, then after each outcome the best
        child vector valid on the whole image window": (alpha (L, M, 2), llo, hi (L, M)), the
        validity in log-odds (the pre-image of the children's intervals)."""
        sv = self.sv
        L, M = self.wlo.shape
        (mid, post, idx, exists), im = self._images(llr, S, finite)
        env = sv.low[sp]
        rows = sv._lookup(sp, post)  # (M, G): the child's best plan at each posterior
        elo, ehi = env.logits()
        bvec, blo, bhi = self.blind[sp]
        fn = native.function("window_plans")
        if fn is not None:
            c, b = env.arrays(), self._blind_c[sp]
            out = native.Arrays(rows=(rows, "i8"), wok=(self.ok[sp], "u1"), walpha=(self.alpha[sp], "f8"),
                                wllo=(self.llo[sp], "f8"), wlhi=(self.lhi[sp], "f8"),
                                alpha=(np.empty((L, M, 2)), "f8"), llo=(np.empty((L, M)), "f8"),
                                lhi=(np.empty((L, M)), "f8"))
            fn(L, M, len(llr), im.mid, im.post, im.r, out.rows, c.vec, c.llo, c.lhi, b.n, b.vec, b.lo, b.hi,
               im.idx, im.exists, out.wok, out.walpha, out.wllo, out.wlhi, im.S, im.finite, im.llr,
               float(R[0]), float(R[1]), sv.gamma, out.alpha, out.llo, out.lhi)
            return out._keep[5], out._keep[6], out._keep[7]
        p0, p1 = 1.0 - post, post
        ilo = mid[None] - self.r[:, None, None]  # (L, M, G) image ends
        ihi = mid[None] + self.r[:, None, None]
        best = np.full(ilo.shape, -np.inf)
        ca = np.zeros(ilo.shape + (2,))
        clo = np.full(ilo.shape, np.inf)
        chi = np.full(ilo.shape, -np.inf)

        def offer(ok, a0, a1, lo_, hi_):  # a later candidate only where strictly better
            nonlocal best, ca, clo, chi
            v = np.where(ok, a0 * p0 + a1 * p1, -np.inf)
            take = v > best
            best = np.where(take, v, best)
            ca = np.where(take[..., None], np.stack(np.broadcast_arrays(a0, a1), axis=-1), ca)
            clo, chi = np.where(take, lo_, clo), np.where(take, hi_, chi)

        rl, rh = elo[rows][None], ehi[rows][None]
        offer((rl <= ilo) & (ihi <= rh), env.vec[rows, 0][None], env.vec[rows, 1][None], rl, rh)
        for v, lo_, hi_ in zip(bvec, blo, bhi):  # the blind plans
            offer((lo_ <= ilo) & (ihi <= hi_), v[0], v[1], lo_, hi_)
        for k in range(L - 1):  # the child's next level at the centre nearest each image centre
            ok = exists & self.ok[sp, k + 1][idx]
            wl, wh = self.llo[sp, k + 1][idx], self.lhi[sp, k + 1][idx]
            ok &= (wl <= ilo[k]) & (ihi[k] <= wh)
            a = self.alpha[sp, k + 1][idx]
            v = np.where(ok, a[..., 0] * p0 + a[..., 1] * p1, -np.inf)
            take = v > best[k]
            best[k] = np.where(take, v, best[k])
            ca[k] = np.where(take[..., None], a, ca[k])
            clo[k], chi[k] = np.where(take, wl, clo[k]), np.where(take, wh, chi[k])
        # summed in outcome order (np.cumsum is sequential), as the compiled twin sums
        alpha = R + sv.gamma * np.cumsum(S[None, None] * ca, axis=2)[:, :, -1, :]
        f = finite
        with np.errstate(invalid="ignore"):
            llo = np.max(clo[..., f] - llr[f], axis=-1, initial=-np.inf)
            lhi = np.min(chi[..., f] - llr[f], axis=-1, initial=np.inf)
        # an outcome without a valid child (none while a blind plan is valid everywhere): no plan
        bad = ~np.isfinite(best).all(axis=-1)
        llo = np.where(bad, np.inf, llo)
        lhi = np.where(bad, -np.inf, lhi)
        return alpha, llo, lhi
