"""The rollout engine, test networks and metrics (lifedet/simulate.py) and `lifedet simulate`.

Each check pits two computations against each other: the vectorised engine against the plain
per-episode loop (exactly), the node-by-node test network against the compiled joint
likelihoods, continuous draws against their binned probabilities, metrics against hand
computations."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import special, stats

from lifedet import metrics as MT
from lifedet import mission as M
from lifedet import simulate as S
from lifedet import testnet as TN
from lifedet.cli import main
from lifedet.errors import InputError
from lifedet.model import ActionKind, build_model, deterministic_kernel

FIELDS = ("conf", "conf_last", "discarded", "zero_likelihood", "impossible", "informative_uses",
          "reward", "action_counts")


def assert_same(r1: S.Rollouts, r2: S.Rollouts) -> None:
    for f in FIELDS:
        assert np.array_equal(getattr(r1, f), getattr(r2, f)), f
    assert (r1.steps_to_declare, r1.volume_to_declare) == (r2.steps_to_declare, r2.volume_to_declare)
    if r1.trace is not None and r2.trace is not None:
        for k in r1.trace:
            assert np.array_equal(r1.trace[k], r2.trace[k]), k


@pytest.fixture(scope="module")
def testnet():
    return M.load("orbilander-authors-testnet")


@pytest.fixture(scope="module")
def policy_072(solved_072):
    return solved_072[3]


# ---------------------------------------------------------------------------------------------
# vectorised engine == per-episode reference loop


@pytest.mark.parametrize("variant", ["own", "continuous", "authors-testnet", "fast-accumulation"])
def test_vectorised_equals_reference_loop(variant, default_mission, default_model, policy_072, testnet):
    kw = {"own": {}, "continuous": {"continuous": True}, "authors-testnet": {"truth": testnet},
          "fast-accumulation": {"accumulation_rate": 0.1}}[variant]
    env = S.environment(default_model, default_mission, **kw)
    ctrl = S.PolicyController(policy_072)
    r1 = S.rollout(env, ctrl, episodes=40, steps=150, seed=11, trace=True)
    r2 = S.rollout_reference(env, ctrl, episodes=40, steps=150, seed=11, trace=True)
    assert_same(r1, r2)
    assert r1.conf.sum() > 100  # the run did something
    if variant == "authors-testnet":
        assert r1.zero_likelihood.sum() > 0 and r1.impossible.sum() > 0


def test_same_seed_same_numbers(default_mission, default_model, policy_072):
    env = S.environment(default_model, default_mission)
    ctrl = S.PolicyController(policy_072)
    a = S.simulate(env, ctrl, episodes=300, steps=100, seed=5)
    b = S.simulate(env, ctrl, episodes=300, steps=100, seed=5)
    c = S.simulate(env, ctrl, episodes=300, steps=100, seed=6)
    assert a == b
    assert a.to_dict() != c.to_dict()


# ---------------------------------------------------------------------------------------------
# the test network against the compiled joint likelihoods


def _check_frequencies(k: np.ndarray, p: np.ndarray, min_expected: float = 30.0) -> None:
    """Outcome counts against probabilities: never an impossible outcome; every cell with an
    expected count ≥ min_expected within 5 standard errors, the rare cells pooled likewise."""
    n = len(k)
    counts = np.bincount(k, minlength=len(p))
    assert counts[p == 0].sum() == 0
    big = p * n >= min_expected
    cells = list(zip(counts[big], p[big])) + [(counts[~big & (p > 0)].sum(), p[~big & (p > 0)].sum())]
    for c, q in cells:
        if q > 0:
            assert abs(c - n * q) <= 5 * math.sqrt(n * q * (1 - q)) + 1e-9, (c, n * q)


@pytest.mark.parametrize("inst", [0, 1, 3, 4, 5])
def test_network_outcomes_match_compiled_likelihoods(inst, default_mission, default_model):
    net = TN.network_sampler(default_mission)
    rng = np.random.default_rng(100 + inst)
    n = 400_000 if inst == 0 else 100_000
    for cls in (0, 1):
        k = net.sample(inst, np.full(n, cls), rng.random((net.n_slots, n)))
        _check_frequencies(k, default_model.obs[inst][:, cls])


def test_reference_sampler_matches_vectorised(default_mission):
    net = TN.network_sampler(default_mission, continuous=True)
    rng = np.random.default_rng(3)
    u = rng.random((net.n_slots, 500))
    y = rng.integers(0, 2, 500)
    for i in range(6):
        k = net.sample(i, y, u)
        assert [net.sample_one(i, int(y[j]), u[:, j]) for j in range(500)] == k.tolist()


def _per_episode(r: S.Rollouts) -> dict[str, np.ndarray]:
    tt = r.conf[:, 1, 1] - r.conf_last[:, 1, 1]
    tf = r.conf[:, 0, 1] - r.conf_last[:, 0, 1] + r.discarded[:, 1]
    ok = tt + tf > 0
    return {"paper_fnr": tf[ok] / (tt + tf)[ok], "declarations": r.conf.sum(axis=(1, 2)).astype(float)}


def test_policy_rates_agree_with_direct_table_draws(default_mission, default_model, solved_0935):
    """Rates of a fixed policy with node-by-node outcomes agree (4 SE) with rates from outcomes
    drawn straight from the compiled instrument tables: the network's sampling is checked."""
    policy = solved_0935[3]
    net_env = S.environment(default_model, default_mission)
    tab_env = S.environment(default_model, default_mission, sampler=TN.model_tables(default_model))
    assert isinstance(net_env.sampler, TN.NetworkSampler)
    ctrl = S.PolicyController(policy)
    r1 = S.rollout(net_env, ctrl, episodes=3000, steps=200, seed=1)
    r2 = S.rollout(tab_env, ctrl, episodes=3000, steps=200, seed=2)
    m1, m2 = MT.metrics(r1), MT.metrics(r2)
    assert m1.informative_uses > 100_000
    for name in ("fnr", "fpr"):
        a, b = getattr(m1, name), getattr(m2, name)
        se = math.sqrt(sum(r.value * (1 - r.value) / r.n for r in (a, b)) + 1e-12)
        assert abs(a.value - b.value) <= 4 * se, name
    e1, e2 = _per_episode(r1), _per_episode(r2)
    for key in e1:
        se = math.sqrt(e1[key].var() / len(e1[key]) + e2[key].var() / len(e2[key]))
        assert abs(e1[key].mean() - e2[key].mean()) <= 4 * se, key
    assert m1.zero_likelihood == m2.zero_likelihood == 0


