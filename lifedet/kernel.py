"""The accumulation kernel P(x' | x, accumulate) in memory linear in the capacity (docs/model.md §6).

Every row of the truncated-normal kernel is the same vector of base weights
w[d] = exp(−½((d − μ)/σ)²) on the support |d − μ| ≤ support_sd·σ, cut at the free volume V − x
and renormalised; a row whose free volume lies below the support fills the chamber (d = V − x
with probability 1). `AccumulationKernel` stores the weights (O(support)) and one normaliser per
row (O(V)) — never the (V+1)² matrix — and gives the operations the solvers, the simulator and
the verifier need: `row(x)` (positive entries only), `dot(x, v)`, `matvec(v)` (E[v(x') | x] for
every x, a correlation over the band), `sample(x, u)` (inverse CDF within each row), `edges(xs)`
(every positive entry of several rows), and `dense()` for small models and tests. The
deterministic kernel (x' = min(x + step, V)) is the same object with one base weight at
d = step: a free volume below the step fills the chamber, which is exactly "clipped at V".

Two size limits keep the numbers of the models the dense matrix served:

* at most `EXACT_LEVELS` volume levels, each entry is computed with the dense construction's
  arithmetic to the bit (the normaliser of row x is numpy's sum over that row's V − x + 1
  weights, zeros included, and a row cut below the mode is scaled by its own largest weight),
  so the model fingerprint, which hashes the dense matrix there, is unchanged. This costs
  O(V²) additions at build time (2 M at 2048 levels, milliseconds). Beyond, normalisers are
  prefix sums of the base weights (extended precision), O(V);
* at most `DENSE_PRODUCT_LEVELS` levels (the shipped missions have 101), products go through
  the dense matrix (at most 512 KiB, built once), i.e. the same BLAS calls as before, so the
  solvers' numbers are bit-identical; beyond, `dot` is a dot product over the row's band and
  `matvec` a correlation of the base weights with v (zero beyond V, which is the truncation)
  divided by the row normalisers: O(V × support) time (the support grows with μ and σ, so at a
  fixed rate this is O(V²): 5 ms at 10,001 levels), O(V) memory. Results agree with the dense
  products to rounding (~1e-16 relative), not to the bit.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

DEFAULT_SUPPORT_SD = 12.0
EXACT_LEVELS = 2048
DENSE_PRODUCT_LEVELS = 256
_CHUNK = 1 << 20  # matrix entries per block when sampling or expanding many rows


@dataclass(frozen=True, eq=False)
class AccumulationKernel:
    """P(x' | x, accumulate) for x = 0..capacity: row x puts base[k] / norm[x] on
    x' = x + lo + k for k < length(x), where length(x) = min(len(base), capacity − x − lo + 1);
    a row of length ≤ 0 fills the chamber (x' = capacity). With `exact`, a row cut below the
    mode uses its own scale exp(logw[k] − logw[length − 1]) (the dense construction's)."""

    kind: str  # 'truncated_normal' | 'deterministic'
    capacity: int  # V
    mean: float  # μ, volume units
    sd: float  # σ, volume units (0 for the deterministic kernel)
    support_sd: float
    lo: int  # smallest increment of the support (the deterministic step)
    logw: np.ndarray = field(repr=False)  # (W,) −½((d − μ)/σ)² for d = lo..lo+W−1
    base: np.ndarray = field(repr=False)  # (W,) exp(logw − max logw)
    norm: np.ndarray = field(repr=False)  # (V+1,) row normaliser; 0 where the row fills
    exact: bool  # entries computed with the dense construction's arithmetic (≤ EXACT_LEVELS)

    def __eq__(self, other: object) -> bool:
        """Equal parameters and equal arrays, element by element (value semantics)."""
        if not isinstance(other, AccumulationKernel):
            return NotImplemented
        arrays = ("logw", "base", "norm")
        return all(getattr(self, f) == getattr(other, f)
                   for f in ("kind", "capacity", "mean", "sd", "support_sd", "lo", "exact")) and \
            all(np.array_equal(getattr(self, f), getattr(other, f)) for f in arrays)

    __hash__ = None  # mutable arrays inside (the Model is not hashable either)

    # -- shape -----------------------------------------------------------------------------

    @property
    def n_volumes(self) -> int:
        return self.capacity + 1

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_volumes, self.n_volumes)

    @property
    def width(self) -> int:
        """Number of base weights (the band's width)."""
        return len(self.base)

    @property
    def nbytes(self) -> int:
        return int(self.logw.nbytes + self.base.nbytes + self.norm.nbytes)

    @cached_property
    def mode(self) -> int:
        """Index (into `base`) of the largest weight."""
        return int(np.argmax(self.logw)) if self.width else 0

    def lengths(self, x) -> np.ndarray:
        """Number of positive entries of row x (≤ 0: the row fills the chamber)."""
        return np.minimum(self.width, self.capacity - self.lo + 1 - np.asarray(x, dtype=np.int64))

    def _own_scale(self, L) -> np.ndarray:
        """True where a row of length L is scaled by its own largest weight (cut below the mode)."""
        L = np.asarray(L)
        return (L >= 1) & (L - 1 < self.mode) & self.exact

    # -- rows ------------------------------------------------------------------------------

    def _weights(self, L: int) -> np.ndarray:
        if self.exact and L - 1 < self.mode:
            return np.exp(self.logw[:L] - self.logw[L - 1])
        return self.base[:L]

    def row(self, x: int) -> tuple[np.ndarray, np.ndarray]:
        """(next volumes, probabilities) of row x, positive entries only, volumes increasing."""
        x = int(x)
        L = int(self.lengths(x))
        if L <= 0:
            return np.array([self.capacity], dtype=np.int64), np.ones(1)
        start = x + self.lo
        return np.arange(start, start + L, dtype=np.int64), self._weights(L) / self.norm[x]

    def probability(self, x: int, xp: int) -> float:
        """P(x' = xp | x)."""
        nxt, p = self.row(x)
        i = int(xp) - int(nxt[0])
        return float(p[i]) if 0 <= i < len(p) else 0.0

    def most_likely(self, x: int) -> int:
        """The most probable next volume from x (the lowest on a tie)."""
        nxt, p = self.row(x)
        return int(nxt[int(np.argmax(p))])

    def cdf(self, x: int) -> tuple[np.ndarray, np.ndarray]:
        """(next volumes, cumulative probabilities) of row x, the last set to exactly 1.0
        (`lifedet.testnet.cdf_rows` on the dense row, restricted to its positive entries)."""
        nxt, p = self.row(x)
        c = np.cumsum(p)
        c[-1] = 1.0
        return nxt, c

    def dense(self) -> np.ndarray:
        """The (V+1, V+1) matrix (small models and tests: V² memory)."""
        X = self.n_volumes
        K = np.zeros((X, X))
        for x in range(X):
            nxt, p = self.row(x)
            K[x, nxt] = p
        return K

    @cached_property
    def _dense_products(self) -> np.ndarray | None:
        return self.dense() if self.n_volumes <= DENSE_PRODUCT_LEVELS else None

    # -- products --------------------------------------------------------------------------

    def dot(self, x: int, v: np.ndarray) -> float:
        """E[v(x') | x] for one row: Σ_x' P(x' | x) v[x']."""
        D = self._dense_products
        if D is not None:
            return float(D[x] @ v)
        nxt, p = self.row(x)
        return float(p @ v[nxt[0]: nxt[-1] + 1])

    def matvec(self, v: np.ndarray) -> np.ndarray:
        """E[v(x') | x] for every x, shape (V+1,)."""
        v = np.asarray(v, dtype=float)
        if v.shape != (self.n_volumes,):
            raise ValueError(f"expected a vector of {self.n_volumes} values, got shape {v.shape}")
        D = self._dense_products
        if D is not None:
            return D @ v
        X, V, W, lo = self.n_volumes, self.capacity, self.width, self.lo
        x = np.arange(X)
        L = self.lengths(x)
        out = np.full(X, v[V])  # rows that fill the chamber
        ok = L >= 1
        if W and ok.any():
            vpad = np.zeros(X + W - 1)
            vpad[: X - lo] = v[lo:]  # v beyond V is 0: the truncation at V − x
            corr = np.correlate(vpad, self.base, mode="valid")
            out[ok] = corr[ok] / self.norm[ok]
            for xs in np.flatnonzero(self._own_scale(L)):
                out[xs] = self.dot(int(xs), v)
        return out

    # -- sampling --------------------------------------------------------------------------

    def sample(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x' for every (x, u), u in [0, 1): the inverse CDF of row x, i.e.
        x' = #{columns j : cdf[x, j] ≤ u} for the dense cumulative row with its tail from the
        last positive entry set to 1.0 — the same number, computed on the band only."""
        x = np.asarray(x, dtype=np.int64)
        u = np.asarray(u, dtype=float)
        out = np.full(x.shape, self.capacity, dtype=np.int64)
        L = self.lengths(x)
        own = self._own_scale(L)
        for xs in np.unique(x[own]):
            sel = np.flatnonzero(x == xs)
            nxt, c = self.cdf(int(xs))
            out[sel] = nxt[0] + (u[sel, None] >= c[None, :]).sum(axis=1)
        idx = np.flatnonzero((L >= 1) & ~own)
        # rows with the whole support share one cumulative row per normaliser (one value for
        # every such row beyond EXACT_LEVELS, a few within): a binary search per draw. It counts
        # the same entries: the cumulative sums never decrease before the last, which is 1 > u
        whole = idx[L[idx] == self.width]
        if len(whole):
            nv = self.norm[x[whole]]
            for val in np.unique(nv):
                sel = whole[nv == val]
                out[sel] = x[sel] + self.lo + np.searchsorted(self._whole_cdf(float(val)), u[sel], side="right")
            idx = idx[L[idx] < self.width]
        step = max(1, _CHUNK // max(self.width, 1))
        for s in range(0, len(idx), step):
            i = idx[s: s + step]
            Li = L[i]
            n = int(Li.max())
            c = np.cumsum(self.base[None, :n] / self.norm[x[i]][:, None], axis=1)
            c[np.arange(n)[None, :] >= (Li - 1)[:, None]] = 1.0
            out[i] = x[i] + self.lo + (u[i, None] >= c).sum(axis=1)
        return out

    @cached_property
    def _whole_cdfs(self) -> dict[float, np.ndarray]:
        return {}

    def _whole_cdf(self, norm: float) -> np.ndarray:
        """Cumulative probabilities of a row with the whole support and normaliser `norm`."""
        c = self._whole_cdfs.get(norm)
        if c is None:
            c = np.cumsum(self.base / norm)
            c[-1] = 1.0
            if len(self._whole_cdfs) < 64:
                self._whole_cdfs[norm] = c
        return c

    def sample_one(self, x: int, u: float) -> int:
        """`sample` for one draw, by binary search in the row's cumulative probabilities."""
        nxt, c = self.cdf(x)
        return int(nxt[0] + np.searchsorted(c, u, side="right"))

    # -- many rows at once -----------------------------------------------------------------

    def edges(self, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every positive entry of the rows xs, row by row, next volumes increasing (the order of
        `np.nonzero(dense[xs] > 0)`): (index into xs, next volume, probability)."""
        xs = np.asarray(xs, dtype=np.int64)
        L = self.lengths(xs)
        n = np.maximum(L, 1)
        i = np.repeat(np.arange(len(xs)), n)
        k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        fill = (L <= 0)[i]
        nxt = np.where(fill, self.capacity, xs[i] + self.lo + k)
        with np.errstate(divide="ignore", invalid="ignore"):
            p = np.where(fill, 1.0, self.base[np.minimum(k, max(self.width - 1, 0))] / self.norm[xs[i]]
                         if self.width else 1.0)
        start = np.cumsum(n) - n
        rows: dict[int, np.ndarray] = {}
        for j in np.flatnonzero(self._own_scale(L)):  # rows cut below the mode: their own scale
            xj = int(xs[j])
            if xj not in rows:
                rows[xj] = self.row(xj)[1]
            p[start[j]: start[j] + n[j]] = rows[xj]
        return i, nxt.astype(np.int64), p


# ---------------------------------------------------------------------------------------------
# construction


def deterministic_kernel(capacity: int, step: int) -> AccumulationKernel:
    """x' = min(x + step, V): one base weight at d = step."""
    V, step = int(capacity), int(step)
    if step < 0:
        raise ValueError(f"the deterministic step must be non-negative, got {step}")
    X = V + 1
    lo = min(step, V + 1)
    norm = np.where(np.arange(X) + step <= V, 1.0, 0.0)
    return AccumulationKernel(kind="deterministic", capacity=V, mean=float(step), sd=0.0,
                              support_sd=0.0, lo=lo, logw=np.zeros(1), base=np.ones(1), norm=norm,
                              exact=X <= EXACT_LEVELS)


def accumulation_kernel(V: int, rate: float, sd_fraction: float, kernel: str,
                        support_sd: float = DEFAULT_SUPPORT_SD) -> AccumulationKernel:
    """P(x' | x, accumulate) for x = 0..V.

    `truncated_normal`: integer increments d with |d − μ| ≤ support_sd·σ and 0 ≤ d ≤ V − x,
    P(d) ∝ N(d; μ, σ²) renormalised over that set (overflowing increments are removed, not
    clipped onto the capacity), μ = rate·V, σ = sd_fraction·μ. When the set is empty (the free
    volume lies below μ − support_sd·σ) the chamber fills: d = V − x with probability 1.
    The support is explicit so that which volumes are reachable is a property of the model,
    not of where floats underflow: at 12 σ the weights kept are ≥ 5e-32 of the mode's (far
    from subnormal) and the mass dropped is below 1e-32 (docs/model.md §6).
    `deterministic`: x' = min(x + round(μ), V).
    """
    V = int(V)
    X = V + 1
    mu = rate * V
    if kernel == "deterministic":
        return deterministic_kernel(V, int(round(mu)))
    sigma = sd_fraction * mu
    d = np.arange(X)
    z = (d - mu) / sigma
    inside = np.flatnonzero(np.abs(z) <= support_sd)  # contiguous: |z| is monotone either side of μ
    exact = X <= EXACT_LEVELS
    if len(inside) == 0:  # no integer increment in the support: every row fills the chamber
        return AccumulationKernel(kind=kernel, capacity=V, mean=mu, sd=sigma, support_sd=support_sd,
                                  lo=0, logw=np.zeros(0), base=np.zeros(0), norm=np.zeros(X),
                                  exact=exact)
    lo, hi = int(inside[0]), int(inside[-1])
    logw = -0.5 * z[lo: hi + 1] ** 2
    del d, z
    mode = int(np.argmax(logw))
    base = np.exp(logw - logw[mode])
    W = len(base)
    L = np.minimum(W, V - lo + 1 - np.arange(X))
    norm = np.zeros(X)
    if exact:
        # numpy's (pairwise) sum over the dense row, zeros included: the old construction's bits
        full = np.zeros(X)
        full[lo: lo + W] = base
        for x in range(X):
            n, Lx = X - x, int(L[x])
            if Lx <= 0:
                continue
            if Lx - 1 < mode:
                w = np.zeros(n)
                w[lo: lo + Lx] = np.exp(logw[:Lx] - logw[Lx - 1])
                norm[x] = w.sum()
            else:
                norm[x] = full[:n].sum()
    else:
        prefix = np.cumsum(base.astype(np.longdouble)).astype(float)
        ok = L >= 1
        norm[ok] = prefix[L[ok] - 1]
    return AccumulationKernel(kind=kernel, capacity=V, mean=mu, sd=sigma, support_sd=support_sd,
                              lo=lo, logw=logw, base=base, norm=norm, exact=exact)
