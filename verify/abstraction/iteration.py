"""Interval value iteration on the abstraction: sound lower and upper bounds per cell.

For a cell c whose action leads by hyperedges h (probability p_h(b), linear in the belief b of
the cell) to target runs T(h), any concrete belief b in c satisfies

    V(b) = Σ_h p_h(b) V(successor_h(b)) ≥ Σ_h p_h(b) min_{t ∈ T(h)} L(t) ≥ min_{e ∈ ends} Σ_h p_h(e) m_h

(the middle sum is linear in b, so its minimum over the cell is at an end). The same with max
gives the upper bound. Starting below (0) or above (a sound overestimate) and applying these
monotone operators in any order keeps L ≤ V ≤ U at every represented belief, so every iterate
is sound; iterating only tightens. Absorbing cells (declarations, when the run ends there) have
fixed values, given at their two ends.

`bounded` iterates a fixed number of steps (Jacobi: "within N steps"). `unbounded` sweeps the
cells in the order of the condensation of the graph with edges into sample-start cells cut
(Gauss–Seidel: the closed loop is almost a DAG by volume, so a sweep is nearly exact and the
loop through accumulation needs only tens of sweeps).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from verify.abstraction.graph import Abstraction, _ranges


@dataclass(frozen=True)
class Bounds:
    lower: np.ndarray  # (C,) sound lower bound of the value at every represented belief
    upper: np.ndarray  # (C,) sound upper bound
    iterations: int
    converged: bool


@dataclass(frozen=True)
class _Block:
    """Hyperedges of a block of source cells (scratch of one computation): target runs
    first..first+length-1, and the end probabilities as sparse (sources × hyperedges)."""

    first: np.ndarray  # (H,)
    longer: tuple[np.ndarray, ...]  # longer[k-1] = hyperedges whose run has more than k cells
    p_lo: sp.csr_matrix
    p_hi: sp.csr_matrix

    def run_min_max(self, L: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """min of L and max of U over each hyperedge's target run (runs are contiguous)."""
        mlo, mhi = L[self.first], U[self.first]
        for k, idx in enumerate(self.longer, start=1):
            t = self.first[idx] + k
            mlo[idx] = np.minimum(mlo[idx], L[t])
            mhi[idx] = np.maximum(mhi[idx], U[t])
        return mlo, mhi

    def apply(self, L: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One application of the lower and upper operators to the block's sources."""
        mlo, mhi = self.run_min_max(L, U)
        lo = np.minimum(self.p_lo @ mlo, self.p_hi @ mlo)
        hi = np.maximum(self.p_lo @ mhi, self.p_hi @ mhi)
        return lo, hi


def _block(ab: Abstraction, h: np.ndarray, src_pos: np.ndarray, n_src: int) -> _Block:
    first = ab.tgt[ab.tstart[h]]
    length = ab.tstart[h + 1] - ab.tstart[h]
    longer = []
    k = 1
    idx = np.flatnonzero(length > 1)
    while len(idx):
        longer.append(idx)
        k += 1
        idx = idx[length[idx] > k]
    cols = np.arange(len(h))
    shape = (n_src, len(h))
    return _Block(first=first, longer=tuple(longer),
                  p_lo=sp.csr_matrix((ab.p_lo[h], (src_pos, cols)), shape=shape),
                  p_hi=sp.csr_matrix((ab.p_hi[h], (src_pos, cols)), shape=shape))


def _cell_hyperedges(ab: Abstraction, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hyperedges leaving `cells` and the position of their source in `cells`."""
    pos = np.full(ab.n_cells, -1, dtype=np.int64)
    pos[cells] = np.arange(len(cells))
    h = np.flatnonzero(pos[ab.src] >= 0)
    return h, pos[ab.src[h]]


def bounded(ab: Abstraction, active: np.ndarray, absorbing: np.ndarray, absorb_lo: np.ndarray,
            absorb_hi: np.ndarray, steps: int) -> Bounds:
    """Value of the first `steps` steps: an absorbing cell gives its value when its action is
    taken at a step t ≤ steps (t = 1 at the start cell), nothing else counts. V_1 is the
    absorbing value itself, so steps − 1 applications of the operators remain."""
    cells = np.flatnonzero(active & ~absorbing)
    h, pos = _cell_hyperedges(ab, cells)
    blk = _block(ab, h, pos, len(cells))
    L = np.where(absorbing, absorb_lo, 0.0)
    U = np.where(absorbing, absorb_hi, 0.0)
    done = 0
    for done in range(1, steps):
        if not len(h):
            break
        lo, hi = blk.apply(L, U)
        if np.array_equal(lo, L[cells]) and np.array_equal(hi, U[cells]):
            break  # a fixpoint of the (deterministic) float operators: later steps are equal
        L[cells], U[cells] = lo, hi
    return Bounds(L, U, done + 1 if steps > 0 else 0, True)


def unbounded(ab: Abstraction, active: np.ndarray, absorbing: np.ndarray, absorb_lo: np.ndarray,
              absorb_hi: np.ndarray, upper_init: np.ndarray, cut: np.ndarray,
              tol: float = 1e-12, max_sweeps: int = 2000) -> Bounds:
    """Expected value at the first absorbing cell (0 if none is ever entered), from below
    (starting at 0) and above (starting at `upper_init`, a sound overestimate)."""
    levels, cyclic = _levels(ab, active, absorbing, cut)
    blocks = []
    for cells in levels:
        h, pos = _cell_hyperedges(ab, cells)
        blocks.append(_block(ab, h, pos, len(cells)))
    L = np.where(absorbing, absorb_lo, 0.0)
    U = np.where(absorbing, absorb_hi, upper_init)
    converged, sweeps = False, 0
    for sweeps in range(1, max_sweeps + 1):
        delta = 0.0
        for cells, blk, cyc in zip(levels, blocks, cyclic):
            for _inner in range(10_000 if cyc else 1):
                lo, hi = blk.apply(L, U)
                d = max(float(np.max(np.abs(lo - L[cells]), initial=0.0)),
                        float(np.max(np.abs(hi - U[cells]), initial=0.0)))
                L[cells], U[cells] = np.maximum(L[cells], lo), np.minimum(U[cells], hi)
                delta = max(delta, d)
                if d <= tol:
                    break
        if delta <= tol:
            converged = True
            break
    return Bounds(L, U, sweeps, converged)


def _levels(ab: Abstraction, active: np.ndarray, absorbing: np.ndarray, cut: np.ndarray):
    """Active non-absorbing cells grouped so that each group depends only on earlier groups,
    absorbing cells and `cut` cells (edges into cut cells are ignored for the order): strongly
    connected components of the rest, peeled from the sinks. Returns (groups, is_cyclic)."""
    cells = np.flatnonzero(active & ~absorbing)
    if not len(cells):
        return [], []
    n = ab.n_cells
    es, et = ab.edge_src, ab.tgt
    keep = active[es] & ~absorbing[es] & active[et] & ~absorbing[et] & ~cut[et]
    es, et = es[keep], et[keep]
    g = sp.csr_matrix((np.ones(len(es), dtype=np.int8), (es, et)), shape=(n, n))
    _, lab = csgraph.connected_components(g, directed=True, connection="strong")
    lab_c = lab[cells]
    uniq, comp = np.unique(lab_c, return_inverse=True)
    cid = np.full(n, -1, dtype=np.int64)
    cid[cells] = comp
    size = np.bincount(comp)
    cs, ct = cid[es], cid[et]
    self_loop = np.zeros(len(uniq), dtype=bool)
    self_loop[cs[cs == ct]] = True
    cross = cs != ct
    cs, ct = cs[cross], ct[cross]
    cg = sp.csr_matrix((np.ones(len(cs), dtype=np.int8), (cs, ct)), shape=(len(uniq), len(uniq)))
    cg.sum_duplicates()
    cg = cg.tocoo()
    cs, ct = cg.row.astype(np.int64), cg.col.astype(np.int64)
    outdeg = np.bincount(cs, minlength=len(uniq))
    by_t = np.argsort(ct, kind="stable")
    tptr = np.searchsorted(ct[by_t], np.arange(len(uniq) + 1))
    level = np.full(len(uniq), -1, dtype=np.int64)
    frontier = np.flatnonzero(outdeg == 0)
    mark = np.zeros(len(uniq), dtype=bool)
    lv = 0
    while len(frontier):
        level[frontier] = lv
        preds = cs[by_t[_ranges(tptr[frontier], tptr[frontier + 1] - 1)]]
        outdeg -= np.bincount(preds, minlength=len(uniq))
        mark[preds] = True
        cand = np.flatnonzero(mark)
        mark[cand] = False
        frontier = cand[(outdeg[cand] == 0) & (level[cand] < 0)]
        lv += 1
    groups, cyclic = [], []
    lvl_of_cell = level[comp]
    order = np.argsort(lvl_of_cell, kind="stable")
    splits = np.searchsorted(lvl_of_cell[order], np.arange(lv + 1))
    comp_cyclic = (size > 1) | self_loop
    for k in range(lv):
        cs_k = cells[order[splits[k]:splits[k + 1]]]
        groups.append(cs_k)
        cyclic.append(bool(np.any(comp_cyclic[cid[cs_k]])))
    return groups, cyclic
