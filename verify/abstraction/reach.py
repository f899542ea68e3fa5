"""Reachability over the abstraction's hyperedges (`verify.abstraction.graph`): forward from
start cells (also of a counter product), backward to target cells, and "does a hyperedge's run
meet a cell set". The compiled searches (`verify.abstraction.native`) where available, else one
breadth-first layer at a time over the hyperedge arrays — no cell graph is built either way;
every result is checked by certificate (`verify.abstraction.checks`).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from verify.abstraction import checks
from verify.abstraction.graph import Abstraction, _hstart_of, _ranges, native_ready


def reach_mask(adj: sp.csr_matrix, starts: np.ndarray) -> np.ndarray:
    """Nodes reachable from any of `starts` (bool mask), by one BFS from a virtual root."""
    n = adj.shape[0]
    starts = np.unique(np.asarray(starts, dtype=np.int64))
    adj = adj.tocsr()
    # the graph plus a root row n → starts, assembled from adj's own index arrays (one copy of
    # the indices; stacking sparse blocks would convert the whole graph to COO and back)
    idx = np.result_type(adj.indices.dtype, np.int32 if n + 1 < 2 ** 31 else np.int64)
    indptr = np.concatenate([adj.indptr, [adj.indptr[-1] + len(starts)]]).astype(idx, copy=False)
    indices = np.concatenate([adj.indices.astype(idx, copy=False), starts.astype(idx)])
    big = sp.csr_matrix((np.ones(len(indices), dtype=np.int8), indices, indptr), shape=(n + 1, n + 1))
    order = csgraph.breadth_first_order(big, n, directed=True, return_predecessors=False)
    mask = np.zeros(n + 1, dtype=bool)
    mask[order] = True
    return mask[:n]


def _native_reach(base: "Abstraction", starts: np.ndarray, n_nodes: int, k: int,
                  product: bool) -> np.ndarray | None:
    """Reachability by the compiled breadth-first search over `base`'s arrays (its counter
    product with levels 0..k if `product`), or None where the kernel or the dtypes are not
    there (the numpy search runs instead)."""
    from verify.abstraction import native

    fn = native.function("reach")
    if fn is None or not native_ready(base):
        return None
    mask = np.zeros(n_nodes, dtype=np.uint8)
    queue = np.empty(n_nodes, dtype=np.int64)
    st = np.ascontiguousarray(np.asarray(starts, dtype=np.int64))
    fn(len(st), st, base.n_cells, k, base.hstart, base.kind.ctypes.data if product else None,
       base.tstart, base.tgt, mask, queue)
    return mask.view(bool)


def reach_backward(ab, targets: np.ndarray) -> np.ndarray:
    """Cells of `ab` from which a cell of the mask `targets` is reachable (the targets
    included): the same mask as `reach_mask(ab.adjacency.T.tocsr(), targets)`, by the compiled
    search over a reversed index of one 32-bit entry per edge where available."""
    from verify.abstraction import native

    fn = native.function("reach_back")
    if fn is None or not native_ready(ab):
        out = reach_mask(ab.adjacency.T.tocsr(), np.flatnonzero(targets)) if targets.any() \
            else np.zeros(len(targets), dtype=bool)
        checks.check_backward(_hstart_of(ab), ab.tstart, ab.tgt, targets, out, "backward reachability")
        return out
    C = ab.n_cells
    mask = np.ascontiguousarray(targets, dtype=np.uint8).copy()
    fn(C, ab.hstart, ab.tstart, ab.tgt, np.empty(C + 1, dtype=np.int64), np.empty(ab.n_edges, dtype=np.int32),
       mask, np.empty(C, dtype=np.int64))
    out = mask.view(bool)
    checks.check_backward(ab.hstart, ab.tstart, ab.tgt, targets, out, "backward reachability")
    return out


def runs_meet(ab, h: np.ndarray, R: np.ndarray) -> np.ndarray:
    """For each hyperedge h[i]: does its target run contain a cell of the mask R."""
    from verify.abstraction import native

    fn = native.function("runs_any")
    h = np.ascontiguousarray(h, dtype=np.int64)
    if fn is None or not native_ready(ab):
        if not len(h):
            return np.zeros(0, dtype=bool)
        n_e = ab.tstart[h + 1] - ab.tstart[h]
        return np.logical_or.reduceat(R[ab.tgt[_ranges(ab.tstart[h], ab.tstart[h + 1] - 1)]],
                                      np.cumsum(n_e) - n_e)
    out = np.empty(len(h), dtype=np.uint8)
    fn(len(h), h, ab.tstart, ab.tgt, np.ascontiguousarray(R, dtype=np.uint8), out)
    checks.check_runs_meet(h, ab.tstart, ab.tgt, R, out.view(bool), "run test")
    return out.view(bool)


def reach_forward(ab, starts: np.ndarray) -> np.ndarray:
    """Cells (or product nodes) of `ab` reachable from `starts` along its hyperedges: the same
    mask as `reach_mask(ab.adjacency, starts)`, by the compiled breadth-first search where
    available, else one breadth-first layer at a time over the hyperedge arrays — no cell
    graph is built either way (at λ 0.935 that graph, and scipy's float64 copy of it, are the
    largest arrays a run holds)."""
    mask = _native_reach(ab, starts, ab.n_cells, 0, False)
    if mask is None:
        mask = _reach_numpy(ab, starts)
    b = getattr(ab, "base", None)  # a counter product (verify.abstraction.counter): its base's arrays
    if b is not None:
        checks.check_forward(b.hstart, b.tstart, b.tgt, starts, mask, "counter-product reachability", b.kind, ab.k)
    else:
        checks.check_forward(_hstart_of(ab), ab.tstart, ab.tgt, starts, mask, "forward reachability")
    return mask


def _reach_numpy(ab, starts: np.ndarray) -> np.ndarray:
    n = ab.n_cells
    hstart = getattr(ab, "hstart", None)
    if hstart is None:
        hstart = np.searchsorted(ab.src, np.arange(n + 1), side="left")
    mask = np.zeros(n, dtype=bool)
    frontier = np.unique(np.asarray(starts, dtype=np.int64))
    mask[frontier] = True
    while len(frontier):
        h = _ranges(hstart[frontier], hstart[frontier + 1] - 1)
        t = ab.tgt[_ranges(ab.tstart[h], ab.tstart[h + 1] - 1)]
        t = np.unique(t[~mask[t]])
        mask[t] = True
        frontier = t
    return mask
