"""The sound interval abstraction of the closed loop (engine (b); engine (a) is the exact
enumeration in `verify.abstraction.enumeration`).

Two hidden classes, beliefs in log-odds l. The closed loop at (x, l) with action a = π(x, l):

* informative instrument: x' = next_volume[a, x], l' = l + llr(o) for every outcome o of
  nonzero probability (outcomes grouped by their LLR: an HRMS use has 5750 outcomes but about
  420 distinct shifts; ±∞ shifts lead to certainty);
* uninformative instrument: x' = next_volume[a, x], l' = l;
* accumulate: x' ~ acc_kernel.row(x), l' = prior (a new sample);
* declaration: back to the prior at the same volume (the closed loop of the rollouts; checkers
  that need the declaration to end the run treat declaring cells as absorbing).

`build_abstraction` is exhaustive: the image of a cell (lo, hi) under a shift s is exactly
(lo + s, hi + s) because the update is monotone; it is widened by `EPS` (far above float
rounding and the 1e-10 LLR grouping) and connected to every cell it overlaps, so every concrete
successor is covered. Only cells reachable from the start cells are expanded, in bulk, one
breadth-first layer at a time. Each abstract transition ("hyperedge") keeps P(group | b) at
both ends of the cell: the probability is linear in b, so the two ends bound it over the whole
cell.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from lifedet.belief import OutcomeGroups, group_outcomes
from lifedet.model import ActionKind, Model
from lifedet.policy import AlphaVectorPolicy
from verify.abstraction import checks
from verify.abstraction.cells import Partition
from verify.arithmetic import ULP

EPS = 1e-9  # log-odds widening of every image
IDX = np.int32  # cell indices (src, tgt, label): a partition holds far fewer than 2^31 cells
FMAX = np.finfo(float).max


class EdgeKind(IntEnum):
    OUTCOME = 0  # an informative instrument outcome group
    SILENT = 1  # an uninformative instrument use (belief unchanged)
    ACCUMULATE = 2  # to the prior at a new volume
    DECLARE = 3  # reset to the prior at the same volume (energy drawn, age 0 with resources)
    LOST = 4  # an instrument run that loses the sample to age: reset like a declaration


def outcome_groups(model: Model) -> tuple[OutcomeGroups | None, ...]:
    """LLR groups of every instrument's outcome table (None for other actions)."""
    return tuple(group_outcomes(model.obs[a]) if model.kind[a] == ActionKind.INSTRUMENT else None
                 for a in range(model.n_actions))


# ---------------------------------------------------------------------------------------------
# engine (b): the abstraction


