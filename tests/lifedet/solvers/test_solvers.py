"""SARSOP and the grid reference solver against each other and against exact answers."""
from __future__ import annotations

import json

import numpy as np
import pytest

from lifedet import solvers
from lifedet.belief import group_outcomes
from lifedet.model import ActionKind, build_model
from lifedet.policy import AlphaVectorPolicy
from lifedet.solvers import sarsop

TIGER_APPL = (19.3711, 19.3721)  # APPL's converged bounds at the uniform belief


# -- Tiger: the generic POMDP path -------------------------------------------------------------


@pytest.mark.parametrize("name", ["sarsop", "grid"])
def test_tiger_value(tiger_model, name):
    sol = solvers.run(tiger_model, name, precision=1e-6, timeout=60)
    lo, up = sol.root_lower[0], sol.root_upper[0]
    assert lo <= up and up - lo <= 1e-6
    assert abs(0.5 * (lo + up) - 19.37) <= 0.01
    assert lo <= TIGER_APPL[1] and up >= TIGER_APPL[0]  # consistent with APPL's interval
    actions = {tiger_model.action_names[a] for a in sol.action}
    assert actions == {"listen", "open-left", "open-right"}


# -- a tiny Orbilander variant where the optimum is computed exactly ---------------------------


def _exact_values(model) -> np.ndarray:
    """Optimal value at the prior of every volume by value iteration over the finite set of
    beliefs reachable under any action sequence (posteriors merged to 1e-12)."""
    prior = float(model.prior[1])
    groups = {int(a): group_outcomes(model.obs[a]) for a in model.instruments}
    index, states = {}, []

    def node(x, b):
        k = (x, round(b, 12))
        if k not in index:
            index[k] = len(states)
            states.append((x, b))
        return index[k]

    roots = [node(x, prior) for x in range(model.n_volumes)]
    trans = {}
    i = 0
    while i < len(states):
        x, b = states[i]
        bv = np.array([1 - b, b])
        opts = []
        for a in range(model.n_actions):
            if not model.feasible[a, x]:
                continue
            r = float(model.reward[a, x] @ bv)
            if model.kind[a] == ActionKind.INSTRUMENT:
                xp = int(model.next_volume[a, x])
                g = groups[a]
                p = g.lik @ bv
                succ = [(node(xp, float(g.lik[k, 1] * b / p[k])), float(p[k]))
                        for k in range(len(p)) if p[k] > 0]
            elif model.kind[a] == ActionKind.ACCUMULATE:
                succ = [(roots[int(xp)], float(p)) for xp, p in zip(*model.acc_kernel.row(x))]
            else:
                succ = []
            opts.append((r, succ))
        trans[i] = opts
        i += 1
    V = np.zeros(len(states))
    for _ in range(2000):
        new = np.array([max(r + model.discount * sum(p * V[j] for j, p in succ) for r, succ in trans[i])
                        for i in range(len(states))])
        if np.max(np.abs(new - V)) < 1e-15:
            V = new
            break
        V = new
    return V[roots]


@pytest.fixture(scope="module")
def tiny(tiny_mission):
    model = build_model(tiny_mission)
    return tiny_mission, model, _exact_values(model)


@pytest.mark.parametrize("name", ["sarsop", "grid"])
def test_bounds_contain_the_exact_optimum_on_a_tiny_model(tiny, name):
    _, model, exact = tiny
    assert np.all(exact > -0.098 + 1e-3)  # measuring beats declaring at the prior: not trivial
    sol = solvers.run(model, name, precision=1e-9, timeout=60)
    assert np.all(sol.root_lower <= exact + 1e-12)
    assert np.all(exact <= sol.root_upper + 1e-12)
    assert sol.root_gap <= 1e-6


# -- the default mission: SARSOP against the certified grid -----------------------------------


@pytest.fixture(scope="module")
def grid_072(solved_072):
    _, model, _, _ = solved_072
    return solvers.run(model, "grid", precision=1e-6)