# ---------------------------------------------------------------------------------------------
# the continuous option: zero-likelihood outcomes exactly where docs/model.md §9.5 says


def _node_row(net: TN.NetworkSampler, inst: int, node: str, cfg: int) -> np.ndarray:
    nd = next(n for n in net.plans[inst].nodes if n.name == node)
    return np.diff(np.concatenate(([0.0], nd.cdf[cfg])))


def test_continuous_rows_are_equal_width_bins_of_the_densities(default_mission, reference_tables):
    net = TN.network_sampler(default_mission, continuous=True)
    ref = reference_tables["test_bn_effective_sampling_distributions"]["o6_binned_10"]
    np.testing.assert_allclose(_node_row(net, 1, "o6", 0), ref["biotic_Beta(3,3)"], atol=5e-6)
    # biotic o6 is the hand-made U shape (weights): no continuous origin, drawn as in the model
    np.testing.assert_allclose(_node_row(net, 1, "o6", 1), default_mission.nodes["o6"].cpd[1], atol=1e-15)
    edges = np.linspace(0, 1, 24)
    np.testing.assert_allclose(_node_row(net, 1, "o5", 0), np.diff(stats.beta.cdf(edges, 1, 10)), atol=1e-15)
    # o8's product of Beta(1, 1.5) (o4 = 0) and Beta(1 + 0.001 j, 1) is Beta(1 + 0.001 j, 1.5)
    row = _node_row(net, 0, "o8", 0 * 23 + 7)
    np.testing.assert_allclose(row, np.diff(stats.beta.cdf(np.linspace(0, 1, 6), 1.007, 1.5)), atol=1e-12)


