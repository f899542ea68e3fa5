"""Distributions over a node's bins: the families of mission files and how they become vectors.

A mission writes each CPD row as a distribution spec (`Dist`): explicit `probs`, unnormalised
`weights`, or a continuous `beta` / `gaussian` that is discretised onto the node's bins. This
module owns the arithmetic of those specs and nothing else (it imports nothing of lifedet), so
the mission loader, the CPD plots and the continuous test network share one definition.

Discretisation (mission key `choices.discretisation`, docs/model.md §4.2):

* `point` — the authors' code: a Beta is evaluated at `bins` equally spaced points of [0, 1],
  both ends included; a Gaussian at the bin centres of [lo, hi]; then normalised. A Beta with a
  shape parameter below 1 has infinite density at an end point, which the authors' V_B network
  turned into NaN; here it is an error.
* `bin` — the paper's text ("histogram binning"): the density is integrated over `bins` equal
  intervals of [0, 1] (Beta) or [lo, hi] (Gaussian) and renormalised.

The continuous test network instead *draws* a value from the continuous density and bins it
into equal-width bins (`binned`): the authors' `observation_simulate` (docs/model.md §9.4).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lifedet.vocab import Discretisation

FAMILIES = ("probs", "weights", "beta", "gaussian")
DISCRETISATIONS = tuple(Discretisation)


@dataclass(frozen=True)
class Dist:
    """One distribution over a child's bins, as written in the file (before discretisation)."""

    family: str  # one of FAMILIES
    params: tuple[float, ...]
    key: str  # dotted key path, for error messages


@dataclass(frozen=True)
class Domain:
    """Numeric bins of a node: `bins` values between `lo` and `hi` (the node's physical units)."""

    lo: float
    hi: float
    bins: int


def discretise(dist: Dist, domain: Domain | None, card: int, mode: str) -> np.ndarray:
    """Probability vector over `card` bins for one distribution spec (ValueError if undefined)."""
    fam, prm = dist.family, dist.params
    if fam == "probs":
        return np.asarray(prm, dtype=float)
    if fam == "weights":
        w = np.asarray(prm, dtype=float)
        return w / w.sum()
    if fam == "beta":
        a, b = prm
        if mode == "point":
            x = np.linspace(0.0, 1.0, card)
            with np.errstate(divide="ignore", over="ignore"):
                w = beta_pdf(x, a, b)
            if not np.all(np.isfinite(w)):
                raise ValueError(
                    f"Beta({a:g}, {b:g}) has infinite density at an end point, so point "
                    "discretisation is undefined (NaN after normalising, as in the authors' V_B "
                    "network); expected both parameters >= 1, or choices.discretisation = 'bin'")
        else:
            w = np.diff(beta_cdf(np.linspace(0.0, 1.0, card + 1), a, b))
    elif fam == "gaussian":
        if domain is None:
            raise ValueError("a gaussian needs a numeric domain")
        mu, sd = prm
        lo, hi = domain.lo, domain.hi
        if mode == "point":
            x = lo + (np.arange(card) + 0.5) * (hi - lo) / card
            w = norm_pdf(x, mu, sd)
        else:
            w = np.diff(norm_cdf(np.linspace(lo, hi, card + 1), mu, sd))
    else:  # pragma: no cover - the loader admits only the families above
        raise ValueError(f"unknown family {fam}")
    s = w.sum()
    if not s > 0:
        raise ValueError(f"{fam}{tuple(prm)} puts no mass on the node's bins")
    return w / s


# Densities and distribution functions with `scipy.special` only: importing `scipy.stats` costs
# about a second, and `scipy.special` is loaded anyway (lifedet.belief) by every command that
# updates a belief (a warm `lifedet model` reads the arrays from the CPD memo,
# lifedet.cpdcache, and imports no scipy at all). Each computes what
# scipy.stats computes for these arguments, operation for operation, so the numbers (and every
# model fingerprint) are the same to the bit (tests/lifedet/test_lean_imports.py).


def beta_pdf(x: np.ndarray, a: float, b: float) -> np.ndarray:
    """Beta(a, b) density on [0, 1] (x outside has density 0), as `scipy.stats.beta.pdf`: the
    Boost routine that scipy.stats itself calls, which recent SciPy keeps in scipy.special. (A
    formula such as exp((a−1)·log x + (b−1)·log(1−x) − log B(a, b)) differs in the last bits,
    which is enough to move 12-digit model fingerprints; a SciPy without the ufunc in
    scipy.special therefore gets scipy.stats itself, slower to import but the same numbers.)"""
    from scipy import special

    x = np.asarray(x, dtype=float)
    inside = (x >= 0.0) & (x <= 1.0)
    boost = getattr(getattr(special, "_ufuncs", None), "_beta_pdf", None)
    if boost is None:  # pragma: no cover - a SciPy that keeps it elsewhere (before 1.14 it was in scipy.stats)
        from scipy import stats

        return stats.beta.pdf(x, a, b)
    return np.where(inside, boost(np.where(inside, x, 0.5), a, b), 0.0)


