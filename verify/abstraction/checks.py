"""Checks of every result the verifier decides on, independent of how the kernels were built.

The compiled kernels (`verify.abstraction.native`) are built with the package and loaded only
when their digest matches; still, a verdict must never rest on a number nobody checked (a
miscompiled, stale or tampered kernel; a bug in a numpy twin). So, at run time:

* every application of the interval operators is checked for what must hold of any correct
  one — no NaN, lower ≥ 0, lower ≤ upper — and a few of its cells (a fixed, rotating sample)
  are recomputed by `reference_apply`, a plain-Python loop written from the definition in
  `verify.abstraction.iteration` (the same sums in the same order, so equal to the bit);
* the iterations' results are checked once more at the end (`check_bounds`), and the bounded
  iteration for monotonicity (each step's bounds at least the last: its operators are monotone);
* reachability is checked by certificate: a forward-reachable set must contain its starts and
  be closed under the hyperedges; a backward set ("can reach the targets") must contain the
  targets and every cell with an edge into it;
* the outcome hyperedges an instrument's kernel writes are recomputed by the numpy path for a
  sample of cells.

A breach raises `ToolCheckFailed`: an internal error (exit 3, "tool check failed"), never a
verdict. The cost is a few percent of a run (measured in benchmarks/verify.py).
"""
from __future__ import annotations

import math

import numpy as np


class ToolCheckFailed(RuntimeError):
    """A result of the verifier's own engine failed a check: exit 3, never a verdict."""

    def __init__(self, what: str):
        super().__init__(f"tool check failed: {what}")


SAMPLE = 2  # cells of every operator application recomputed by the reference


