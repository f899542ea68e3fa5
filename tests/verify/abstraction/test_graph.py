"""verify.cells / verify.reach / verify.interval_iteration: the abstraction is sound.

Two methods against each other: the exhaustive abstraction must cover every belief the exact
enumeration reaches, its interval bounds must contain the enumerated probabilities, and on the
default policy an independent numpy Monte Carlo of the first-declaration error must fall
inside the `misclassification_bound` interval (widened by 4 standard errors).
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from lifedet.model import ActionKind
from verify.abstraction import iteration as IV
from verify.abstraction.cells import CellKind
from verify.abstraction.enumeration import enumerate_beliefs
from verify.arithmetic import compare_logit, expit, two_class
from verify.properties import KINDS
from verify.regions.exact import exact_action
from verify.specs import Property, Severity
from verify.subject import Scope, Subject
from verify.verdict import Status


@pytest.fixture(scope="module")
def subject072(solved_072):
    mission, model, _, policy = solved_072
    return Subject(model, policy, mission, thresholds=(0.05, 0.95))


@pytest.fixture(scope="module")
def abs072(subject072):
    part = subject072.partition()
    return part, subject072.abstraction(part, Scope.RESETS)


def test_partition_covers_every_volume_with_single_action_cells(subject072, abs072):
    s, (part, _) = subject072, abs072
    per_vol = np.diff(part.start)
    assert per_vol.min() >= 1000
    er = s.regions
    for x in (0, 1, 3, 13, 24, 25, 100):
        a, e = part.start[x], part.start[x + 1]
        lo, hi, kind = part.lo[a:e], part.hi[a:e], part.kind[a:e]
        assert lo[0] == hi[0] == -np.inf and lo[-1] == hi[-1] == np.inf
        # contiguous, no gaps, sorted: each cell starts where the last ends, but the three
        # cells of a breakpoint's gap, which share one closure
        inner = np.isin(kind[1:], [CellKind.BREAKPOINT, CellKind.SLIVER_ABOVE, CellKind.SLIVER_BETWEEN]) & (lo[1:] < hi[1:])
        assert np.all(np.where(inner, (lo[1:] == lo[:-1]) & (hi[1:] == hi[:-1]), lo[1:] == hi[:-1]))
        assert np.all(lo <= hi) and np.all(lo[1:] >= lo[:-1]) and np.all(hi[1:] >= hi[:-1])
        # every exact breakpoint has its cell, whose closure brackets it exactly
        brk = a + np.flatnonzero(kind == CellKind.BREAKPOINT)
        assert sorted(part.exact_points[int(c)] for c in brk) == list(er.volumes[x].points[1:-1])
        for c in brk:
            b = part.exact_points[int(c)]
            if part.lo[c] == part.hi[c]:  # log-odds 0 is the only exact double (b = 1/2)
                assert b == Fraction(1, 2) and part.lo[c] == 0.0
                continue
            assert compare_logit(float(part.lo[c]), b) < 0 < compare_logit(float(part.hi[c]), b)
            assert part.kind[c - 1] == CellKind.SLIVER_BELOW and part.kind[c + 1] == CellKind.SLIVER_ABOVE
        assert np.sum(kind == CellKind.PRIOR) == 1
        # the cells around each breakpoint carry the exact action of their members
        for c in brk[:30]:
            for d in ((c - 1, c, c + 1) if part.lo[c] < part.hi[c] else (c,)):
                assert exact_action(s.policy, x, two_class(part.witness(int(d))))[1] == part.action[d]
        # each open cell carries the exact action of its interior
        rng = np.random.default_rng(x)
        for c in rng.choice(np.flatnonzero((kind == CellKind.OPEN) & np.isfinite(lo) & np.isfinite(hi)), 40):
            b = Fraction(float(expit(0.5 * (lo[c] + hi[c]))))
            assert exact_action(s.policy, x, two_class(b))[1] == part.action[a + c]


@pytest.mark.slow
def test_abstraction_covers_the_exact_enumeration(subject072, abs072):
    """Every concrete belief reached in 4 steps from any reset point lies in a reached cell
    with the same action."""
    s, (part, ab) = subject072, abs072
    X = s.model.n_volumes
    l0 = float(np.log(s.model.prior[1] / s.model.prior[0]))
    en = enumerate_beliefs(s.model, s.policy, np.arange(X), np.full(X, l0), np.full(X, 1.0 / X), 4, s.groups)
    n = 0
    for (x, l, p), va in zip(en.layers[:-1], en.visited_actions):
        for xi, li, ai in zip(x, l, va[:, 1]):
            # floats approximate the exact belief; the abstraction widens images by 1e-9
            cand = part.near(int(xi), float(li), 1e-9)
            assert np.any(ab.reached[cand] & (part.action[cand] == ai)), (xi, li, ai)
            n += 1
    assert n > 5000
    # exact points land in their degenerate cells
    c = part.locate(np.arange(X), np.full(X, np.inf))
    assert np.all(part.kind[c] == CellKind.CERTAIN)


def test_bounded_bounds_contain_enumerated_declaration_probability(subject072, abs072):
    s, (part, ab) = subject072, abs072
    m = s.model
    active = s.active(ab, Scope.RESETS)
    dec = active & (m.kind[part.action] == ActionKind.DECLARE)
    one = np.ones(part.n_cells)
    l0 = float(np.log(m.prior[1] / m.prior[0]))
    for x0 in (0, 3, 13, 20):
        en = enumerate_beliefs(m, s.policy, [x0], [l0], [1.0], 5, s.groups)
        for N in range(1, 6):
            exact = float(en.declared[:N].sum())
            bd = IV.bounded(ab, active, dec, one, one, N)
            c = part.prior_cell[x0]
            assert bd.lower[c] - 1e-12 <= exact <= bd.upper[c] + 1e-12, (x0, N, bd.lower[c], exact, bd.upper[c])
            assert bd.upper[c] - bd.lower[c] < 0.02


def _first_declaration_error(model, policy, n: int, x0: int, seed: int, max_steps: int = 3000):
    """Independent Monte Carlo: draw the life state, run the policy (float regions of
    lifedet.policy), redraw the life state at every accumulation; the first declaration is
    wrong or not. Returns (error rate, standard error)."""
    rng = np.random.default_rng(seed)
    R = policy.regions
    x = np.full(n, x0)
    y = (rng.random(n) < model.prior[1]).astype(int)
    b = np.full(n, model.prior[1])
    alive = np.ones(n, dtype=bool)
    wrong = np.zeros(n, dtype=bool)
    cum = {a: np.cumsum(model.obs[a], axis=0) for a in model.instruments}
    for _ in range(max_steps):
        idx = np.flatnonzero(alive)
        if not len(idx):
            break
        a = R.actions(x[idx], b[idx])
        k = model.kind[a]
        d = k == ActionKind.DECLARE
        wrong[idx[d]] = model.declares[a[d]] != y[idx[d]]
        alive[idx[d]] = False
        ac = idx[k == ActionKind.ACCUMULATE]
        if len(ac):
            c = np.cumsum(model.acc_kernel.dense()[x[ac]], axis=1)
            x[ac] = np.minimum((rng.random(len(ac))[:, None] > c).sum(axis=1), model.capacity)
            y[ac] = (rng.random(len(ac)) < model.prior[1]).astype(int)
            b[ac] = model.prior[1]
        for ai in np.unique(a[k == ActionKind.INSTRUMENT]):
            j = idx[a == ai]
            ji = j[model.informative[ai, x[j]]]
            if len(ji):
                cc = cum[ai][:, y[ji]].T
                o = np.minimum((rng.random(len(ji))[:, None] > cc).sum(axis=1), cc.shape[1] - 1)
                L = model.obs[ai][o]
                num = b[ji] * L[:, 1]
                den = num + (1 - b[ji]) * L[:, 0]
                b[ji] = np.where(den > 0, num / np.where(den > 0, den, 1), b[ji])
            x[j] = model.next_volume[ai, x[j]]
    assert not alive.any()
    p = wrong.mean()
    return p, np.sqrt(max(p * (1 - p), 1.0 / n) / n)


def test_monte_carlo_error_lies_in_misclassification_bounds(subject072):
    s = subject072
    prop = Property("mc", "misclassification_bound", Scope.RESETS, Severity.MAJOR, "",
                    {"epsilon": 0.5})
    v = KINDS[prop.kind].check(s, prop, {})
    assert v.status == Status.PROVED
    per = {d["volume"]: (d["lower"], d["upper"]) for d in v.evidence["per_start"]}
    for x0, n in ((0, 150_000), (12, 60_000), (20, 60_000)):
        lo, hi = per[x0]
        assert hi - lo < 0.01
        p, se = _first_declaration_error(s.model, s.policy, n, x0, seed=x0)
        assert lo - 4 * se <= p <= hi + 4 * se, (x0, lo, p, hi, se)
    # the reachable scope reports the operational start's interval
    prop_r = Property("mc", "misclassification_bound", Scope.REACHABLE, Severity.MAJOR, "", {"epsilon": 0.05})
    vr = KINDS[prop_r.kind].check(s, prop_r, {})
    assert vr.lower == pytest.approx(per[0][0]) and vr.upper == pytest.approx(per[0][1])
    assert vr.lower <= vr.upper


def test_tiger_closed_loop(tiger_mission, tiger_model):
    """A single-volume POMDP with declarations that reset: listening loops are cycles at one
    volume, handled by the cyclic levels of the value iteration."""
    from lifedet import solvers

    sol = solvers.run(tiger_model, "sarsop", precision=1e-3, timeout=30)
    pol = sol.to_policy(tiger_model, tiger_mission)
    s = Subject(tiger_model, pol, tiger_mission)
    for kind, params in (("declares_eventually", {}), ("feasible_actions", {}),
                         ("declares_within", {"steps": 30, "probability": 0.9}),
                         ("misclassification_bound", {"epsilon": 0.2})):
        v = KINDS[kind].check(s, Property("t", kind, Scope.REACHABLE, Severity.MAJOR, "", params), {})
        assert v.status == Status.PROVED, (kind, v.reason)
    l0 = 0.0
    en = enumerate_beliefs(tiger_model, pol, [0], [l0], [1.0], 12)
    part = s.partition()
    ab = s.abstraction(part, Scope.REACHABLE)
    active = s.active(ab, Scope.REACHABLE)
    dec = active & (tiger_model.kind[part.action] == ActionKind.DECLARE)
    y = tiger_model.declares[part.action]
    bmin, bmax = part.belief_range()
    nmin, nmax = part.nonbelief_range()
    wl = np.where(y == 1, nmin, bmin)
    wh = np.where(y == 1, nmax, bmax)
    bd = IV.bounded(ab, active, dec, wl, wh, 12)
    c = part.prior_cell[0]
    assert bd.lower[c] <= en.wrong.sum() <= bd.upper[c]  # sound without slack: rounded outward


def test_another_plume_rate_reuses_the_abstraction_exactly(subject072, abs072):
    """`robust_to` under another accumulation rate replaces only the accumulation hyperedges
    of the base abstraction: the result equals a fresh build array for array (dtype too),
    and a model that differs in anything else is not treated as the same dynamics."""
    import dataclasses

    from lifedet.model import build_model
    from verify.abstraction.graph import build_abstraction, same_but_kernel, with_kernel

    s = subject072
    part, ab = abs072
    fast = build_model(s.mission.with_overrides(accumulation_rate=0.1), likelihoods=s.model.likelihoods)
    assert same_but_kernel(s.model, fast)
    fresh = build_abstraction(fast, s.policy, part, part.prior_cell, s.groups)
    quick = with_kernel(ab, fast)
    for f in ("reached", "starts", "src", "kind", "label", "p_lo", "p_hi", "tstart", "tgt", "hstart"):
        a, b = getattr(fresh, f), getattr(quick, f)
        assert a.dtype == b.dtype and np.array_equal(a, b), f
    assert not np.array_equal(quick.p_lo, ab.p_lo) or not np.array_equal(quick.tgt, ab.tgt)
    # the robust subject uses it (and its verdicts are those of a fresh subject)
    sub = s.with_model(fast, s.mission)
    assert sub._kernel_of is s
    got = sub.abstraction(part, Scope.RESETS)
    assert np.array_equal(got.tgt, fresh.tgt) and np.array_equal(got.p_hi, fresh.p_hi)
    other = dataclasses.replace(fast, next_volume=np.where(fast.next_volume > 0, fast.next_volume - 1,
                                                           fast.next_volume))
    assert not same_but_kernel(s.model, other)
    assert s.with_model(other, s.mission)._kernel_of is None


def test_volume_cells_in_order_with_point_cells_where_degenerate():
    """A volume's cells, written out by hand for three boundaries (the middle one a point)."""
    from verify.abstraction.cells import _volume_cells

    inf = np.inf
    none = np.array([-1, -1, -1])
    lo, hi, kd, bp = _volume_cells(np.array([-1.0, 0.5, 2.0]), np.array([-1, int(CellKind.PRIOR), -1]),
                                   none, np.zeros(3, dtype=np.int64))
    assert lo.tolist() == [-inf, -inf, -1.0, 0.5, 0.5, 2.0, inf]
    assert hi.tolist() == [-inf, -1.0, 0.5, 0.5, 2.0, inf, inf]
    O, C, P = int(CellKind.OPEN), int(CellKind.CERTAIN), int(CellKind.PRIOR)
    assert kd.tolist() == [C, O, O, P, O, O, C] and bp.tolist() == [-1] * 7
    # the gap (0.5, 2.0) around breakpoint 0: three cells with that closure
    lo, hi, kd, bp = _volume_cells(np.array([-1.0, 0.5, 2.0]), none, np.array([-1, 0, -1]), np.array([0, 1, 0]))
    B, SB, SA = int(CellKind.BREAKPOINT), int(CellKind.SLIVER_BELOW), int(CellKind.SLIVER_ABOVE)
    assert lo.tolist() == [-inf, -inf, -1.0, 0.5, 0.5, 0.5, 2.0, inf]
    assert hi.tolist() == [-inf, -1.0, 0.5, 2.0, 2.0, 2.0, inf, inf]
    assert kd.tolist() == [C, O, O, SB, B, SA, O, C] and bp.tolist() == [-1, -1, -1, 0, 0, 0, -1, -1]
    # two breakpoints (3 and 4) within one double of each other share the gap (0.5, 2.0)
    lo, hi, kd, bp = _volume_cells(np.array([-1.0, 0.5, 2.0]), none, np.array([-1, 3, -1]), np.array([0, 2, 0]))
    SW = int(CellKind.SLIVER_BETWEEN)
    assert lo.tolist() == [-inf, -inf, -1.0] + [0.5] * 5 + [2.0, inf]
    assert hi.tolist() == [-inf, -1.0, 0.5] + [2.0] * 5 + [inf, inf]
    assert kd.tolist() == [C, O, O, SB, B, SW, B, SA, O, C]
    assert bp.tolist() == [-1, -1, -1, 3, 3, 3, 4, 4, -1, -1]
