"""Interval value iteration on the abstraction: sound lower and upper bounds per cell.

For a cell c whose action leads by hyperedges h (probability p_h(b), linear in the belief b of
the cell) to target runs T(h), any concrete belief b in c satisfies

    V(b) = r(c) + Σ_h p_h(b) V(successor_h(b)) ≥ r(c) + min_{e ∈ ends} Σ_h p_h(e) min_{t ∈ T(h)} L(t)

(the sum is linear in b, so its minimum over the cell is at an end). The same with max gives
the upper bound. Starting below (0) or above (a sound overestimate) and applying these
monotone operators in any order keeps L ≤ V ≤ U at every represented belief, so every iterate
is sound; iterating only tightens. Absorbing cells (declarations, when the run ends there; bad
cells of an event) have fixed values, given at their two ends; r(c) is a per-step reward
(0 for probabilities, 1 for expected steps, the volume used for expected volume).

**Rounding.** Bounds are meant to hold at 1e-30, so every float operation that feeds them is
rounded outward (`ROUNDING` states how, and the JSON reports it): the hyperedge probabilities
carry a relative error of at most `Abstraction.p_rel` (applied as (1 ∓ p_rel)); each operator
application of a cell with n hyperedges is a float sum of n products, so its result is widened
by the relative (n + 2)·2⁻⁵² and the absolute (n + 1)·2⁻¹⁰⁷⁴ (products that underflowed), then
moved one float further out. A lower bound of 1 or an upper bound of 0 therefore only comes
from absorbing values and exactly-zero sums, i.e. from events that are certain or impossible
in the model's own arithmetic.

`bounded` iterates a fixed number of steps (Jacobi: "within N steps"). `unbounded` sweeps the
cells in the order of the condensation of the graph with edges into sample-start cells cut
(Gauss–Seidel: the closed loop is almost a DAG by volume, so a sweep is nearly exact and the
loop through accumulation needs only tens of sweeps).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from verify.abstraction import native
from verify.abstraction.checks import (
    ToolCheckFailed,
    check_application,
    check_bounds,
    check_levels,
    reference_apply,
    sample,
)
from verify.abstraction.counter import CounterProduct
from verify.abstraction.graph import _ranges, native_ready
from verify.arithmetic import ROUNDING, TINY, ULP  # noqa: F401 (ROUNDING re-exported)


@dataclass(frozen=True)
class Bounds:
    lower: np.ndarray  # (C,) sound lower bound of the value at every represented belief
    upper: np.ndarray  # (C,) sound upper bound
    iterations: int
    converged: bool


@dataclass(frozen=True)
class _Block:
    """Hyperedges of a block of source cells (scratch of one computation). Each target run is
    a contiguous range of cells, so its min (max) is a range query answered from a sparse table
    of L (U) — two lookups at level ⌊log2 length⌋; the end probabilities are one sparse
    (sources × hyperedges) matrix per end. When the compiled kernel is available
    (`verify.abstraction.native`) the same application runs as one C loop over the flat runs."""

    n_cells: int
    n_src: int
    n_hyperedges: int
    levels: int  # sparse-table levels needed (the longest run < 2^levels)
    qa: np.ndarray  # (H,) flat index level·C + first
    qb: np.ndarray  # (H,) flat index level·C + last − 2^level + 1
    plo: np.ndarray  # (H,) end probabilities, hyperedges grouped by source
    phi: np.ndarray
    src_pos: np.ndarray  # (H,) the source's position in the block
    hptr: np.ndarray  # (n_src + 1,) hyperedges of source i: hptr[i]:hptr[i+1]
    ts: np.ndarray  # (H + 1,) run of hyperedge h: flat[ts[h]:ts[h+1]]
    flat: np.ndarray  # (E,) target cells, run after run
    rel_lo: float  # lower results × (1 − rel_lo)
    rel_hi: float  # upper results × (1 + rel_hi)
    absolute: float

    def _table(self, v: np.ndarray, op) -> np.ndarray:
        t = np.empty((self.levels, self.n_cells))
        t[0] = v
        for k in range(1, self.levels):
            w = 1 << (k - 1)
            t[k, :-w] = op(t[k - 1, :-w], t[k - 1, w:])
            t[k, -w:] = t[k - 1, -w:]
        return t.ravel()

    def run_min_max(self, L: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """min of L and max of U over each hyperedge's target run."""
        tl, tu = self._table(L, np.minimum), self._table(U, np.maximum)
        return np.minimum(tl[self.qa], tl[self.qb]), np.maximum(tu[self.qa], tu[self.qb])

    @cached_property
    def _sparse(self) -> tuple[sp.csr_matrix, sp.csr_matrix, sp.csr_matrix]:
        cols = np.arange(len(self.plo))
        shape = (self.n_src, len(self.plo))
        return (sp.csr_matrix((self.plo, (self.src_pos, cols)), shape=shape),
                sp.csr_matrix((self.phi, (self.src_pos, cols)), shape=shape),
                sp.csr_matrix((np.ones(len(cols)), (self.src_pos, cols)), shape=shape))

    def apply(self, L: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One application of the lower and upper operators to the block's sources, rounded
        outward (module docstring)."""
        fn = native.function("interval_apply")
        if fn is not None:
            lo, hi = np.empty(self.n_src), np.empty(self.n_src)
            fn(self.n_src, self.hptr, self.ts, self.flat, self.plo, self.phi,
               np.ascontiguousarray(L, dtype=np.float64), np.ascontiguousarray(U, dtype=np.float64),
               self.rel_lo, self.rel_hi, self.absolute, lo, hi)
            return lo, hi
        return self.apply_numpy(L, U)

    def apply_numpy(self, L: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p_lo, p_hi, pattern = self._sparse
        mlo, mhi = self.run_min_max(L, U)
        m = np.empty((len(mlo), 2))
        m[:, 0], m[:, 1] = mlo, mhi
        a, b = p_lo @ m, p_hi @ m  # both ends, both bounds: two sparse passes
        lo = np.minimum(a[:, 0], b[:, 0])
        hi = np.maximum(a[:, 1], b[:, 1])
        lo = np.maximum(np.nextafter(lo * (1.0 - self.rel_lo) - self.absolute, -np.inf), 0.0)
        out = np.nextafter(hi * (1.0 + self.rel_hi) + self.absolute, np.inf)
        zero = hi == 0.0
        if zero.any():  # exactly 0 only if no term may be positive (a product may underflow)
            some = pattern @ (mhi != 0.0).astype(np.float64)
            out[zero & (some == 0)] = 0.0
        return lo, out


def _block(ab, h: np.ndarray, src_pos: np.ndarray, n_src: int) -> _Block:
    C = ab.n_cells
    first = ab.tgt[ab.tstart[h]]
    length = ab.tstart[h + 1] - ab.tstart[h]
    lev = np.zeros(len(h), dtype=np.int64) if not len(h) else np.floor(np.log2(length)).astype(np.int64)
    levels = int(lev.max()) + 1 if len(h) else 1
    qa = lev * C + first
    qb = lev * C + first + length - (1 << lev)
    n = int(np.max(np.bincount(src_pos, minlength=1))) if len(h) else 0
    rel = (n + 2) * ULP
    p_rel = float(getattr(ab, "p_rel", 0.0))
    flat = ab.tgt[_ranges(ab.tstart[h], ab.tstart[h + 1] - 1)] if len(h) else np.zeros(0, np.int32)
    ts = np.concatenate([[0], np.cumsum(length)]).astype(np.int32)
    hptr = np.searchsorted(src_pos, np.arange(n_src + 1), side="left").astype(np.int64)
    return _Block(n_cells=C, n_src=n_src, n_hyperedges=len(h), levels=levels, qa=qa, qb=qb,
                  plo=np.ascontiguousarray(ab.p_lo[h], dtype=np.float64),
                  phi=np.ascontiguousarray(ab.p_hi[h], dtype=np.float64),
                  src_pos=np.asarray(src_pos, dtype=np.int64), hptr=hptr, ts=ts,
                  flat=np.ascontiguousarray(flat, dtype=np.int32),
                  rel_lo=1.0 - (1.0 - rel) * (1.0 - p_rel), rel_hi=(1.0 + rel) * (1.0 + p_rel) - 1.0 + 2 * ULP,
                  absolute=(n + 1) * TINY)


@dataclass(frozen=True)
class _Cells:
    """The operators of a set of source cells for the compiled kernel, which reads the
    abstraction's own arrays (`hstart`, `tstart`, `tgt`, `p_lo`, `p_hi`): nothing is copied
    per block. Same sums in the same order as `_Block`, so the same numbers to the bit."""

    fn: Any  # the ctypes function
    cells: np.ndarray
    hstart: np.ndarray
    tstart: np.ndarray
    tgt: np.ndarray
    plo: np.ndarray
    phi: np.ndarray
    n_hyperedges: int
    rel_lo: float
    rel_hi: float
    absolute: float

    def apply(self, L: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.cells)
        lo, hi = np.empty(n), np.empty(n)
        self.fn(n, self.cells, self.hstart, self.tstart, self.tgt, self.plo, self.phi,
                np.ascontiguousarray(L, dtype=np.float64), np.ascontiguousarray(U, dtype=np.float64),
                self.rel_lo, self.rel_hi, self.absolute, lo, hi)
        return lo, hi


@dataclass(frozen=True)
class _ProductCells:
    """`_Cells` for nodes of a counter product, read from its base abstraction's arrays."""

    fn: Any  # the ctypes function
    nodes: np.ndarray
    C: int
    k: int
    base: Any  # the product's base Abstraction
    n_hyperedges: int
    rel_lo: float
    rel_hi: float
    absolute: float

    def apply(self, L: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, b = len(self.nodes), self.base
        lo, hi = np.empty(n), np.empty(n)
        self.fn(n, self.nodes, self.C, self.k, b.hstart, b.kind, b.tstart, b.tgt,
                b.p_lo, b.p_hi, np.ascontiguousarray(L, dtype=np.float64),
                np.ascontiguousarray(U, dtype=np.float64), self.rel_lo, self.rel_hi, self.absolute, lo, hi)
        return lo, hi


def _rounding(ab, n: int) -> dict:
    """Outward rounding of a cell whose largest sum has n terms (module docstring)."""
    rel = (n + 2) * ULP
    p_rel = float(getattr(ab, "p_rel", 0.0))
    return {"rel_lo": 1.0 - (1.0 - rel) * (1.0 - p_rel),
            "rel_hi": (1.0 + rel) * (1.0 + p_rel) - 1.0 + 2 * ULP, "absolute": (n + 1) * TINY}


def _hstart(ab) -> np.ndarray:
    h = getattr(ab, "hstart", None)
    return np.searchsorted(ab.src, np.arange(ab.n_cells + 1), side="left") if h is None else h


def _c64(a: np.ndarray, dtype) -> np.ndarray:
    """`a` as a C-contiguous array of `dtype` (no copy when it already is one)."""
    return np.ascontiguousarray(a, dtype=dtype)


@dataclass
class _Checked:
    """An operator whose every application is checked (`verify.abstraction.checks`): the
    invariants of any correct application, and a rotating sample of its cells recomputed by
    the plain-Python reference from the abstraction's own arrays."""

    op: Any
    cells: np.ndarray
    ref: dict
    applied: int = 0

    @property
    def n_hyperedges(self) -> int:
        return self.op.n_hyperedges

    def apply(self, L: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.op.apply(L, U)
        what = f"interval operator ({type(self.op).__name__}, {len(self.cells)} cells)"
        check_application(lo, hi, what)
        pos = sample(len(self.cells), self.applied)
        rlo, rhi = reference_apply(self.cells[pos], L=L, U=U, **self.ref)
        if not (np.array_equal(lo[pos], rlo) and np.array_equal(hi[pos], rhi)):
            i = int(np.flatnonzero((lo[pos] != rlo) | (hi[pos] != rhi))[0])
            raise ToolCheckFailed(f"{what}: cell {int(self.cells[pos[i]])} gives [{float(lo[pos[i]])!r}, "
                                  f"{float(hi[pos[i]])!r}], the reference [{rlo[i]!r}, {rhi[i]!r}]")
        self.applied += 1
        return lo, hi


def _operator(ab, cells: np.ndarray) -> _Checked:
    """One application of the interval operators to `cells` (checked): the compiled kernel on
    the abstraction's arrays where it is available, else a `_Block` of copied hyperedges."""
    cells = _c64(cells, np.int64)
    op = _unchecked_operator(ab, cells)
    if isinstance(ab, CounterProduct):
        b = ab.base
        ref = {"hstart": b.hstart, "tstart": b.tstart, "tgt": b.tgt, "kind": b.kind, "k": ab.k,
               "C": b.n_cells, "plo": b.p_lo, "phi": b.p_hi}
    else:
        ref = {"hstart": _hstart(ab), "tstart": ab.tstart, "tgt": ab.tgt, "kind": None, "k": 0,
               "C": ab.n_cells, "plo": ab.p_lo, "phi": ab.p_hi}
    ref.update({k: op.__dict__[k] if k in op.__dict__ else getattr(op, k) for k in ("rel_lo", "rel_hi", "absolute")})
    return _Checked(op, cells, ref)


def _unchecked_operator(ab, cells: np.ndarray):
    """The kernel (or numpy block) of `_operator`, without its checks."""
    if isinstance(ab, CounterProduct) and native.function("interval_apply_product") is not None:
        b, C = ab.base, ab.base.n_cells
        if native_ready(b):
            per = b.hstart[cells % C + 1] - b.hstart[cells % C]
            return _ProductCells(fn=native.function("interval_apply_product"), nodes=cells, C=C, k=ab.k, base=b,
                                 n_hyperedges=int(per.sum()), **_rounding(ab, int(per.max(initial=0))))
    fn = native.function("interval_apply_cells")
    if fn is None:
        h, pos = _cell_hyperedges(ab, cells)
        return _block(ab, h, pos, len(cells))
    hstart = _c64(_hstart(ab), np.int64)
    per = hstart[cells + 1] - hstart[cells]
    return _Cells(fn=fn, cells=cells, hstart=hstart, tstart=_c64(ab.tstart, np.int32),
                  tgt=_c64(ab.tgt, np.int32), plo=_c64(ab.p_lo, np.float64), phi=_c64(ab.p_hi, np.float64),
                  n_hyperedges=int(per.sum()), **_rounding(ab, int(per.max(initial=0))))


def _cell_hyperedges(ab, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hyperedges leaving `cells` and the position of their source in `cells`."""
    pos = np.full(ab.n_cells, -1, dtype=np.int64)
    pos[cells] = np.arange(len(cells))
    h = np.flatnonzero(pos[ab.src] >= 0)
    return h, pos[ab.src[h]]


def bounded(ab, active: np.ndarray, absorbing: np.ndarray, absorb_lo: np.ndarray,
            absorb_hi: np.ndarray, steps: int, cap: float = np.inf) -> Bounds:
    """Value of the first `steps` steps: an absorbing cell gives its value when its action is
    taken at a step t ≤ steps (t = 1 at the start cell), nothing else counts. V_1 is the
    absorbing value itself, so steps − 1 applications of the operators remain. The values
    grow with the horizon (absorbing values ≥ 0), so stopping early keeps the lower bound
    sound; the upper iterate may stop only once it is a post-fixpoint (its next rounded value
    is nowhere larger), from which no later step can rise. `cap` is a sound ceiling of the
    values (1 for probabilities), so a saturated upper bound is a post-fixpoint too."""
    cells = np.flatnonzero(active & ~absorbing)
    blk = _operator(ab, cells)
    L = np.where(absorbing, absorb_lo, 0.0)
    U = np.where(absorbing, absorb_hi, 0.0)
    done = 1
    for done in range(1, steps):
        if not blk.n_hyperedges:
            break
        lo, hi = blk.apply(L, U)
        hi = np.minimum(hi, cap)
        # the operators are monotone and the iterates start below the values: no step may
        # lower a bound (a kernel that does is wrong, whatever it returned)
        if (lo < L[cells]).any() or (hi < U[cells]).any():
            raise ToolCheckFailed(f"bounded iteration step {done}: a bound decreased")
        if np.all(lo <= L[cells]) and np.all(hi <= U[cells]):
            break  # neither bound can move any more (see above)
        L[cells], U[cells] = np.maximum(L[cells], lo), hi
    check_bounds(L, U, "bounded iteration", cap=max(cap, float(np.max(absorb_hi, initial=0.0))))
    return Bounds(L, U, done + 1 if steps > 0 else 0, True)


def unbounded(ab, active: np.ndarray, absorbing: np.ndarray, absorb_lo: np.ndarray,
              absorb_hi: np.ndarray, upper_init: np.ndarray, cut: np.ndarray,
              tol: float = 1e-12, max_sweeps: int = 2000, reward: np.ndarray | None = None,
              order: tuple[list, list] | None = None) -> Bounds:
    """Expected value at the first absorbing cell (0 if none is ever entered), plus the
    per-step `reward` of every non-absorbing cell on the way (None: no reward), from below
    (starting at 0) and above (starting at `upper_init`, a sound overestimate). `order`:
    `levels(ab, active, absorbing, cut)` when the caller has it already."""
    levels_, cyclic = levels(ab, active, absorbing, cut) if order is None else order
    blocks = [_operator(ab, cells) for cells in levels_]
    L = np.where(absorbing, absorb_lo, 0.0)
    U = np.where(absorbing, absorb_hi, upper_init)
    converged, sweeps = False, 0
    for sweeps in range(1, max_sweeps + 1):
        delta = 0.0
        for cells, blk, cyc in zip(levels_, blocks, cyclic):
            r = None if reward is None else reward[cells]
            for _inner in range(10_000 if cyc else 1):
                lo, hi = blk.apply(L, U)
                if r is not None:  # a sum of two non-negative floats: one more ulp each way
                    lo = np.nextafter(lo + r, -np.inf)
                    hi = np.nextafter(hi + r, np.inf)
                newL, newU = np.maximum(L[cells], lo), np.minimum(U[cells], hi)
                moved = U[cells] != newU  # an upper bound that stays ∞ did not move (∞ − ∞ is no change)
                d = max(float(np.max(newL - L[cells], initial=0.0)),
                        float(np.max(np.subtract(U[cells], newU, out=np.zeros(len(newU)), where=moved),
                                     initial=0.0)))
                L[cells], U[cells] = newL, newU
                delta = max(delta, d)
                if d <= tol * max(1.0, float(np.max(newU, initial=0.0))):
                    break
        if delta <= tol:
            converged = True
            break
    check_bounds(L, U, "unbounded iteration")
    return Bounds(L, U, sweeps, converged)


def levels(ab, active: np.ndarray, absorbing: np.ndarray, cut: np.ndarray) -> tuple[list, list]:
    """Active non-absorbing cells grouped so that each group depends only on earlier groups,
    absorbing cells and `cut` cells (edges into cut cells are ignored for the order): strongly
    connected components of the rest, peeled from the sinks. Returns (groups, is_cyclic)."""
    cells = np.flatnonzero(active & ~absorbing)
    if not len(cells):
        return [], []
    order = _levels_native(ab, active & ~absorbing, cut, cells)
    if order is None:
        order = _levels_numpy(ab, active, absorbing, cut, cells)
    check_levels(order[0], cells, "sweep order")
    return order


def _levels_native(ab, inner: np.ndarray, cut: np.ndarray, cells: np.ndarray):
    """`levels` by the compiled Tarjan search with heights (no per-edge arrays), or None."""
    fn = native.function("scc_heights")
    if fn is None or not native_ready(ab):
        return None
    C = ab.n_cells
    comp = np.empty(C, dtype=np.int32)
    height = np.zeros(C, dtype=np.int32)
    cyclic = np.zeros(C, dtype=np.uint8)
    scratch = [np.empty(C, dtype=np.int32) for _ in range(4)]
    fn(C, ab.hstart, ab.tstart, ab.tgt, np.ascontiguousarray(inner, dtype=np.uint8),
       np.ascontiguousarray(cut, dtype=np.uint8), comp, height, cyclic, *scratch,
       np.empty(C, dtype=np.int64), np.empty(C, dtype=np.int64), np.empty(C, dtype=np.uint8))
    lvl = height[comp[cells]]
    order = np.argsort(lvl, kind="stable")
    lv = int(lvl.max()) + 1
    splits = np.searchsorted(lvl[order], np.arange(lv + 1))
    groups, cyc = [], []
    for k in range(lv):
        g = cells[order[splits[k]:splits[k + 1]]]
        groups.append(g)
        cyc.append(bool(np.any(cyclic[comp[g]])))
    return groups, cyc


def _levels_numpy(ab, active: np.ndarray, absorbing: np.ndarray, cut: np.ndarray, cells: np.ndarray):
    n = ab.n_cells
    inner = active & ~absorbing
    # edges between inner cells, into no cut cell; sorted by source (hyperedges are), so the
    # graph is assembled as CSR directly, 32-bit indices
    keep = np.repeat(inner[ab.src], np.diff(ab.tstart))
    keep &= inner[ab.tgt]
    keep &= ~cut[ab.tgt]
    es = np.repeat(ab.src, np.diff(ab.tstart))[keep]
    et = np.ascontiguousarray(ab.tgt[keep], dtype=np.int32)
    del keep
    indptr = np.searchsorted(es, np.arange(n + 1), side="left")
    g = sp.csr_matrix((np.ones(len(et), dtype=np.int8), et, indptr), shape=(n, n))
    _, lab = csgraph.connected_components(g, directed=True, connection="strong")
    del g
    lab_c = lab[cells]
    uniq, comp = np.unique(lab_c, return_inverse=True)
    cid = np.full(n, -1, dtype=np.int32 if n < 2 ** 31 else np.int64)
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
