"""Lean imports: discretisation with scipy.special gives scipy.stats' numbers to the bit (so no
model fingerprint moves), and loading a mission or a continuous test network imports neither
scipy.stats nor pgmpy."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from lifedet import distributions as D

# every Beta / Gaussian of the shipped missions, the interpolated ones' end points, and more
BETAS = [(0.25, 0.25), (0.5, 0.5), (1, 1.5), (1, 10), (1, 1), (1.05, 1), (1.2, 1), (2, 13), (2, 1),
         (2, 4), (3, 1), (3, 3), (1.022, 1), (1.011, 1), (3, 10), (3, 6.5), (0.5, 3), (3, 0.9),
         (7.3, 2.1), (40, 60)]
GAUSSIANS = [(10.0, 9.0), (9.0, 7.0), (10.0, 3.0), (11.0, 7.0), (10.5, 5.0), (-0.2, 0.1), (0.0, 1e-3)]
CARDS = [2, 5, 10, 14, 20, 23, 50]


def same_bits(got, want) -> None:
    got, want = np.asarray(got), np.asarray(want)
    assert got.dtype == want.dtype and got.shape == want.shape
    assert np.array_equal(got, want, equal_nan=True), np.max(np.abs(got - want))


@pytest.mark.parametrize("a,b", BETAS)
def test_beta_pdf_and_cdf_are_scipy_stats_to_the_bit(a, b):
    for n in CARDS:
        x = np.linspace(0.0, 1.0, n)
        with np.errstate(divide="ignore", over="ignore"):
            same_bits(D.beta_pdf(x, a, b), stats.beta.pdf(x, a, b))
        same_bits(D.beta_cdf(x, a, b), stats.beta.cdf(x, a, b))
    outside = np.array([-0.5, -1e-300, 1 + 1e-15, 2.0])
    same_bits(D.beta_pdf(outside, a, b), stats.beta.pdf(outside, a, b))
    same_bits(D.beta_cdf(outside, a, b), stats.beta.cdf(outside, a, b))


@pytest.mark.parametrize("mu,sd", GAUSSIANS)
def test_normal_pdf_and_cdf_are_scipy_stats_to_the_bit(mu, sd):
    for n in CARDS:
        x = np.linspace(-1.0, 22.0, n)
        same_bits(D.norm_pdf(x, mu, sd), stats.norm.pdf(x, mu, sd))
        same_bits(D.norm_cdf(x, mu, sd), stats.norm.cdf(x, mu, sd))


def _old_discretise(dist, domain, card, mode):
    """The scipy.stats implementation this module replaced (reference)."""
    fam, prm = dist.family, dist.params
    if fam == "beta":
        a, b = prm
        if mode == "point":
            with np.errstate(divide="ignore"):
                w = stats.beta.pdf(np.linspace(0.0, 1.0, card), a, b)
        else:
            w = np.diff(stats.beta.cdf(np.linspace(0.0, 1.0, card + 1), a, b))
    else:
        mu, sd = prm
        lo, hi = domain.lo, domain.hi
        if mode == "point":
            w = stats.norm.pdf(lo + (np.arange(card) + 0.5) * (hi - lo) / card, mu, sd)
        else:
            w = np.diff(stats.norm.cdf(np.linspace(lo, hi, card + 1), mu, sd))
    if not w.sum() > 0:
        return None  # the loader's error: no mass on the node's bins
    return w / w.sum()


def _check(d, dom, card, mode) -> None:
    want = _old_discretise(d, dom, card, mode)
    if want is None:
        with pytest.raises(ValueError, match="no mass"):
            D.discretise(d, dom, card, mode)
    else:
        same_bits(D.discretise(d, dom, card, mode), want)


def _old_binned(d, domain, card):
    if d.family == "beta":
        edges = stats.beta.cdf(np.linspace(0.0, 1.0, card + 1), *d.params)
    else:
        inner = stats.norm.cdf(np.linspace(domain.lo, domain.hi, card + 1)[1:-1], *d.params)
        edges = np.concatenate(([0.0], inner, [1.0]))
    edges[0], edges[-1] = 0.0, 1.0
    return np.diff(edges)


@pytest.mark.parametrize("mode", ["point", "bin"])
def test_discretise_and_binned_are_unchanged_to_the_bit(mode):
    dom = D.Domain(0.0, 22.0, 23)
    for card in CARDS:
        for a, b in BETAS:
            d = D.Dist("beta", (a, b), "t")
            if mode == "point" and min(a, b) < 1:
                continue  # rejected (infinite density), tested in test_bayesnet
            _check(d, dom, card, mode)
            same_bits(D.binned(d, dom, card), _old_binned(d, dom, card))
        for mu, sd in GAUSSIANS:
            d = D.Dist("gaussian", (mu, sd), "t")
            _check(d, dom, card, mode)
            same_bits(D.binned(d, dom, card), _old_binned(d, dom, card))


def test_loading_missions_and_test_networks_imports_neither_scipy_stats_nor_pgmpy():
    code = ("import sys\n"
            "from lifedet import mission as M, testnet\n"
            "for name in M.shipped_missions():\n"
            "    m = M.load(name)\n"
            "    if m.kind == 'bayesnet':\n"
            "        testnet.network_sampler(m, continuous=True)\n"
            "print(sorted(m for m in sys.modules if m.startswith(('pgmpy', 'scipy.stats'))))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