@dataclass(frozen=True)
class Abstraction:
    """Abstract transitions of the reachable cells, sorted by source cell.

    Hyperedge h leaves cell `src[h]`; with probability between `p_lo[h]` and `p_hi[h]` (its
    values at the two ends of the cell, linear in between) the successor is one of the cells
    `targets(h)` = `tgt[tstart[h]:tstart[h+1]]`, a contiguous run of cells of one volume."""

    partition: Partition
    starts: np.ndarray
    reached: np.ndarray  # (C,) bool: expanded (reachable from `starts`)
    src: np.ndarray  # (H,) IDX
    kind: np.ndarray  # (H,) EdgeKind, int8
    label: np.ndarray  # (H,) IDX: group index (OUTCOME), new volume (ACCUMULATE), else -1
    p_lo: np.ndarray  # (H,)
    p_hi: np.ndarray  # (H,)
    tstart: np.ndarray  # (H+1,) IDX (an abstraction holds fewer than 2^31 edges)
    tgt: np.ndarray  # (E,) IDX
    hstart: np.ndarray = field(repr=False)  # (C+1,) hyperedges of cell c: hstart[c]:hstart[c+1]
    p_rel: float = 0.0  # relative rounding bound of p_lo / p_hi (outward in the iteration)

    @property
    def n_cells(self) -> int:
        return self.partition.n_cells

    @property
    def n_hyperedges(self) -> int:
        return len(self.src)

    @property
    def n_edges(self) -> int:
        return len(self.tgt)

    @cached_property
    def adjacency(self) -> sp.csr_matrix:
        """Cell graph (an edge for every hyperedge target, repeats kept), C × C."""
        return _cell_graph(self.n_cells, self.hstart, self.tstart, self.tgt)

    def weighted_from(self, active: np.ndarray) -> sp.csr_matrix:
        """The cell graph from the `active` cells (other rows empty), weighted by −log of an
        upper bound on P(c → t) (the larger end probabilities of the hyperedges from c that
        overlap t, summed), plus 1e-9 since sparse graphs drop zero weights: shortest paths are
        the most probable ones (used only to choose which abstract counterexample to replay
        first). Every path from a scope's start cells stays among its active cells, so the
        other rows are not needed. Assembled as CSR directly, 32-bit indices where they fit."""
        h = np.flatnonzero(active[self.src])
        n_e = self.tstart[h + 1] - self.tstart[h]
        idx = np.int32 if self.n_cells < 2 ** 31 and len(self.tgt) < 2 ** 31 else np.int64
        per_cell = np.where(active, self.tstart[self.hstart[1:]] - self.tstart[self.hstart[:-1]], 0)
        indptr = np.zeros(self.n_cells + 1, dtype=idx)
        np.cumsum(per_cell, out=indptr[1:])
        del per_cell
        et = self.tgt[_ranges(self.tstart[h], self.tstart[h + 1] - 1)].astype(idx)
        p = np.repeat(np.maximum(self.p_lo[h], self.p_hi[h]), n_e)
        del h, n_e
        g = sp.csr_matrix((p, et, indptr), shape=(self.n_cells, self.n_cells))
        g.sum_duplicates()
        g.data = -np.log(np.clip(g.data, 1e-300, 1.0)) + 1e-9
        return g

    def targets(self, h: int) -> np.ndarray:
        return self.tgt[self.tstart[h]:self.tstart[h + 1]]


def _cell_graph(n: int, hstart: np.ndarray, tstart: np.ndarray, tgt: np.ndarray) -> sp.csr_matrix:
    """The n × n graph with an edge for every hyperedge target (repeats kept): hyperedges are
    sorted by source, so node c's edges are tgt[tstart[hstart[c]]:tstart[hstart[c+1]]]."""
    indptr = np.asarray(tstart[hstart], dtype=np.int64)
    return sp.csr_matrix((np.ones(len(tgt), dtype=np.int8), tgt, indptr), shape=(n, n))


def native_ready(ab) -> bool:
    """Whether the compiled kernels may read `ab`'s arrays in place: an Abstraction whose
    arrays have the dtypes the C code declares (int64 hstart, 32-bit tstart and tgt, int8
    kind, float64 probabilities), each contiguous."""
    if not isinstance(ab, Abstraction):
        return False
    want = {"hstart": np.int64, "tstart": np.int32, "tgt": np.int32, "kind": np.int8,
            "p_lo": np.float64, "p_hi": np.float64}
    return all(getattr(ab, f).dtype == t and getattr(ab, f).flags.c_contiguous for f, t in want.items())


def _hstart_of(ab) -> np.ndarray:
    """hstart of an abstraction-like graph (test graphs may carry only `src`)."""
    h = getattr(ab, "hstart", None)
    return np.searchsorted(ab.src, np.arange(ab.n_cells + 1), side="left") if h is None else h