@pytest.fixture(scope="module")
def grid_0935(solved_0935):
    _, model, _, _ = solved_0935
    return solvers.run(model, "grid", precision=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("which", ["072", "0935"])
def test_sarsop_and_grid_intervals_agree_at_every_root(which, request):
    _, model, sol, policy = request.getfixturevalue(f"solved_{which}")
    ref = request.getfixturevalue(f"grid_{which}")
    for s in (sol, ref):
        assert np.all(s.root_lower <= s.root_upper + 1e-15)
    lo, up = sol.root_lower, sol.root_upper
    glo, gup = ref.root_lower, ref.root_upper
    assert np.all(np.maximum(lo, glo) <= np.minimum(up, gup) + 1e-12), "intervals must overlap"
    mid, gmid = (lo + up) / 2, (glo + gup) / 2
    gap, ggap = up - lo, gup - glo
    # the grid's midpoint lies in SARSOP's interval (up to the grid's own gap), and SARSOP's
    # midpoint lies within SARSOP's gap of the grid's interval
    assert np.all((lo - ggap - 1e-12 <= gmid) & (gmid <= up + ggap + 1e-12))
    assert np.all((glo - gap - 1e-12 <= mid) & (mid <= gup + gap + 1e-12))
    # the policy's own value (its alpha vectors at the prior, evaluated on the model's prior)
    # is within SARSOP's reported gap of the grid's upper bound
    own = np.array([policy.value(x, model.prior[None, :])[0] for x in range(model.n_volumes)])
    np.testing.assert_allclose(own, lo, rtol=0, atol=1e-15)
    assert np.all(gup - own <= sol.root_gap + 1e-12)
    assert sol.root_gap <= 1e-6 and ref.root_gap <= 1e-6


def _mc_discounted_return(model, policy, n: int, seed: int, horizon: int = 400):
    """Monte Carlo of the discounted return from the operational start (empty chamber, prior),
    outcomes drawn from the model's own tables, the hidden class redrawn on accumulation."""
    rng = np.random.default_rng(seed)
    prior = model.prior
    y = (rng.random(n) < prior[1]).astype(int)
    x = np.zeros(n, dtype=int)
    b = np.full(n, float(prior[1]))
    ret = np.zeros(n)
    disc = np.ones(n)
    alive = np.ones(n, dtype=bool)
    cdfs = {int(a): np.cumsum(model.obs[a], axis=0) for a in model.instruments}
    kcdf = np.cumsum(model.acc_kernel.dense(), axis=1)
    for _ in range(horizon):
        if not alive.any():
            break
        a = policy.regions.actions(x, b)
        ret += np.where(alive, disc * model.reward[a, x, y], 0.0)
        for act in np.unique(a[alive]):
            sel = alive & (a == act)
            kind = model.kind[act]
            if kind == ActionKind.DECLARE:
                alive &= ~sel
            elif kind == ActionKind.ACCUMULATE:
                u = rng.random(sel.sum())
                x[sel] = (kcdf[x[sel]] < u[:, None]).sum(axis=1)
                y[sel] = (rng.random(sel.sum()) < prior[1]).astype(int)
                b[sel] = prior[1]
            else:
                xs = x[sel]
                inf = model.informative[act, xs]
                u = rng.random(sel.sum())
                k = (cdfs[act][:, y[sel]].T < u[:, None]).sum(axis=1)
                lik = model.obs[act][k]
                post = lik[:, 1] * b[sel] / (lik[:, 1] * b[sel] + lik[:, 0] * (1 - b[sel]))
                b[sel] = np.where(inf, post, b[sel])
                x[sel] = model.next_volume[act, xs]
        disc *= model.discount
    return ret.mean(), ret.std(ddof=1) / np.sqrt(n)


def test_policy_achieves_its_bound_by_monte_carlo(solved_0935):
    _, model, sol, policy = solved_0935
    mean, se = _mc_discounted_return(model, policy, 20000, seed=7)
    assert sol.root_lower[0] - 4 * se <= mean <= sol.root_upper[0] + 4 * se


@pytest.mark.parametrize("which", ["072", "0935"])
def test_no_vector_selects_an_infeasible_action(which, request):
    _, model, sol, policy = request.getfixturevalue(f"solved_{which}")
    ref = request.getfixturevalue(f"grid_{which}")
    for act, vol in ((policy.action, policy.volume), (ref.action, ref.volume)):
        assert np.all(model.feasible[act, vol])
    # and so no region at any volume carries one
    reg = policy.regions
    vol = np.repeat(np.arange(model.n_volumes), np.diff(reg.start))
    assert np.all(model.feasible[policy.action[reg.point_row], vol])
    assert np.all(model.feasible[policy.action[reg.open_row], vol])


def test_same_seed_gives_byte_identical_files_but_timing(tmp_path, default_model, default_mission):
    paths = []
    for i in range(2):
        sol = sarsop.solution(default_model, precision=1e-5, timeout=120, seed=3)
        assert sol.stop_reason == "precision"
        pol = sol.to_policy(default_model, default_mission)
        p = tmp_path / f"p{i}.npz"
        pol.save(p)
        meta = dict(pol.solver)
        meta["timing"] = {}
        AlphaVectorPolicy(alpha=pol.alpha, action=pol.action, volume=pol.volume,
                          action_names=pol.action_names, model_fingerprint=pol.model_fingerprint,
                          mission_toml=pol.mission_toml, solver=meta).save(tmp_path / f"q{i}.npz")
        paths.append(p)
    assert (tmp_path / "q0.npz").read_bytes() == (tmp_path / "q1.npz").read_bytes()
    a, b = (json.loads(str(np.load(p)["solver"])) for p in paths)
    assert a.keys() == b.keys() and "timing" in a


def test_bounds_are_monotone_over_a_run(default_model):
    s = sarsop.Sarsop(default_model, seed=0)
    probes = np.linspace(0, 1, 41)
    vols = [0, 1, 5, 12, 20, 60, 100]

    def snapshot():
        lo = np.array([s.low[x].value(probes) for x in vols])
        up = np.array([s.up[x].value(probes) for x in vols])
        return s.cL.copy(), s.cU.copy(), lo, up

    prev = snapshot()
    for _ in range(120):
        s.trial()
        cur = snapshot()
        for p, c in zip(prev[::2], cur[::2]):  # lower: never decreases
            assert np.all(c >= p - 1e-15)
        for p, c in zip(prev[1::2], cur[1::2]):  # upper: never increases
            assert np.all(c <= p + 1e-15)
        assert np.all(cur[0] <= cur[1] + 1e-15)
        prev = cur


def test_authors_model_never_uses_the_silent_nanopore(authors_model):
    sol = solvers.run(authors_model, "sarsop", precision=1e-5, timeout=120)
    assert sol.stop_reason == "precision"
    assert 5 not in set(sol.action.tolist())  # uninformative and costly: never worth it
    assert np.all(authors_model.feasible[sol.action, sol.volume])
