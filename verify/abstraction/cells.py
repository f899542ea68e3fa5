"""The cells of the sound abstraction: per volume level, a partition of the belief line.

Two hidden classes; a belief is its log-odds l = log(b / (1 − b)) ∈ [−∞, +∞]. Per volume the
line is cut at a base grid, around every exact region breakpoint, refined geometrically around
each breakpoint, at property thresholds, and at the prior (a degenerate cell: accumulation
and resets land exactly there). The certainty beliefs b = 0 and b = 1 (l = ∓∞, reached by
outcomes impossible under one class) are cells of their own.

**Breakpoints are cut exactly.** A region breakpoint b* is an exact rational whose log-odds l*
is irrational (but at b* = 1/2), so no double is the cut. It is bracketed by the adjacent
doubles d_lo < l* < d_hi (`verify.arithmetic.logit_bracket`, decided exactly), and the gap
between them becomes three cells sharing the closure [d_lo, d_hi]: `SLIVER_BELOW` (the real
beliefs [d_lo, l*), the region's row left of b*), `BREAKPOINT` ({l*}, the row winning exactly
at b*) and `SLIVER_ABOVE` ((l*, d_hi], the row right of b*). Each cell stands for a set of
real beliefs (its *members*) inside its closure on which its action is the policy's exact
action; the members of all cells cover every real belief. The iteration bounds a cell's value
over its whole closure with the cell's action (sound for its members), and a successor image
is connected to every cell whose closure it meets (so to the member's cell), which is all
soundness needs. Cutting at the float logit instead (the first version) left real beliefs
between the float and the exact breakpoint in a cell with the other side's action: a false
PROVED of 2.8e-17 in `misclassification_bound`, scope `all` (tests/verify/abstraction).

Cells are stored concatenated over volumes, sorted by (volume, lo); `lo` and `hi` are the
closure's ends (equal for a degenerate cell); both ends are non-decreasing along a volume.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from fractions import Fraction

import numpy as np

from lifedet.policy import AlphaVectorPolicy
from verify.arithmetic import (
    class_weights,
    down,
    expit,
    logit,
    logit_bracket,
    prior_belief,
    sliver_witness,
    two_class,
    up,
)
from verify.regions.exact import ExactRegions, exact_action


class CellKind(IntEnum):
    OPEN = 0  # an open interval between boundaries
    BREAKPOINT = 1  # an exact region breakpoint (closure: the two doubles around it)
    PRIOR = 2  # the prior belief (sample starts)
    CERTAIN = 3  # b = 0 or b = 1
    SLIVER_BELOW = 4  # real beliefs from the double below a breakpoint up to it (no double)
    SLIVER_ABOVE = 5  # real beliefs from a breakpoint up to the double above it
    SLIVER_BETWEEN = 6  # real beliefs between two breakpoints within one double of each other


@dataclass(frozen=True)
class Resolution:
    """Grid of the abstraction, in log-odds. The default gives 1,000 base cells per volume on
    [−20, 20] (b from 2e-9 to 1 − 2e-9), 40 coarser ones each side out to ±60, and around each
    breakpoint t extra boundaries at t ± spacing·2^-j, j = 1..refine_levels."""

    spacing: float = 0.04
    half_width: float = 20.0
    outer_spacing: float = 1.0
    outer_limit: float = 60.0
    refine_levels: int = 5

    def base_grid(self) -> np.ndarray:
        n = int(round(2 * self.half_width / self.spacing))
        inner = np.linspace(-self.half_width, self.half_width, n + 1)
        m = int(round((self.outer_limit - self.half_width) / self.outer_spacing))
        outer = np.linspace(self.half_width, self.outer_limit, m + 1)[1:]
        return np.concatenate([-outer[::-1], inner, outer])


class PartitionError(Exception):
    """The float cell boundaries cannot separate two exact breakpoints."""


@dataclass(frozen=True)
class Partition:
    start: np.ndarray  # (X+1,) cells of volume x are start[x]:start[x+1]
    lo: np.ndarray  # (C,) log-odds, closure lower end (−inf allowed)
    hi: np.ndarray  # (C,)
    volume: np.ndarray  # (C,)
    kind: np.ndarray  # (C,) CellKind
    row: np.ndarray  # (C,) policy row acting on the cell
    action: np.ndarray  # (C,)
    prior_cell: np.ndarray  # (X,) index of the prior's cell at each volume
    prior_belief: Fraction = field(repr=False)  # exact P(class 1) at a sample start
    resolution: Resolution = field(default_factory=Resolution)
    exact_points: dict[int, Fraction] = field(default_factory=dict, repr=False)  # BREAKPOINT cell -> b*

    @property
    def n_cells(self) -> int:
        return len(self.lo)

    def end_weights(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(1 − b, b) at the lower and the upper end of every cell: (w0_lo, w1_lo, w0_hi, w1_hi),
        each within 3 ulps relative of the real value (`verify.arithmetic.class_weights`). A
        prior cell stands for the exact prior belief (not the float log-odds it is stored at),
        so its weights are the prior's, rounded to nearest."""
        w0_lo, w1_lo = class_weights(self.lo)
        w0_hi, w1_hi = class_weights(self.hi)
        pb = self.prior_belief
        for w0, w1 in ((w0_lo, w1_lo), (w0_hi, w1_hi)):
            w0[self.prior_cell] = float(1 - pb)
            w1[self.prior_cell] = float(pb)
        return w0_lo, w1_lo, w0_hi, w1_hi

    def belief_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Sound (b_min, b_max) over every cell's closure: rounded outward, so that a bound
        computed from them (e.g. P(wrong | declare) = b or 1 − b) is on the safe side."""
        _, w1_lo, _, w1_hi = self.end_weights()
        return down(w1_lo), up(w1_hi, cap=1.0)

    def nonbelief_range(self) -> tuple[np.ndarray, np.ndarray]:
        """Sound (min, max) of 1 − b over every cell (computed directly, not as 1 − b)."""
        w0_lo, _, w0_hi, _ = self.end_weights()
        return down(w0_hi), up(w0_lo, cap=1.0)

    def keys(self, ends: np.ndarray) -> np.ndarray:
        """Lexicographic (volume, log-odds) search keys as complex numbers (built part by part:
        1j * inf would put a NaN in the real part)."""
        k = np.empty(len(ends), dtype=complex)
        k.real = self.volume
        k.imag = ends
        return k

    def locate(self, x: np.ndarray, l: np.ndarray) -> np.ndarray:
        """The cell of each (volume, log-odds) point: the degenerate cell if the point is
        exactly one (a breakpoint, the prior, certainty), else the open cell containing it."""
        x, l = np.asarray(x), np.asarray(l, dtype=float)
        c = np.searchsorted(self.keys(self.hi), _complex(x, l), side="left")
        c1 = np.minimum(c + 1, self.n_cells - 1)
        exact = (self.volume[c1] == x) & (self.lo[c1] == l) & (self.hi[c1] == l)
        return np.where(exact, c1, c)

    def near(self, x: int, l: float, tol: float) -> np.ndarray:
        """Cells of volume x whose closure comes within tol of l."""
        a, e = int(self.start[x]), int(self.start[x + 1])
        return a + np.flatnonzero((self.lo[a:e] <= l + tol) & (l - tol <= self.hi[a:e]))

    def witness(self, c: int) -> Fraction:
        """An exact belief among the members of cell c (what a replay starts from): the prior
        for a prior cell, 0 or 1 for certainty, the exact breakpoint, a rational inside a
        sliver (which holds no double), else the belief at the midpoint of the cell."""
        c = int(c)
        kind = int(self.kind[c])
        lo, hi = float(self.lo[c]), float(self.hi[c])
        if kind == CellKind.PRIOR:
            return self.prior_belief
        if kind == CellKind.CERTAIN:
            return Fraction(0) if lo == -np.inf else Fraction(1)
        if kind == CellKind.BREAKPOINT:
            return self.exact_points[c]
        if kind == CellKind.SLIVER_BELOW:
            return sliver_witness(self.exact_points[c + 1], lo, -1) if lo < hi else self.exact_points[c + 1]
        if kind == CellKind.SLIVER_ABOVE:
            return sliver_witness(self.exact_points[c - 1], hi, +1) if lo < hi else self.exact_points[c - 1]
        if kind == CellKind.SLIVER_BETWEEN:  # strictly between the breakpoints on either side
            return (self.exact_points[c - 1] + self.exact_points[c + 1]) / 2
        if lo == hi:
            return Fraction(float(expit(lo)))
        mid = hi - 1.0 if np.isinf(lo) else lo + 1.0 if np.isinf(hi) else 0.5 * (lo + hi)
        return Fraction(float(expit(mid)))

    def describe(self, c: int) -> dict:
        return {"cell": int(c), "volume": int(self.volume[c]), "kind": CellKind(int(self.kind[c])).name,
                "logodds": [float(self.lo[c]), float(self.hi[c])],
                "belief": [float(expit(self.lo[c])), float(expit(self.hi[c]))],
                "action": int(self.action[c])}


def _complex(x: np.ndarray, l: np.ndarray) -> np.ndarray:
    k = np.empty(np.broadcast(x, l).shape, dtype=complex)
    k.real = x
    k.imag = l
    return k


def build_partition(policy: AlphaVectorPolicy, er: ExactRegions, prior: np.ndarray,
                    resolution: Resolution = Resolution(),
                    thresholds: np.ndarray | None = None,
                    splits: dict[int, np.ndarray] | None = None) -> Partition:
    """Cells for every volume. `thresholds` (log-odds) are cut at every volume, `splits` (per
    volume, log-odds) at one: both come from properties and from refinement."""
    grid = resolution.base_grid()
    pb = prior_belief(prior)
    l_prior = logit(pb)
    thr = np.array([], dtype=float) if thresholds is None else np.asarray(thresholds, dtype=float)
    los, his, kinds, rows, starts, prior_cells = [], [], [], [], [0], []
    exact_points: dict[int, Fraction] = {}
    for x in range(len(er.volumes)):
        vr = er.volumes[x]
        bpx = vr.points[1:-1]  # interior breakpoints, exact
        br = np.array([logit_bracket(p) for p in bpx], dtype=float).reshape(-1, 2)
        d_lo, d_hi = br[:, 0], br[:, 1]
        fine = [grid, thr, d_lo, d_hi, [l_prior]]
        if len(bpx) and resolution.refine_levels > 0:
            off = resolution.spacing * 2.0 ** -np.arange(1, resolution.refine_levels + 1)
            fine.append((d_lo[:, None] + np.concatenate([off, -off])[None, :]).ravel())
        if splits and x in splits:
            fine.append(np.asarray(splits[x], dtype=float))
        bnd = np.unique(np.concatenate([np.asarray(f, dtype=float).ravel() for f in fine]))
        bnd = bnd[np.isfinite(bnd)]
        degenerate = np.zeros(len(bnd), dtype=np.int64) - 1
        exact_double = d_lo == d_hi  # a breakpoint whose log-odds is a double (b* = 1/2)
        degenerate[np.isin(bnd, d_lo[exact_double])] = CellKind.BREAKPOINT
        degenerate[bnd == l_prior] = CellKind.PRIOR
        # the gap after boundary j holds the breakpoints bracketed by (bnd[j], bnd[j+1]): usually
        # one, several when breakpoints lie within one double of each other in log-odds
        gap_first = np.full(len(bnd), -1, dtype=np.int64)
        gap_count = np.zeros(len(bnd), dtype=np.int64)
        for k in np.flatnonzero(~exact_double):
            j = int(np.searchsorted(bnd, d_lo[k]))
            if gap_count[j] == 0:
                gap_first[j] = k
            gap_count[j] += 1
        lo, hi, kd, bp_of = _volume_cells(bnd, degenerate, gap_first, gap_count)
        for c in np.flatnonzero(kd == CellKind.BREAKPOINT):
            j = int(bp_of[c]) if bp_of[c] >= 0 else int(np.flatnonzero(exact_double & (d_lo == lo[c]))[0])
            bp_of[c] = j
            exact_points[starts[-1] + int(c)] = bpx[j]
        rows.append(_cell_rows(policy, vr, d_hi, lo, hi, kd, bp_of, x, pb))
        prior_cells.append(starts[-1] + int(np.flatnonzero(kd == CellKind.PRIOR)[0]))
        los.append(lo)
        his.append(hi)
        kinds.append(kd)
        starts.append(starts[-1] + len(lo))
    lo, hi = np.concatenate(los), np.concatenate(his)
    row = np.concatenate(rows)
    vol = np.repeat(np.arange(len(er.volumes)), np.diff(starts))
    return Partition(start=np.array(starts), lo=lo, hi=hi, volume=vol, kind=np.concatenate(kinds),
                     row=row, action=np.asarray(policy.action)[row],
                     prior_cell=np.array(prior_cells), prior_belief=pb, resolution=resolution,
                     exact_points=exact_points)


def _volume_cells(bnd: np.ndarray, degenerate: np.ndarray, gap_first: np.ndarray,
                  gap_count: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi, kind, breakpoint index) of one volume's cells: {-inf}, (-inf, b0), then per
    boundary b_j its point cell [b_j] if it is degenerate (an exact-double breakpoint or the
    prior), and the gap (b_j, b_j+1) (the last up to inf): one open cell, or — when the gap
    holds m = gap_count[j] ≥ 1 exact breakpoints, the first gap_first[j] — the 2m + 1 cells
    SLIVER_BELOW, BREAKPOINT, (SLIVER_BETWEEN, BREAKPOINT)..., SLIVER_ABOVE, all with the
    closure [b_j, b_j+1]; then {inf}. The breakpoint index is a BREAKPOINT cell's own, the
    first breakpoint for SLIVER_BELOW, the one just below for SLIVER_BETWEEN and SLIVER_ABOVE;
    −1 elsewhere."""
    point = degenerate >= 0
    count = 1 + point.astype(np.int64) + 2 * gap_count
    at = 2 + np.cumsum(count) - count  # where boundary j's first cell goes
    n = 3 + int(count.sum())
    lo, hi = np.empty(n), np.empty(n)
    kd = np.full(n, int(CellKind.OPEN), dtype=np.int64)
    bp_of = np.full(n, -1, dtype=np.int64)
    lo[:2], hi[:2], kd[0] = -np.inf, (-np.inf, bnd[0]), CellKind.CERTAIN
    lo[-1], hi[-1], kd[-1] = np.inf, np.inf, CellKind.CERTAIN
    p = at[point]
    lo[p], hi[p], kd[p] = bnd[point], bnd[point], degenerate[point]
    o = at + point  # the gap's first cell
    nxt = np.append(bnd[1:], np.inf)
    per_gap = 1 + 2 * gap_count
    cell = np.repeat(o, per_gap) + _ranges0(per_gap)  # every gap cell, boundary after boundary
    lo[cell] = np.repeat(bnd, per_gap)
    hi[cell] = np.repeat(nxt, per_gap)
    for j in np.flatnonzero(gap_count):  # the gaps around breakpoints (a few per volume)
        m, k0, c0 = int(gap_count[j]), int(gap_first[j]), int(o[j])
        kd[c0] = CellKind.SLIVER_BELOW
        bp_of[c0] = k0
        for i in range(m):
            kd[c0 + 1 + 2 * i] = CellKind.BREAKPOINT
            bp_of[c0 + 1 + 2 * i] = k0 + i
            kd[c0 + 2 + 2 * i] = CellKind.SLIVER_ABOVE if i == m - 1 else CellKind.SLIVER_BETWEEN
            bp_of[c0 + 2 + 2 * i] = k0 + i
    return lo, hi, kd, bp_of