def build_abstraction(model: Model, policy: AlphaVectorPolicy, part: Partition,
                      starts: np.ndarray, groups: tuple[OutcomeGroups | None, ...] | None = None,
                      eps: float = EPS) -> Abstraction:
    """Expand the cells reachable from `starts`, one breadth-first layer at a time."""
    if model.n_hidden != 2:
        raise ValueError("the interval abstraction needs two hidden classes")
    groups = outcome_groups(model) if groups is None else groups
    C = part.n_cells
    if C >= 2 ** 31:
        raise ValueError(f"{C} cells: more than 32-bit cell indices hold")
    reached = np.zeros(C, dtype=bool)
    frontier = np.unique(np.asarray(starts, dtype=np.int64))
    reached[frontier] = True
    parts: list[dict[str, np.ndarray]] = []
    weights = part.end_weights()
    while len(frontier):
        hs = _expand(model, part, groups, frontier, eps, weights)
        parts.append(hs)
        mark = np.zeros(C, dtype=bool)
        mark[_ranges(hs["first"], hs["last"])] = True
        frontier = np.flatnonzero(mark & ~reached)
        reached[frontier] = True
    # one array at a time, each layer's copy dropped as soon as it is joined (peak memory:
    # the hyperedge arrays once, plus one being reordered)
    cat = {k: np.concatenate([p.pop(k) for p in parts]) for k in list(parts[0])}
    del parts
    order = np.argsort(cat["src"], kind="stable")
    for k in cat:
        cat[k] = cat[k][order]
    del order
    first, last = cat.pop("first"), cat.pop("last")
    counts = last - first + 1
    if int(counts.sum()) >= 2 ** 31:
        raise ValueError(f"{int(counts.sum())} edges: more than 32-bit edge offsets hold")
    tstart = np.concatenate([[0], np.cumsum(counts)]).astype(IDX)
    del counts
    tgt = _ranges(first, last, IDX)
    del first, last
    hstart = np.searchsorted(cat["src"], np.arange(C + 1), side="left")
    return Abstraction(partition=part, starts=np.unique(np.asarray(starts, dtype=np.int64)),
                       reached=reached, src=cat["src"], kind=cat["kind"], label=cat["label"],
                       p_lo=cat["p_lo"], p_hi=cat["p_hi"], tstart=tstart, tgt=tgt, hstart=hstart,
                       p_rel=probability_rounding(groups))


def same_but_kernel(a: Model, b: Model) -> bool:
    """Whether two models have the same closed-loop dynamics except the accumulation kernel
    (a `robust_to` environment with another plume rate): every array an abstraction reads
    besides the kernel is equal, and the instruments' outcome tables are the same."""
    if a.n_hidden != b.n_hidden or a.n_actions != b.n_actions or a.capacity != b.capacity:
        return False
    if not all(np.array_equal(getattr(a, f), getattr(b, f)) for f in
               ("kind", "declares", "next_volume", "informative", "prior")):
        return False
    return all((u is None and v is None) or (u is not None and v is not None and
                                             (u is v or np.array_equal(u, v)))
               for u, v in zip(a.obs, b.obs))


def with_kernel(ab: Abstraction, model: Model) -> Abstraction:
    """`ab` under `model`, a model that differs from ab's only in the accumulation kernel
    (`same_but_kernel`): the same arrays as `build_abstraction(model, …)` with ab's partition
    and start cells, built by replacing only the accumulation hyperedges. Sound and equal
    because the expanded cells cannot change: accumulation leads only to prior cells, which
    are start cells whenever every volume's prior cell is one (the loop scopes) or every cell
    is (scope all)."""
    part = ab.partition
    starts = np.zeros(part.n_cells, dtype=bool)
    starts[ab.starts] = True
    if not starts[part.prior_cell].all():
        raise ValueError("with_kernel needs an abstraction expanded from every prior cell")
    acc_cell = ab.reached & (model.kind[part.action] == ActionKind.ACCUMULATE)
    cells = np.flatnonzero(acc_cell)
    i, xp, p = model.acc_kernel.edges(part.volume[cells])
    # every hyperedge of a cell comes from its one action, so a cell keeps all its hyperedges
    # or has only new ones: each lands at its cell's new offset, in the order a fresh build
    # gives (fields written one at a time into their place: no sorted copies)
    per_cell = np.diff(ab.hstart)
    per_cell[cells] = np.bincount(i, minlength=len(cells))
    hstart = np.zeros(part.n_cells + 1, dtype=np.int64)
    np.cumsum(per_cell, out=hstart[1:])
    del per_cell
    kept_h = np.flatnonzero(~acc_cell[ab.src]).astype(IDX)  # 32-bit: H < 2^31 (tstart is)
    dest = kept_h + (hstart[:-1] - ab.hstart[:-1]).astype(IDX)[ab.src[kept_h]]
    first_new = hstart[cells][i]
    rank = np.arange(len(i)) - np.searchsorted(i, i, side="left")  # i is sorted: edges row by row
    dest_new = first_new + rank
    H2 = int(hstart[-1])

    where = (kept_h, dest, dest_new)
    del kept_h, dest, dest_new
    # the target runs first (their scratch is the largest), then the per-hyperedge fields
    lengths = _place(H2, where, np.diff(ab.tstart), 1, IDX)
    run_first = _place(H2, where, ab.tgt[ab.tstart[:-1]], part.prior_cell[xp], IDX)
    tstart = np.zeros(H2 + 1, dtype=IDX)
    np.cumsum(lengths, out=tstart[1:])
    run_last = run_first + lengths
    del lengths
    run_last -= 1
    tgt = _ranges(run_first, run_last, IDX)
    del run_first, run_last
    src = _place(H2, where, ab.src, cells[i], IDX)
    kind = _place(H2, where, ab.kind, int(EdgeKind.ACCUMULATE), np.int8)
    label = _place(H2, where, ab.label, xp, IDX)
    p_lo, p_hi = _place(H2, where, ab.p_lo, p, np.float64), _place(H2, where, ab.p_hi, p, np.float64)
    del where
    return Abstraction(partition=part, starts=ab.starts, reached=ab.reached, src=src, kind=kind,
                       label=label, p_lo=p_lo, p_hi=p_hi, tstart=tstart, tgt=tgt, hstart=hstart,
                       p_rel=ab.p_rel)