def test_authors_testnet_reproduces_the_reference_mismatch(authors_model, testnet, reference_tables):
    """The shipped authors' test network against the authors' model: the probabilities of
    docs/model.md §9.5, computed exactly from the test network's own joint tables, and
    its sampling matches those tables."""
    truth = build_model(testnet)
    ref = reference_tables["test_bn_effective_sampling_distributions"]
    np.testing.assert_allclose(testnet.nodes["o6"].cpd[0], ref["o6_binned_10"]["abiotic_Beta(0.25,0.25)"], atol=5e-6)
    np.testing.assert_allclose(testnet.nodes["o7"].cpd[0], ref["o7_binned_5"]["abiotic_Beta(1.05,1)"], atol=5e-6)
    np.testing.assert_allclose(testnet.nodes["o8"].cpd[1], ref["o8_sampled_from_CPD_column"]["biotic_col2"], atol=5e-6)

    def p_both_zero(a, cls):
        both = (authors_model.obs[a] == 0).all(axis=1)
        return float(truth.obs[a][both, cls].sum())

    assert p_both_zero(0, 0) == pytest.approx(0.2064, abs=5e-5)  # HRMS, abiotic
    assert p_both_zero(1, 0) == pytest.approx(0.2254, abs=5e-5)  # SMS / µCE-LIF, abiotic
    assert p_both_zero(3, 0) == 0.0  # ESA
    assert all(p_both_zero(a, 1) == 0.0 for a in range(6))  # every biotic case
    sms = authors_model.obs[1]
    certain_fp = (sms[:, 0] == 0) & (sms[:, 1] > 0)
    assert float(truth.obs[1][certain_fp, 0].sum()) == pytest.approx(0.3908, abs=5e-5)
    net = TN.network_sampler(testnet)
    rng = np.random.default_rng(9)
    for a in (1, 3):
        for cls in (0, 1):
            k = net.sample(a, np.full(100_000, cls), rng.random((net.n_slots, 100_000)))
            _check_frequencies(k, truth.obs[a][:, cls])


def test_literal_continuous_draws_bin_like_the_sampler():
    """x = F⁻¹(u) binned by ⌊10x⌋ picks the same bin as the inverse CDF of the binned row."""
    u = np.random.default_rng(0).random(200_000)
    x = special.betaincinv(3.0, 3.0, u)
    literal = np.minimum(np.floor(x * 10), 9).astype(int)
    cdf = TN.cdf_rows(np.diff(stats.beta.cdf(np.linspace(0, 1, 11), 3, 3)))
    ours = TN.draw_rows(np.broadcast_to(cdf, (len(u), 10)), u)
    assert np.mean(literal != ours) < 1e-4  # only rounding at the bin edges


