"""The compiled interval kernel is a speed-up only: it must give what the numpy path gives
(same outward rounding) on random hypergraphs and on the default policy's abstraction."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from verify.abstraction import iteration as IV
from verify.abstraction import native
from verify.abstraction.graph import _ranges
from verify.subject import Scope, Subject

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="no C compiler: the numpy path runs (nothing to compare)")


class _G:
    """A random hypergraph with the Abstraction interface the iteration uses."""

    def __init__(self, rng, C=200, H=900):
        self.n_cells = C
        self.src = np.sort(rng.integers(0, C, H))
        first = rng.integers(0, C - 5, H)
        length = rng.integers(1, 6, H)
        self.tstart = np.concatenate([[0], np.cumsum(length)])
        self.tgt = _ranges(first, first + length - 1)
        self.p_lo = rng.random(H) * 10.0 ** rng.integers(-40, 0, H)
        self.p_hi = rng.random(H) * 10.0 ** rng.integers(-40, 0, H)
        self.p_rel = 1e-13


def _compare(blk, L, U):
    a = blk.apply(L, U)
    b = blk.apply_numpy(L, U)
    for x, y in zip(a, b):
        assert np.allclose(x, y, rtol=1e-12, atol=0), np.max(np.abs(x - y))


@pytest.mark.parametrize("seed", range(5))
def test_kernel_equals_numpy_on_random_hypergraphs(seed):
    assert native.kernel() is not None
    rng = np.random.default_rng(seed)
    g = _G(rng)
    cells = np.unique(g.src)
    blk = IV._block(g, np.arange(len(g.src)), np.searchsorted(cells, g.src), len(cells))
    L = rng.random(g.n_cells) * (rng.random(g.n_cells) > 0.3)
    U = L + rng.random(g.n_cells)
    _compare(blk, L, U)
    z = np.zeros(g.n_cells)
    lo, hi = blk.apply(z, z)
    assert not lo.any() and not hi.any()  # exact zeros stay zero


def test_kernel_equals_numpy_on_the_default_policy(solved_072):
    mission, model, _, policy = solved_072
    s = Subject(model, policy, mission)
    part = s.partition()
    ab = s.abstraction(part, Scope.RESETS)
    active = s.active(ab, Scope.RESETS)
    cells = np.flatnonzero(active)
    h, pos = IV._cell_hyperedges(ab, cells)
    blk = IV._block(ab, h, pos, len(cells))
    rng = np.random.default_rng(1)
    L = rng.random(part.n_cells)
    _compare(blk, L, L + rng.random(part.n_cells))


def test_disabled_by_the_environment(monkeypatch):
    native.kernel.cache_clear()
    monkeypatch.setenv("LIFEDET_NO_NATIVE", "1")
    try:
        assert native.kernel() is None
    finally:
        monkeypatch.delenv("LIFEDET_NO_NATIVE")
        native.kernel.cache_clear()
    assert native.kernel() is not None