def _place(n: int, where: tuple, old: np.ndarray, new, dtype) -> np.ndarray:
    """An array of n values: old[kept] at the kept hyperedges' new positions, `new` at the new
    hyperedges' (`with_kernel`)."""
    kept, dest, dest_new = where
    out = np.empty(n, dtype=dtype)
    out[dest] = old[kept]
    out[dest_new] = new
    return out


def probability_rounding(groups) -> float:
    """A relative bound on the rounding error of every hyperedge probability: a group's
    likelihood is a float sum of `count` outcome likelihoods ((count − 1) ulps), weighted by
    (1 − b) and b (3 ulps each), one product and one sum (2 ulps); kernel and declaration
    probabilities are the model's own floats (exact)."""
    m = max((int(g.count.max()) for g in groups if g is not None and g.count is not None
             and len(g.count)), default=1)
    return (m + 8) * ULP


def _ranges(first: np.ndarray, last: np.ndarray, dtype=np.int64) -> np.ndarray:
    """Concatenation of the integer ranges first[i]..last[i] (inclusive), as `dtype` (which
    must hold every value and the total length). Temporaries: one array per range, and the
    positions added a million at a time (the output is the only array of its length)."""
    n = last - first + 1
    if len(n) == 0:
        return np.zeros(0, dtype=dtype)
    base = np.cumsum(n, dtype=dtype)
    base -= n
    np.subtract(first, base, out=base, casting="same_kind")  # first[i] − (offset of range i)
    out = np.repeat(base, n)
    del base
    step = 1 << 20
    for a in range(0, len(out), step):
        out[a:a + step] += np.arange(a, min(a + step, len(out)), dtype=dtype)
    return out


CELL_GROUP_BLOCK = 1 << 20  # cells × outcome groups evaluated at once when expanding


def _expand(model: Model, part: Partition, groups, F: np.ndarray, eps, weights) -> dict:
    """Hyperedges of the frontier cells F (all kinds), as flat arrays."""
    out = []
    act = part.action[F]
    kinds = model.kind[act]
    # declarations: reset to the prior at the next observed state (the same volume)
    d = F[kinds == ActionKind.DECLARE]
    if len(d):
        t = part.prior_cell[model.next_volume[part.action[d], part.volume[d]]]
        out.append(_pack(d, EdgeKind.DECLARE, -1, 1.0, 1.0, t, t))
    if model.ends is not None:  # runs that lose the sample to age: a new sample, as above
        ins = kinds == ActionKind.INSTRUMENT
        gone = np.zeros(len(F), dtype=bool)
        gone[ins] = model.ends[act[ins], part.volume[F[ins]]]
        if gone.any():
            g = F[gone]
            t = part.prior_cell[model.next_volume[part.action[g], part.volume[g]]]
            out.append(_pack(g, EdgeKind.LOST, -1, 1.0, 1.0, t, t))
            kinds = np.where(gone, -1, kinds)  # no outcome hyperedges for them
    # accumulation: prior at every new volume of nonzero kernel probability
    a = F[kinds == ActionKind.ACCUMULATE]
    if len(a):
        i, xp, p = model.acc_kernel.edges(part.volume[a])
        t = part.prior_cell[xp]
        out.append(_pack(a[i], EdgeKind.ACCUMULATE, xp, p, p, t, t))
    # instruments
    for ai in np.unique(act[kinds == ActionKind.INSTRUMENT]):
        cells = F[act == ai]
        x = part.volume[cells]
        xn = model.next_volume[ai, x]
        info = model.informative[ai, x]
        if np.any(~info):
            c = cells[~info]
            f, l = _image(part, c, xn[~info], 0.0, eps)
            out.append(_pack(c, EdgeKind.SILENT, -1, 1.0, 1.0, f, l))
        if np.any(info) and _expand_native(part, groups[ai], cells[info], xn[info], eps, weights, out):
            pass  # the compiled loop wrote the outcome hyperedges (same arrays, same order)
        elif np.any(info):
            out.append(_outcomes_numpy(part, groups[ai], cells[info], xn[info], eps, weights))
    return {k: np.concatenate([o[k] for o in out]) for k in out[0]}