def _ranges0(counts: np.ndarray) -> np.ndarray:
    """0..counts[i]−1 for each i, concatenated."""
    total = int(counts.sum())
    start = np.repeat(np.cumsum(counts) - counts, counts)
    return np.arange(total) - start


def _cell_rows(policy, vr, d_hi, lo, hi, kd, bp_of, x: int, pb: Fraction) -> np.ndarray:
    """The exact region row of every cell of one volume: an open cell holds no breakpoint
    (every bracket lies wholly below or above it), so the brackets with d_hi ≤ its lower end
    count the breakpoints below it and name its region's open row; a breakpoint cell takes the
    row winning exactly there, the slivers the open rows on either side of their breakpoint,
    the prior cell the exact onboard rule at the exact prior, certainty cells the rows at 0
    and 1."""
    point_row, open_row = np.array(vr.point_row), np.array(vr.open_row)
    k = np.searchsorted(d_hi, lo, side="right")  # breakpoints wholly at or below the cell
    rows = open_row[np.minimum(k, len(open_row) - 1)]
    j = bp_of
    below, brk = kd == CellKind.SLIVER_BELOW, kd == CellKind.BREAKPOINT
    after = (kd == CellKind.SLIVER_ABOVE) | (kd == CellKind.SLIVER_BETWEEN)  # right of breakpoint j
    rows[below] = open_row[j[below]]
    rows[brk] = point_row[j[brk] + 1]
    rows[after] = open_row[j[after] + 1]
    rows[(lo == -np.inf) & (hi == -np.inf)] = point_row[0]
    rows[(lo == np.inf) & (hi == np.inf)] = point_row[-1]
    rows[kd == CellKind.PRIOR] = exact_action(policy, x, two_class(pb))[0]  # the exact prior decides
    return rows
