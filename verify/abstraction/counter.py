"""The product of the abstraction with a counter of informative outcomes since the sample
started (the evidence property's closed loop): node j·C + c, nothing stored of its own."""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from verify.abstraction import checks
from verify.abstraction.graph import IDX, Abstraction, EdgeKind, _cell_graph, _ranges
from verify.abstraction.reach import _native_reach


@dataclass(frozen=True)
class CounterProduct:
    """The abstraction × a counter j = 0..k of informative outcomes since the sample started
    (saturating at k): node j·C + c. An OUTCOME edge counts up, a SILENT one keeps the count,
    accumulation and declarations (new samples) reset it to 0. Same interface as
    `Abstraction` for the interval iteration (`src`, `p_lo`, `p_hi`, `tstart`, `tgt`, …).

    Node j·C + c has the hyperedges of c, in c's order, with targets moved to the level
    `level_of(kind, j)`. Nothing is stored for it: the compiled kernel and `reach` read the
    base abstraction's arrays; the flat arrays (k + 1 copies of the base's, the largest a run
    would hold) are built only if a numpy path asks for them."""

    base: Abstraction
    k: int

    @property
    def n_cells(self) -> int:
        return (self.k + 1) * self.base.n_cells

    @property
    def p_rel(self) -> float:
        return self.base.p_rel

    def level_of(self, kind: np.ndarray, j) -> np.ndarray:
        """The counter level after a hyperedge of `kind` taken at level j."""
        return np.where(kind == EdgeKind.OUTCOME, np.minimum(np.asarray(j) + 1, self.k),
                        np.where(kind == EdgeKind.SILENT, j, 0))

    def reach(self, starts: np.ndarray) -> np.ndarray:
        """Product nodes reachable from `starts` (the same mask as `reach_forward` on the flat
        arrays), over the base abstraction's arrays: the compiled search where available,
        else one breadth-first layer at a time."""
        mask = _native_reach(self.base, starts, self.n_cells, self.k, True)
        if mask is None:
            mask = self._reach_numpy(starts)
        b = self.base
        checks.check_forward(b.hstart, b.tstart, b.tgt, starts, mask, "counter-product reachability", b.kind, self.k)
        return mask

    def _reach_numpy(self, starts: np.ndarray) -> np.ndarray:
        ab, C = self.base, self.base.n_cells
        mask = np.zeros(self.n_cells, dtype=bool)
        frontier = np.unique(np.asarray(starts, dtype=np.int64))
        mask[frontier] = True
        while len(frontier):
            j, c = np.divmod(frontier, C)
            n_h = ab.hstart[c + 1] - ab.hstart[c]
            h = _ranges(ab.hstart[c], ab.hstart[c + 1] - 1)
            jn = self.level_of(ab.kind[h], np.repeat(j, n_h))
            n_e = ab.tstart[h + 1] - ab.tstart[h]
            t = ab.tgt[_ranges(ab.tstart[h], ab.tstart[h + 1] - 1)] + np.repeat(jn, n_e) * C
            t = np.unique(t[~mask[t]])
            mask[t] = True
            frontier = t
        return mask

    # the flat arrays, for the numpy paths only

    @cached_property
    def _flat(self) -> dict[str, np.ndarray]:
        ab, k = self.base, self.k
        C, H, E = ab.n_cells, ab.n_hyperedges, ab.n_edges
        if not H:
            return {"src": ab.src, "p_lo": ab.p_lo, "p_hi": ab.p_hi, "tstart": ab.tstart, "tgt": ab.tgt}
        src = np.empty((k + 1) * H, dtype=np.int64)
        tstart = np.empty((k + 1) * H + 1, dtype=IDX)
        tgt = np.empty((k + 1) * E, dtype=np.int64)
        for j in range(k + 1):  # level j's copy written in place
            hs, es = slice(j * H, (j + 1) * H), slice(j * E, (j + 1) * E)
            np.add(ab.src, j * C, out=src[hs])
            np.add(ab.tstart[:-1], j * E, out=tstart[hs])
            tgt[es] = ab.tgt
            tgt[es] += np.repeat(self.level_of(ab.kind, j) * C, np.diff(ab.tstart))
        tstart[-1] = (k + 1) * E
        return {"src": src, "p_lo": np.tile(ab.p_lo, k + 1), "p_hi": np.tile(ab.p_hi, k + 1),
                "tstart": tstart, "tgt": tgt}

    @property
    def src(self) -> np.ndarray:
        return self._flat["src"]

    @property
    def p_lo(self) -> np.ndarray:
        return self._flat["p_lo"]

    @property
    def p_hi(self) -> np.ndarray:
        return self._flat["p_hi"]

    @property
    def tstart(self) -> np.ndarray:
        return self._flat["tstart"]

    @property
    def tgt(self) -> np.ndarray:
        return self._flat["tgt"]

    @cached_property
    def adjacency(self) -> sp.csr_matrix:
        return _cell_graph(self.n_cells, self.hstart, self.tstart, self.tgt)

    @cached_property
    def hstart(self) -> np.ndarray:
        """Hyperedges of node v: hstart[v]:hstart[v+1] (`src` is sorted: level after level)."""
        return np.searchsorted(self.src, np.arange(self.n_cells + 1), side="left")

    def lift(self, mask: np.ndarray, levels: range | None = None) -> np.ndarray:
        """A cell mask copied to the counter levels `levels` (default all), False elsewhere."""
        out = np.zeros(self.n_cells, dtype=bool)
        C = self.base.n_cells
        for j in (range(self.k + 1) if levels is None else levels):
            out[j * C:(j + 1) * C] = mask
        return out


def counter_product(ab: Abstraction, k: int) -> CounterProduct:
    if (k + 1) * max(ab.n_cells, ab.n_edges) >= 2 ** 31:
        raise ValueError(f"a counter product of {(k + 1) * ab.n_cells} nodes: more than 32-bit indices hold")
    return CounterProduct(base=ab, k=k)