def _outcomes_numpy(part: Partition, g, cells: np.ndarray, xn: np.ndarray, eps: float, weights) -> dict:
    """The outcome hyperedges of an informative instrument from `cells` (successor volumes
    `xn`), by numpy: cells × groups tables, a block of cells at a time (the largest instrument
    has thousands of groups), so memory stays bounded; the hyperedges and their order are those
    of one block (np.nonzero is row-major)."""
    S0, S1 = g.lik[None, :, 0], g.lik[None, :, 1]
    step = max(1, CELL_GROUP_BLOCK // max(len(g.llr), 1))
    out = []
    for b0 in range(0, len(cells), step):
        c, xi = cells[b0:b0 + step], xn[b0:b0 + step]
        # P(group | b) = (1 − b)·S0 + b·S1 at both ends, (1 − b) and b each computed directly
        # (accurate where b is within 1e-17 of 0 or 1); a group is kept exactly where it has
        # positive probability somewhere in the cell, whatever floats say
        w0l, w1l, w0h, w1h = (w[c][:, None] for w in weights)
        keep = (((w0l > 0) | (w0h > 0)) & (S0 > 0)) | (((w1l > 0) | (w1h > 0)) & (S1 > 0))
        ci, gi = np.nonzero(keep)
        plo = w0l[ci, 0] * S0[0, gi] + w1l[ci, 0] * S1[0, gi]
        phi = w0h[ci, 0] * S0[0, gi] + w1h[ci, 0] * S1[0, gi]
        f, l = _image(part, c[ci], xi[ci], g.llr[gi], eps)
        out.append(_pack(c[ci], EdgeKind.OUTCOME, gi, plo, phi, f, l))
    return {k: np.concatenate([o[k] for o in out]) for k in out[0]} if out else \
        _pack(np.zeros(0, dtype=np.int64), EdgeKind.OUTCOME, -1, 0.0, 0.0, np.zeros(0, np.int64), np.zeros(0, np.int64))


def _expand_native(part: Partition, g, cells: np.ndarray, xn: np.ndarray, eps: float, weights,
                   out: list) -> bool:
    """The outcome hyperedges of `cells` by the compiled loop (`native.expand_outcomes`: the
    numpy block below, operation for operation, without its cells × groups tables); False
    where it is not available (then numpy runs)."""
    from verify.abstraction import native

    fn = native.function("expand_outcomes")
    if fn is None:
        return False
    f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (part.lo, part.hi, *weights)]
    lik = np.ascontiguousarray(g.lik, dtype=np.float64)
    S0, S1 = np.ascontiguousarray(lik[:, 0]), np.ascontiguousarray(lik[:, 1])
    llr = np.ascontiguousarray(g.llr, dtype=np.float64)
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    xn = np.ascontiguousarray(xn, dtype=np.int64)
    start = np.ascontiguousarray(part.start, dtype=np.int64)
    args = (len(cells), cells, xn, f64[0], f64[1], start, *f64[2:], len(llr), S0, S1, llr, float(eps))
    z32, zf, z64 = np.zeros(0, np.int32), np.zeros(0), np.zeros(0, np.int64)
    n = int(fn(*args, 0, z32, z32, zf, zf, z64, z64))
    src, label = np.empty(n, dtype=IDX), np.empty(n, dtype=IDX)
    plo, phi = np.empty(n), np.empty(n)
    first, last = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
    fn(*args, n, src, label, plo, phi, first, last)
    got = {"src": src, "kind": np.full(n, int(EdgeKind.OUTCOME), dtype=np.int8), "label": label,
           "p_lo": plo, "p_hi": phi, "first": first, "last": last}
    _check_expansion(part, g, cells, xn, eps, weights, got)
    out.append(got)
    return True


