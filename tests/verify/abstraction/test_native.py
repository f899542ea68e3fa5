"""The compiled interval kernel is a speed-up only: it must give what the numpy path gives
(same outward rounding) on random hypergraphs and on the default policy's abstraction."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from lifedet.model import ActionKind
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
    assert native.function("interval_apply") is not None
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


def test_in_place_kernel_equals_the_block_kernel_to_the_bit(solved_072):
    """The kernel that reads the abstraction's arrays in place (no per-block copies) sums the
    same terms in the same order as the block kernel: identical numbers."""
    mission, model, _, policy = solved_072
    s = Subject(model, policy, mission)
    ab = s.abstraction(s.partition(), Scope.RESETS)
    cells = np.flatnonzero(s.active(ab, Scope.RESETS))
    rng = np.random.default_rng(2)
    for sub in (cells, cells[::7], cells[:1]):
        op = IV._operator(ab, sub)
        assert isinstance(op.op, IV._Cells)
        h, pos = IV._cell_hyperedges(ab, sub)
        blk = IV._block(ab, h, pos, len(sub))
        assert op.n_hyperedges == blk.n_hyperedges == len(h)
        L = rng.random(ab.n_cells) * (rng.random(ab.n_cells) > 0.2)
        U = L + rng.random(ab.n_cells)
        for x, y in zip(op.apply(L, U), blk.apply(L, U)):
            assert np.array_equal(x, y)


def test_disabled_by_the_environment(monkeypatch):
    native.reset()
    monkeypatch.setenv("LIFEDET_NO_NATIVE", "1")
    try:
        assert native.function("interval_apply") is None and native.function("interval_apply_cells") is None
        ab = _G(np.random.default_rng(0))
        assert isinstance(IV._operator(ab, np.unique(ab.src)).op, IV._Block)  # the numpy path
    finally:
        monkeypatch.delenv("LIFEDET_NO_NATIVE")
        native.reset()
    assert native.function("interval_apply") is not None


@pytest.mark.parametrize("k", [1, 2])
def test_counter_product_read_in_place_equals_its_flat_arrays(solved_072, k):
    """The counter product stores nothing of its own: its reachability and its kernel, read
    from the base abstraction, equal those of the k + 1 materialised copies."""
    from verify.abstraction.counter import counter_product
    from verify.abstraction.reach import _reach_numpy, reach_forward

    mission, model, _, policy = solved_072
    s = Subject(model, policy, mission)
    ab = s.abstraction(s.partition(), Scope.RESETS)
    prod = counter_product(ab, k)
    starts = ab.partition.prior_cell
    reach = prod.reach(starts)  # the compiled breadth-first search
    assert "_flat" not in prod.__dict__  # nothing materialised so far
    assert np.array_equal(reach, reach_forward(prod, starts))  # numpy, on the flat arrays
    assert np.array_equal(reach, _reach_numpy(prod, starts))
    for st in (starts[:1], starts):  # and on the abstraction itself
        assert np.array_equal(reach_forward(ab, st), _reach_numpy(ab, st))
    nodes = np.flatnonzero(reach)
    op = IV._operator(prod, nodes)
    assert isinstance(op.op, IV._ProductCells)
    h, pos = IV._cell_hyperedges(prod, nodes)
    blk = IV._block(prod, h, pos, len(nodes))
    rng = np.random.default_rng(k)
    L = rng.random(prod.n_cells) * (rng.random(prod.n_cells) > 0.3)
    U = L + rng.random(prod.n_cells)
    for x, y in zip(op.apply(L, U), blk.apply(L, U)):
        assert np.array_equal(x, y)


def test_compiled_backward_reach_and_run_tests_equal_the_sparse_graph_ones(solved_072):
    """`reach_backward` (a reversed index in C) equals the backward search on scipy's cell
    graph, and `runs_meet` equals numpy's reduction over the flattened runs."""
    from verify.abstraction.graph import _ranges
    from verify.abstraction.reach import reach_backward, reach_mask, runs_meet

    mission, model, _, policy = solved_072
    s = Subject(model, policy, mission)
    ab = s.abstraction(s.partition(), Scope.RESETS)
    rng = np.random.default_rng(3)
    for density in (0.0, 0.001, 0.05):
        targets = rng.random(ab.n_cells) < density
        want = reach_mask(ab.adjacency.T.tocsr(), np.flatnonzero(targets)) if targets.any() \
            else np.zeros(ab.n_cells, dtype=bool)
        assert np.array_equal(reach_backward(ab, targets), want)
        h = np.flatnonzero(rng.random(ab.n_hyperedges) < 0.3)
        n_e = ab.tstart[h + 1] - ab.tstart[h]
        ref = np.logical_or.reduceat(targets[ab.tgt[_ranges(ab.tstart[h], ab.tstart[h + 1] - 1)]],
                                     np.cumsum(n_e) - n_e)
        assert np.array_equal(runs_meet(ab, h, targets), ref)


def test_compiled_sweep_order_equals_the_sparse_graph_one(solved_072):
    """The sweep order of the unbounded iteration from the compiled Tarjan search (heights in
    the condensation) equals the one from scipy's components peeled with numpy, on the real
    closed loop and on random sub-loops (random absorbing and cut cells break its cycles
    differently)."""
    mission, model, _, policy = solved_072
    s = Subject(model, policy, mission)
    part = s.partition()
    ab = s.abstraction(part, Scope.RESETS)
    active = s.active(ab, Scope.RESETS)
    dec = active & (model.kind[part.action] == ActionKind.DECLARE)
    prior = np.zeros(part.n_cells, dtype=bool)
    prior[part.prior_cell] = True
    rng = np.random.default_rng(4)
    cases = [(dec, prior), (dec, np.zeros_like(prior))]
    cases += [(active & (rng.random(part.n_cells) < q), rng.random(part.n_cells) < r)
              for q, r in ((0.01, 0.0), (0.1, 0.01), (0.3, 0.2))]
    for absorbing, cut in cases:
        cells = np.flatnonzero(active & ~absorbing)
        fast = IV._levels_native(ab, active & ~absorbing, cut, cells)
        slow = IV._levels_numpy(ab, active, absorbing, cut, cells)
        assert fast is not None
        assert len(fast[0]) == len(slow[0]) and fast[1] == slow[1]
        assert all(np.array_equal(a, b) for a, b in zip(fast[0], slow[0]))


def test_compiled_expansion_builds_the_numpy_abstraction(solved_072, monkeypatch):
    """The outcome hyperedges written by the compiled loop make the same abstraction, array for
    array and dtype for dtype, as the numpy cells × groups tables."""
    from verify.abstraction.graph import build_abstraction

    mission, model, _, policy = solved_072
    s = Subject(model, policy, mission, thresholds=(0.05, 0.95))
    part = s.partition()
    for starts in (part.prior_cell, np.arange(0, part.n_cells, 9)):
        fast = build_abstraction(model, policy, part, starts, s.groups)
        with monkeypatch.context() as mp:
            real = native.function
            mp.setattr(native, "function", lambda name: None if name == "expand_outcomes" else real(name))
            slow = build_abstraction(model, policy, part, starts, s.groups)
        for f in ("reached", "src", "kind", "label", "p_lo", "p_hi", "tstart", "tgt", "hstart"):
            a, b = getattr(fast, f), getattr(slow, f)
            assert a.dtype == b.dtype and np.array_equal(a, b), f