def reference_apply(cells: np.ndarray, hstart: np.ndarray, tstart: np.ndarray, tgt: np.ndarray,
                    kind: np.ndarray | None, k: int, C: int, plo: np.ndarray, phi: np.ndarray,
                    L: np.ndarray, U: np.ndarray, rel_lo: float, rel_hi: float,
                    absolute: float) -> tuple[list[float], list[float]]:
    """One application of the lower and upper interval operators to `cells`, written out from
    the definition (iteration.py): per hyperedge the min of L and max of U over its target run,
    the two end sums, then the outward rounding. With `kind` the cells are nodes j·C + c of a
    counter product (targets moved to their level). Plain Python floats: IEEE doubles, summed
    in the hyperedges' order like the kernels, so the results are equal to the bit."""
    out_lo, out_hi = [], []
    for v in (int(c) for c in cells):
        j, c = (v // C, v % C) if kind is not None else (0, v)
        h0, h1 = int(hstart[c]), int(hstart[c + 1])
        t0, t1 = int(tstart[h0]), int(tstart[h1])
        run_of = tstart[h0:h1 + 1] - t0
        targets = tgt[t0:t1].astype(np.int64)
        if kind is not None:  # a counter product: each hyperedge's targets at its level
            kh = kind[h0:h1]
            level = np.where(kh == 0, min(j + 1, k), np.where(kh == 1, j, 0))
            targets += np.repeat(level * C, np.diff(run_of))
        Lv, Uv, ts = L[targets].tolist(), U[targets].tolist(), run_of.tolist()
        alo = blo = ahi = bhi = 0.0
        some = False
        for i, (p, q) in enumerate(zip(plo[h0:h1].tolist(), phi[h0:h1].tolist())):
            mlo, mhi = min(Lv[ts[i]:ts[i + 1]]), max(Uv[ts[i]:ts[i + 1]])
            alo += p * mlo
            blo += q * mlo
            ahi += p * mhi
            bhi += q * mhi
            some = some or mhi != 0.0
        lo = math.nextafter(min(alo, blo) * (1.0 - rel_lo) - absolute, -math.inf)
        out_lo.append(lo if lo > 0.0 else 0.0)
        out_hi.append(math.nextafter(max(ahi, bhi) * (1.0 + rel_hi) + absolute, math.inf) if some else 0.0)
    return out_lo, out_hi


def check_application(lo: np.ndarray, hi: np.ndarray, what: str) -> None:
    """What any correct operator application satisfies, whatever its inputs (L ≤ U)."""
    if np.isnan(lo).any() or np.isnan(hi).any():
        raise ToolCheckFailed(f"{what}: an operator application returned NaN")
    if (lo < 0).any():
        raise ToolCheckFailed(f"{what}: a lower bound below 0 ({float(lo.min())!r})")
    bad = np.flatnonzero(lo > hi)
    if len(bad):
        i = int(bad[0])
        raise ToolCheckFailed(f"{what}: lower bound above upper bound ({float(lo[i])!r} > {float(hi[i])!r})")


def check_bounds(L: np.ndarray, U: np.ndarray, what: str, cap: float = math.inf) -> None:
    """Final bounds: no NaN, 0 ≤ L ≤ U ≤ cap (1 for probabilities, ∞ for expected values)."""
    if np.isnan(L).any() or np.isnan(U).any():
        raise ToolCheckFailed(f"{what}: a bound is NaN")
    if (L < 0).any() or (U > cap).any():
        raise ToolCheckFailed(f"{what}: bounds outside [0, {cap:g}] ([{float(L.min())!r}, {float(U.max())!r}])")
    bad = np.flatnonzero(L > U)
    if len(bad):
        i = int(bad[0])
        raise ToolCheckFailed(f"{what}: lower bound above upper bound at cell {i} ({float(L[i])!r} > {float(U[i])!r})")


def sample(n: int, step: int, size: int = SAMPLE) -> np.ndarray:
    """A fixed, rotating sample of `size` positions in 0..n−1 for the step-th application:
    deterministic, and over many applications it visits every position."""
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    stride = max(1, n // size)
    return np.unique((np.arange(min(size, n)) * stride + step * 7919) % n)


# ---------------------------------------------------------------------------------------------
# reachability, by certificate

def _per_cell_any(hstart: np.ndarray, tstart: np.ndarray, edge_flag: np.ndarray) -> np.ndarray:
    """For every cell, whether any of its edges has `edge_flag` set: hyperedges are sorted by
    source and their targets stored run after run, so a cell's edges are one contiguous
    range, summed by one `reduceat` (no per-edge source array)."""
    C = len(hstart) - 1
    e0, e1 = tstart[hstart[:-1]].astype(np.int64), tstart[hstart[1:]].astype(np.int64)
    out = np.zeros(C, dtype=bool)
    some = np.flatnonzero(e1 > e0)
    if len(some):
        # reduceat sums from each index to the next: a non-empty cell's range ends where the
        # next non-empty cell's begins (edges are contiguous, in cell order, and the last
        # cell's run ends the array), so each sum is exactly that cell's
        out[some] = np.add.reduceat(edge_flag, e0[some], dtype=np.int64) > 0
    return out


def _edge_kind(hstart, tstart, kind) -> np.ndarray:
    return np.repeat(kind, np.diff(tstart))


def check_forward(hstart, tstart, tgt, starts: np.ndarray, mask: np.ndarray, what: str,
                  kind: np.ndarray | None = None, k: int = 0) -> None:
    """`mask` holds `starts` and is closed under the edges (of the counter product with levels
    0..k when `kind` is given): every reachable cell is in it, so a property proved over it
    holds of every reachable belief."""
    if not mask[np.asarray(starts, dtype=np.int64)].all():
        raise ToolCheckFailed(f"{what}: a start cell is not in the reachable set")
    C = len(hstart) - 1
    if kind is None:
        levels = [(mask, mask[tgt])]
    else:
        ek = _edge_kind(hstart, tstart, kind)
        levels = []
        for j in range(k + 1):
            lv = np.where(ek == 0, min(j + 1, k), np.where(ek == 1, j, 0)).astype(np.int64)
            levels.append((mask[j * C:(j + 1) * C], mask[lv * C + tgt]))
    for j, (here, target_in) in enumerate(levels):
        escapes = _per_cell_any(hstart, tstart, ~target_in) & here
        if escapes.any():
            c = int(np.flatnonzero(escapes)[0])
            raise ToolCheckFailed(f"{what}: the reachable set is not closed (an edge of cell {c}, level {j}, "
                                  "leaves it)")


def check_backward(hstart, tstart, tgt, targets: np.ndarray, mask: np.ndarray, what: str) -> None:
    """`mask` ("can reach a target") holds the targets and every cell with an edge into it: no
    cell that can reach a target is missing (an upper bound of 0 rests on this)."""
    if not mask[targets].all():
        raise ToolCheckFailed(f"{what}: a target is not in the can-reach set")
    missing = _per_cell_any(hstart, tstart, mask[tgt]) & ~mask
    if missing.any():
        raise ToolCheckFailed(f"{what}: cell {int(np.flatnonzero(missing)[0])} reaches the set but is "
                              "not in it")


def check_runs_meet(h: np.ndarray, tstart, tgt, R: np.ndarray, hit: np.ndarray, what: str) -> None:
    """"Does the run of hyperedge h meet R" recomputed for a sample of the hyperedges."""
    pos = sample(len(h), len(h), size=64)
    for i in pos:
        hh = int(h[i])
        want = bool(R[tgt[int(tstart[hh]):int(tstart[hh + 1])]].any())
        if bool(hit[i]) != want:
            raise ToolCheckFailed(f"{what}: hyperedge {hh} meets the set: kernel {bool(hit[i])}, recomputed {want}")


def check_levels(groups: list, cells: np.ndarray, what: str) -> None:
    """The sweep order's groups are the given cells, each exactly once."""
    got = np.sort(np.concatenate(groups)) if groups else np.zeros(0, dtype=np.int64)
    if not np.array_equal(got, np.sort(cells)):
        raise ToolCheckFailed(f"{what}: the sweep order does not cover each cell exactly once")