def _check_expansion(part: Partition, g, cells: np.ndarray, xn: np.ndarray, eps: float, weights,
                     got: dict) -> None:
    """The compiled outcome hyperedges of a sample of `cells` (sorted) recomputed by the numpy
    path (`verify.abstraction.checks`): the same arrays, or the tool check fails."""
    if len(cells) and np.any(np.diff(cells) <= 0):
        raise ValueError("_check_expansion needs the cells sorted")
    pos = checks.sample(len(cells), len(cells), size=8)
    want = _outcomes_numpy(part, g, cells[pos], xn[pos], eps, weights)
    # the kernel writes cell after cell in the order of `cells` (sorted): each cell's rows are
    # one run of `src`
    lo = np.searchsorted(got["src"], cells[pos], side="left")
    hi = np.searchsorted(got["src"], cells[pos], side="right")
    rows = _ranges(lo, hi - 1)
    for k, v in want.items():
        if not np.array_equal(got[k][rows], v):
            raise checks.ToolCheckFailed(f"outcome hyperedges of cells {cells[pos].tolist()}: "
                                         f"'{k}' differs from the numpy recomputation")


def _pack(src, kind, label, p_lo, p_hi, first, last) -> dict:
    n = len(src)
    return {"src": np.asarray(src, dtype=IDX), "kind": np.full(n, int(kind), dtype=np.int8),
            "label": np.broadcast_to(np.asarray(label, dtype=IDX), (n,)).copy(),
            "p_lo": np.broadcast_to(np.asarray(p_lo, dtype=float), (n,)).copy(),
            "p_hi": np.broadcast_to(np.asarray(p_hi, dtype=float), (n,)).copy(),
            "first": np.asarray(first, dtype=np.int64), "last": np.asarray(last, dtype=np.int64)}


def _image(part: Partition, c: np.ndarray, xn: np.ndarray, s, eps):
    """Target cell runs [first, last] at volume xn of the cells c shifted by s (±inf allowed)."""
    s = np.broadcast_to(np.asarray(s, dtype=float), c.shape)
    lo, hi = part.lo[c], part.hi[c]
    certain_src = (lo == hi) & np.isinf(lo)
    to_inf = np.where(np.isinf(s), np.sign(s), np.where(certain_src, np.sign(lo), 0.0))
    with np.errstate(invalid="ignore"):
        u = np.clip(lo + s - eps, -FMAX, FMAX)
        v = np.clip(hi + s + eps, -FMAX, FMAX)
    first, last = _runs(part, xn, u, v)
    neg, pos = part.start[xn], part.start[xn + 1] - 1  # the certainty cells of xn
    first = np.where(to_inf < 0, neg, np.where(to_inf > 0, pos, first))
    last = np.where(to_inf < 0, neg, np.where(to_inf > 0, pos, last))
    return first, last


def _runs(part: Partition, xn: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per query i, the cells of volume xn[i] that meet [u[i], v[i]]: the first whose upper
    end is ≥ u and the last whose lower end is ≤ v (both ends increase along a volume's
    cells). One binary search per volume over that volume's float ends: the same answer as a
    search over (volume, end) pairs, several times faster."""
    first = np.empty(len(xn), dtype=np.int64)
    last = np.empty(len(xn), dtype=np.int64)
    if not len(xn):
        return first, last
    order = np.argsort(xn, kind="stable")
    xs = xn[order]
    cut = np.concatenate([[0], np.flatnonzero(xs[1:] != xs[:-1]) + 1, [len(xs)]])
    for g0, g1 in zip(cut[:-1], cut[1:]):
        x = int(xs[g0])
        a, e = int(part.start[x]), int(part.start[x + 1])
        idx = order[g0:g1]
        first[idx] = a + np.searchsorted(part.hi[a:e], u[idx], side="left")
        last[idx] = a + np.searchsorted(part.lo[a:e], v[idx], side="right") - 1
    return first, last