def test_continuous_zero_likelihood_outcomes(default_mission, default_model):
    net = TN.network_sampler(default_mission, continuous=True)
    lik = default_model.obs[1]  # SMS: (o5, o6), outcome = 10·o5 + o6
    n = 200_000
    rng = np.random.default_rng(7)
    # abiotic: impossible outcomes are exactly o6 in {bin 1, bin 10} (or o5 = 22, never drawn)
    k = net.sample(1, np.zeros(n, dtype=np.int64), rng.random((net.n_slots, n)))
    o5, o6 = np.divmod(k, 10)
    impossible = lik[k, 0] == 0
    assert np.array_equal(impossible, np.isin(o6, (0, 9)) | (o5 == 22))
    p_end = 2 * stats.beta.cdf(0.1, 3, 3)  # 0.01712
    assert abs(impossible.mean() - p_end) <= 4 * math.sqrt(p_end * (1 - p_end) / n)
    # possible if biotic (a certain false positive) unless o5 = 0, impossible under both (kept)
    assert np.array_equal(lik[k[impossible], 1] > 0, o5[impossible] > 0)
    assert np.all(lik[:, 0][np.arange(230) // 10 == 22] == 0)
    row = _node_row(net, 1, "o5", 0)
    assert row[22] > 0 and default_mission.nodes["o5"].cpd[0, 22] == 0
    # biotic: impossible outcomes are exactly o5 = 0, with probability (1/23)^3
    m = 2_000_000
    o5b = TN.draw_rows(np.broadcast_to(next(nd for nd in net.plans[1].nodes if nd.name == "o5").cdf[1],
                                      (m, 23)), rng.random(m))
    p0 = (1 / 23) ** 3
    assert abs((o5b == 0).mean() - p0) <= 4 * math.sqrt(p0 / m)
    assert np.array_equal(lik[:, 1] == 0, np.arange(230) // 10 == 0)
    # the rollouts count them: none with the consistent network, many with the continuous one
    env_c = S.environment(default_model, default_mission, continuous=True)
    env_d = S.environment(default_model, default_mission)
    ctrl = _always(default_model, 1)  # SMS whenever it fits, else accumulate
    rc = MT.metrics(S.rollout(env_c, ctrl, episodes=2000, steps=40, seed=3))
    rd = MT.metrics(S.rollout(env_d, ctrl, episodes=2000, steps=40, seed=3))
    assert rd.impossible_under_truth == rd.zero_likelihood == 0
    assert rc.impossible_under_truth >= 0.5 * 0.9 * p_end * rc.informative_uses


class _Always:
    """Use instrument `a` whenever it is feasible, else accumulate (a test controller)."""

    def __init__(self, model, a):
        self.a, self.use, self.acc = a, int(model.use[a]), model.accumulate
        self.label = f"always {model.action_names[a]}"

    def begin(self, n):
        return None

    def decide(self, state, x, b):
        return np.where(x >= self.use, self.a, self.acc)

    def scalar(self):
        outer = self

        class One:
            def act(self, x, b):
                return outer.a if x >= outer.use else outer.acc

        return One()


def _always(model, a):
    return _Always(model, a)


def test_log_odds_update_matches_bayes_rule(default_mission, default_model, testnet):
    """Each informative use moves the belief to the posterior of `bayes_update` (probability
    space, independent of the engine's log-odds); a zero-likelihood outcome keeps it and is
    counted once."""
    from lifedet.belief import bayes_update

    env = S.environment(default_model, default_mission, truth=testnet)
    T = 60
    r = S.rollout(env, _always(default_model, 0), episodes=300, steps=T, seed=2, trace=True)
    tr = r.trace
    t, n = np.nonzero(tr["outcome"] >= 0)
    k = tr["outcome"][t, n]
    b = tr["belief"][t, n]
    post, zero = bayes_update(np.stack([1 - b, b], axis=1), default_model.obs[0][k])
    assert zero.sum() == r.zero_likelihood.sum() > 0
    inner = t < T - 1
    after = tr["belief"][t[inner] + 1, n[inner]]
    np.testing.assert_allclose(after, post[inner, 1], rtol=1e-9, atol=1e-300)
    assert np.all(after[zero[inner]] == b[inner][zero[inner]])


# ---------------------------------------------------------------------------------------------
# metrics


def test_wilson_interval_by_hand():
    z = 1.959963984540054
    k, n = 5, 20
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    r = MT.wilson(k, n)
    assert r.value == 0.25
    assert r.lo == pytest.approx(centre - half, abs=1e-15) and r.hi == pytest.approx(centre + half, abs=1e-15)
    assert (round(r.lo, 4), round(r.hi, 4)) == (0.1119, 0.4687)  # the textbook 5/20 interval
    r0 = MT.wilson(0, 10)
    assert r0.lo == 0.0 and round(r0.hi, 4) == 0.2775
    rn = MT.wilson(0, 0)
    assert math.isnan(rn.value) and (rn.lo, rn.hi) == (0.0, 1.0)


def test_paper_metric_on_a_hand_built_log():
    """Three episodes, counters written down from a log by hand (docs/model.md §9.2–9.3)."""
    conf = np.zeros((3, 2, 2), dtype=np.int64)  # [episode, declared, truth]
    last = np.zeros_like(conf)
    disc = np.zeros((3, 2), dtype=np.int64)
    # episode 0: 2 correct biotic, 1 missed biotic, 1 biotic sample discarded, 1 false positive,
    # 1 correct abiotic, and a false positive at the final step (not counted by the authors)
    conf[0, 1, 1], conf[0, 0, 1], conf[0, 1, 0], conf[0, 0, 0] = 2, 1, 2, 1
    last[0, 1, 0] = 1
    disc[0, 1] = 1
    # episode 1: no biotic event at all (FNR undefined); 1 false positive, 3 correct abiotic
    conf[1, 1, 0], conf[1, 0, 0] = 1, 3
    disc[1, 0] = 4  # discarded abiotic samples count nowhere
    # episode 2: nothing declared, one biotic sample discarded -> FNR 1, FPR undefined
    disc[2, 1] = 1
    fnr, fpr = MT.paper_rates(conf, last, disc)
    assert fnr.value == pytest.approx(((1 + 1) / (2 + 2) + 1.0) / 2)
    assert (fnr.episodes, fnr.undefined) == (2, 1)
    assert fpr.value == pytest.approx((1 / 2 + 1 / 4) / 2)
    assert (fpr.episodes, fpr.undefined) == (2, 1)
    pkg = MT.paper_fpr_package(conf, last, disc)  # commit 3177174: discarded abiotic count as FP
    assert pkg.value == pytest.approx((1 / 2 + (1 + 4) / (1 + 4 + 3)) / 2)


class _Script:
    """A fixed action sequence, the same for every episode."""

    label = "script"

    def __init__(self, actions):
        self.actions = list(actions)

    def begin(self, n):
        return {"t": 0}

    def decide(self, state, x, b):
        a = self.actions[state["t"]]
        state["t"] += 1
        return np.full(len(x), a)

    def scalar(self):
        it = iter(self.actions)

        class One:
            def act(self, x, b):
                return next(it)

        return One()


def test_engine_counts_as_the_authors_did(default_mission, default_model):
    """All samples biotic; accumulate, declare abiotic, accumulate, declare biotic, declare
    abiotic at the final step: pooled FN 2 of 3, paper tf = 1 + 2 discarded, tt = 1."""
    env = S.environment(default_model, default_mission)
    env = replace(env, truth_cdf=np.array([0.0, 1.0]))  # every sample biotic
    acc = default_model.accumulate
    da, db = default_model.action_index("declare-abiotic"), default_model.action_index("declare-biotic")
    ctrl = _Script([acc, da, acc, db, da])
    for run in (S.rollout, S.rollout_reference):
        m = MT.metrics(run(env, ctrl, episodes=3, steps=5, seed=0))
        assert (m.tp, m.fn, m.fp, m.tn) == (3, 6, 0, 0)
        assert m.fnr.value == pytest.approx(2 / 3)
        assert m.paper_fnr.value == pytest.approx(3 / 4) and m.paper_fnr.undefined == 0
        assert math.isnan(m.paper_fpr.value) and m.paper_fpr.undefined == 3
        assert m.discarded_biotic == 6
        assert m.declarations_per_episode == 3
        assert m.steps_per_declaration == pytest.approx(5 / 3)
        assert m.volume_per_declaration == 0


def test_steps_and_volume_per_declaration(default_mission, default_model):
    """Accumulate then HRMS, HRMS, declare: 4 steps and 2 volume units per declaration."""
    env = S.environment(default_model, default_mission)
    # a deterministic kernel: +10 units per accumulation
    env = replace(env, acc_kernel=deterministic_kernel(100, 10))
    ctrl = _Script([6, 0, 0, 7] * 3)
    m = MT.metrics(S.rollout(env, ctrl, episodes=5, steps=12, seed=0))
    assert m.declarations == 15 and m.steps_per_declaration == 4
    assert m.volume_per_declaration == 2 and m.informative_uses == 30


# ---------------------------------------------------------------------------------------------
# environment checks and the CLI


def test_truth_must_match_the_planning_instruments(default_model, default_mission):
    text = default_mission.text.replace('observes = ["o7", "o8"]', 'observes = ["o7", "o9"]')
    other = M.loads(text, source="other.toml")
    with pytest.raises(InputError, match="other.toml: instrument 3"):
        S.environment(default_model, default_mission, truth=other)
    with pytest.raises(InputError, match="tabular"):
        S.environment(default_model, default_mission, truth=M.load("tiger"))


def test_tiger_runs_on_its_tables(tiger_model, tiger_mission):
    from lifedet import solvers

    pol = solvers.run(tiger_model, "sarsop", precision=1e-4).to_policy(tiger_model, tiger_mission)
    env = S.environment(tiger_model, tiger_mission)
    assert isinstance(env.sampler, TN.ModelTables)
    m = S.simulate(env, S.PolicyController(pol), episodes=500, steps=50, seed=0)
    assert m.declarations > 0 and m.fnr.value < 0.2
    assert_same(S.rollout(env, S.PolicyController(pol), episodes=20, steps=50, seed=1),
                S.rollout_reference(env, S.PolicyController(pol), episodes=20, steps=50, seed=1))


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory, policy_072):
    p = tmp_path_factory.mktemp("sim") / "policy.npz"
    policy_072.save(p)
    return p


def test_cli_simulate_json(policy_file, capsys):
    assert main(["simulate", str(policy_file), "--episodes", "200", "--steps", "50", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("fnr", "fpr", "paper_fnr", "paper_fpr", "declarations_per_episode",
                "steps_per_declaration", "volume_per_declaration", "zero_likelihood",
                "impossible_under_truth", "confusion", "seed", "truth"):
        assert key in out
    assert out["episodes"] == 200 and out["lambda"] == 0.72
    assert main(["simulate", str(policy_file), "--episodes", "200", "--steps", "50", "--json",
                 "--truth", "orbilander-authors-testnet", "--accumulation-rate", "0.1"]) == 0
    res = capsys.readouterr()
    out2 = json.loads(res.out)
    assert out2["zero_likelihood"] > 0 and out2["accumulation_rate"] == 0.1
    # the authors' test network belongs to orbilander-authors, the policy to orbilander: said
    assert ("warning: --truth orbilander-authors-testnet: 'orbilander-authors-testnet' is the evaluation "
            "network of mission 'orbilander-authors'" in res.err and "not of 'orbilander'" in res.err), res.err


def test_cli_simulate_truth_of_the_planning_mission_is_not_flagged(authors_model, capsys):
    """The test network with its own planning mission, or a truth that names no mission, is
    simulated without a word."""
    from lifedet.cli.simulate import truth_owner

    assert main(["simulate", "--conops", "--mission", "orbilander-authors", "--truth",
                 "orbilander-authors-testnet", "--episodes", "20", "--steps", "10"]) == 0
    assert "warning" not in capsys.readouterr().err
    assert main(["simulate", "--conops", "--truth", "orbilander-authors", "--episodes", "20", "--steps", "10"]) == 0
    assert "warning" not in capsys.readouterr().err
    assert truth_owner("orbilander-authors-testnet") == "orbilander-authors"
    assert truth_owner("orbilander") is None and truth_owner("-testnet") is None


def test_cli_simulate_conops_text(capsys):
    assert main(["simulate", "--conops", "--conops-variant", "authors", "--t-biotic", "0.95",
                 "--t-abiotic", "0.05", "--episodes", "100", "--steps", "40"]) == 0
    out = capsys.readouterr().out
    assert "authors' code" in out and "FNR pooled" in out and "FNR paper" in out


@pytest.mark.parametrize("argv, message", [
    (["simulate", "nope.npz"], "nope.npz: file not found"),
    (["simulate", "--conops", "--episodes", "0"], "--episodes"),
    (["simulate", "--conops", "--t-biotic", "1.5"], "--t-biotic"),
    (["simulate", "--conops", "--t-biotic", "0.2", "--t-abiotic", "0.3"], "--t-abiotic"),
    (["simulate", "--conops", "--accumulation-rate", "0"], "--accumulation-rate"),
    (["simulate", "--conops", "--truth", "tiger"], "tiger"),
    (["simulate", "--conops", "--truth", "no-such-mission"], "--truth"),
    (["simulate"], "expected either POLICY.npz or --conops"),
    (["simulate", "--conops", "--mission", "tiger"], "ConOps needs a bayesnet"),
])
def test_cli_simulate_bad_input(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_cli_simulate_bad_files(tmp_path, policy_file, capsys):
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.ones(3))
    assert main(["simulate", str(foreign)]) == 2
    assert "missing array" in capsys.readouterr().err
    assert main(["simulate", str(policy_file), "--conops"]) == 2
    assert main(["simulate", str(policy_file), "--t-biotic", "0.9"]) == 2
    assert "only applies with --conops" in capsys.readouterr().err
    assert main(["simulate", str(policy_file), "--mission", "orbilander-authors"]) == 2
    assert "fingerprint mismatch" in capsys.readouterr().err


def test_action_kinds_cover_every_action(default_model):
    assert {int(k) for k in default_model.kind} == {ActionKind.INSTRUMENT, ActionKind.ACCUMULATE,
                                                     ActionKind.DECLARE}