def beta_cdf(x: np.ndarray, a: float, b: float) -> np.ndarray:
    """Beta(a, b) distribution function, as `scipy.stats.beta.cdf`: the regularised incomplete
    beta function inside (0, 1), exactly 0 at and below 0, exactly 1 at and above 1."""
    from scipy import special

    x = np.asarray(x, dtype=float)
    out = special.betainc(a, b, np.clip(x, 0.0, 1.0))
    return np.where(x <= 0.0, 0.0, np.where(x >= 1.0, 1.0, out))


def norm_pdf(x: np.ndarray, mu: float, sd: float) -> np.ndarray:
    """Normal(mu, sd²) density, as `scipy.stats.norm.pdf(x, mu, sd)` computes it."""
    z = (np.asarray(x, dtype=float) - mu) / sd
    return np.exp(-z ** 2 / 2.0) / _SQRT_2PI / sd


def norm_cdf(x: np.ndarray, mu: float, sd: float) -> np.ndarray:
    """Normal(mu, sd²) distribution function, as `scipy.stats.norm.cdf(x, mu, sd)`: ndtr of
    the standardised value."""
    from scipy import special

    return special.ndtr((np.asarray(x, dtype=float) - mu) / sd)


_SQRT_2PI = np.sqrt(2 * np.pi)


def product_of_experts(factors: list[tuple[np.ndarray, ...]], card: int) -> np.ndarray:
    """P(child=k | p1=a, p2=b, ...) ∝ f_a(k)·g_b(k)·...: the authors' JointCategorical, with the
    parents in their intended order (the first parent's component indexed by the first parent).
    Unnormalised; shape (*parent cardinalities, card)."""
    out = np.ones((card,))
    for comps in factors:
        stack = np.stack(comps)  # (n_parent_values, card)
        out = out[..., None, :] * stack
    return out


def flatten(given: Any, depth: int) -> list[Dist]:
    """Nested per-parent-value specs (one nesting level per parent) in C order."""
    if depth == 1:
        return list(given)
    return [d for g in given for d in flatten(g, depth - 1)]


def continuous_product(ds: list[Dist]) -> Dist | None:
    """The continuous density proportional to the product of the specs, or None if there is
    none: for Betas a = Σa − (m−1), b = Σb − (m−1); for Gaussians the precision-weighted one."""
    fams = {d.family for d in ds}
    if fams == {"beta"}:
        m = len(ds)
        a = sum(d.params[0] for d in ds) - (m - 1)
        b = sum(d.params[1] for d in ds) - (m - 1)
        return Dist("beta", (a, b), ds[0].key) if a > 0 and b > 0 else None
    if fams == {"gaussian"}:
        prec = sum(1.0 / d.params[1] ** 2 for d in ds)
        mu = sum(d.params[0] / d.params[1] ** 2 for d in ds) / prec
        return Dist("gaussian", (mu, 1.0 / math.sqrt(prec)), ds[0].key)
    return None


def binned(d: Dist, domain: Domain | None, card: int) -> np.ndarray:
    """P(bin k) of one continuous draw binned as bin = clamp(⌊(x − lo)/(hi − lo)·card⌋, 0, card−1):
    a Beta lives on [0, 1] (the authors' rule); a Gaussian's tails fall into the end bins.
    `probs` / `weights` specs have no continuous origin and are returned as they are."""
    if d.family == "probs":
        return np.asarray(d.params, dtype=float)
    if d.family == "weights":
        w = np.asarray(d.params, dtype=float)
        return w / w.sum()
    if d.family == "beta":
        edges = beta_cdf(np.linspace(0.0, 1.0, card + 1), *d.params)
    else:
        if domain is None:
            raise ValueError("a gaussian needs a numeric domain")
        inner = norm_cdf(np.linspace(domain.lo, domain.hi, card + 1)[1:-1], *d.params)
        edges = np.concatenate(([0.0], inner, [1.0]))
    edges[0], edges[-1] = 0.0, 1.0
    return np.diff(edges)
