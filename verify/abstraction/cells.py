"""The cells of the sound abstraction: per volume level, a partition of the belief line.

Two hidden classes; a belief is its log-odds l = log(b / (1 − b)) ∈ [−∞, +∞]. Per volume the
line is cut at a base grid, at every exact region breakpoint (each also a degenerate cell of its
own, since the tie rule may pick another row exactly there), refined geometrically around
each breakpoint, at property thresholds, and at the prior (a degenerate cell: accumulation
and resets land exactly there). The certainty beliefs b = 0 and b = 1 (l = ∓∞, reached by
outcomes impossible under one class) are cells of their own. Every cell therefore lies inside
one exact region and carries one policy row and one action.

Cells are stored concatenated over volumes, sorted by (volume, lo); `lo` and `hi` are the
closure's ends (equal for a degenerate cell).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from fractions import Fraction

import numpy as np

from lifedet.policy import AlphaVectorPolicy
from verify.arithmetic import class_weights, down, expit, logit, prior_belief, two_class, up
from verify.regions.exact import ExactRegions, exact_action


class CellKind(IntEnum):
    OPEN = 0  # an open interval between boundaries
    BREAKPOINT = 1  # an exact region breakpoint
    PRIOR = 2  # the prior belief (sample starts)
    CERTAIN = 3  # b = 0 or b = 1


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
    for x in range(len(er.volumes)):
        vr = er.volumes[x]
        bp = er.logit_breakpoints(x)
        if len(bp) > 1 and np.any(np.diff(bp) <= 0):
            raise PartitionError(f"volume {x}: two region breakpoints share a float log-odds value")
        fine = [grid, thr, bp, [l_prior]]
        if len(bp) and resolution.refine_levels > 0:
            off = resolution.spacing * 2.0 ** -np.arange(1, resolution.refine_levels + 1)
            fine.append((bp[:, None] + np.concatenate([off, -off])[None, :]).ravel())
        if splits and x in splits:
            fine.append(np.asarray(splits[x], dtype=float))
        bnd = np.unique(np.concatenate([np.asarray(f, dtype=float).ravel() for f in fine]))
        bnd = bnd[np.isfinite(bnd)]
        degenerate = np.zeros(len(bnd), dtype=np.int64) - 1
        degenerate[np.isin(bnd, bp)] = CellKind.BREAKPOINT
        degenerate[bnd == l_prior] = CellKind.PRIOR
        lo, hi, kd = _volume_cells(bnd, degenerate)
        rows.append(_cell_rows(policy, vr, bp, lo, hi, kd, x, pb))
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
                     prior_cell=np.array(prior_cells), prior_belief=pb, resolution=resolution)


def _volume_cells(bnd: np.ndarray, degenerate: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi, kind) of one volume's cells: {-inf}, (-inf, b0), then per boundary b_j its
    point cell [b_j] if it is degenerate (a breakpoint or the prior) and the open cell
    (b_j, b_j+1) (the last up to inf), then {inf}."""
    point = degenerate >= 0
    count = 1 + point.astype(np.int64)
    at = 2 + np.cumsum(count) - count  # where boundary j's first cell goes
    n = 3 + int(count.sum())
    lo, hi = np.empty(n), np.empty(n)
    kd = np.full(n, int(CellKind.OPEN), dtype=np.int64)
    lo[:2], hi[:2], kd[0] = -np.inf, (-np.inf, bnd[0]), CellKind.CERTAIN
    lo[-1], hi[-1], kd[-1] = np.inf, np.inf, CellKind.CERTAIN
    p = at[point]
    lo[p], hi[p], kd[p] = bnd[point], bnd[point], degenerate[point]
    o = at + point
    lo[o] = bnd
    hi[o] = np.append(bnd[1:], np.inf)
    return lo, hi, kd


def _cell_rows(policy, vr, bp, lo, hi, kd, x: int, pb: Fraction) -> np.ndarray:
    """The exact region row of every cell of one volume: open cells take the open row of the
    region containing their midpoint, breakpoint cells the row winning exactly there, the
    prior cell the exact onboard rule at the exact prior, certainty cells the rows at 0 and 1."""
    point_row, open_row = np.array(vr.point_row), np.array(vr.open_row)
    with np.errstate(invalid="ignore"):
        rep = np.where(np.isinf(lo) & np.isfinite(hi), hi - 1.0,
                       np.where(np.isinf(hi) & np.isfinite(lo), lo + 1.0, 0.5 * (lo + hi)))
    k = np.searchsorted(bp, rep, side="left")  # interior breakpoints strictly below rep
    rows = open_row[np.minimum(k, len(open_row) - 1)]
    brk = np.flatnonzero(kd == CellKind.BREAKPOINT)
    rows[brk] = point_row[k[brk] + 1]
    rows[(lo == -np.inf) & (hi == -np.inf)] = point_row[0]
    rows[(lo == np.inf) & (hi == np.inf)] = point_row[-1]
    rows[kd == CellKind.PRIOR] = exact_action(policy, x, two_class(pb))[0]  # the exact prior decides
    return rows
