"""The MOMDP arrays: accumulation kernels, rewards, transitions and feasibility against
docs/model.md §6–§7; the Bayes update against hand arithmetic and property tests;
the fingerprint; outcome grouping."""
from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy import stats

from lifedet import mission as M
from lifedet.belief import bayes_update, group_outcomes, log_likelihood_ratio, outcome_probabilities
from lifedet.model import ActionKind, accumulation_kernel, build_model, fingerprint

# docs/model.md §6, printed to 6 decimals
MU3 = [0.036311, 0.110302, 0.214839, 0.268301, 0.214839, 0.110302, 0.036311, 0.007664, 0.001037,
       0.000090, 0.000005]
MU3_NEAR = {97: [0.057659, 0.175151, 0.341148, 0.426042], 98: [0.100458, 0.305164, 0.594378],
            99: [0.247664, 0.752336], 100: [1.0]}
MU10 = [0.010993, 0.016075, 0.022584, 0.030485, 0.039537, 0.049267, 0.058983, 0.067847, 0.074982,
        0.079619, 0.081227, 0.079619, 0.074982, 0.067847, 0.058983, 0.049267, 0.039537, 0.030485,
        0.022584, 0.016075, 0.010993, 0.007223, 0.004560, 0.002766, 0.001612, 0.000902]
PRINTED = 1e-6
NAMES = ("HRMS", "SMS", "uCE-LIF", "ESA", "Microscope", "Nanopore", "accumulate",
         "declare-abiotic", "declare-biotic")
USES = [1, 6, 1, 3, 1, 89, 0, 0, 0]


@pytest.fixture(scope="module")
def fast_model(default_mission, default_model):
    """μ = 10 units (rate 0.1 of capacity), everything else as the default."""
    m = default_mission.with_overrides(accumulation_rate=0.1)
    return build_model(m, likelihoods=default_model.likelihoods)


def models(default_model, authors_model):
    return {"default": default_model, "authors": authors_model}


# ---------------------------------------------------------------------------------------------
# accumulation kernel


def test_kernel_mu3_far_from_capacity(default_model):
    K = default_model.acc_kernel.dense()
    assert K.shape == (101, 101)
    for v in (0, 1, 30, 60, 89):
        np.testing.assert_allclose(K[v, v:v + 11], MU3, rtol=0, atol=PRINTED, err_msg=f"v={v}")
        assert K[v, v + 11:].sum() < 1e-6  # "tail beyond 11 is below 1e-6"
    assert float(K[0] @ np.arange(101)) == pytest.approx(3.0364, abs=5e-5)


@pytest.mark.parametrize("v", [97, 98, 99, 100])
def test_kernel_mu3_near_capacity(default_model, v):
    row = default_model.acc_kernel.dense()[v]
    np.testing.assert_allclose(row[v:], MU3_NEAR[v], rtol=0, atol=PRINTED)
    assert row[:v].sum() == 0.0  # the volume never decreases by accumulating


def test_kernel_mu10(fast_model):
    K = fast_model.acc_kernel.dense()
    for v in (0, 25, 50):
        np.testing.assert_allclose(K[v, v:v + 26], MU10, rtol=0, atol=PRINTED, err_msg=f"v={v}")
    assert float(K[0] @ np.arange(101)) == pytest.approx(10.2226, abs=5e-5)
    assert K[100, 100] == 1.0


def test_kernel_mu10_near_capacity_is_truncated_not_clipped(fast_model):
    """Near a full chamber the Normal(10, 5) density at integers 0..V−v is renormalised; the
    overflowing mass is removed, not piled onto V (scipy density, independent of lifedet)."""
    K = fast_model.acc_kernel.dense()
    for v in range(85, 101):
        w = stats.norm.pdf(np.arange(0, 101 - v), 10.0, 5.0)
        np.testing.assert_allclose(K[v, v:], w / w.sum(), rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("which", ["default", "fast"])
def test_kernel_rows_are_distributions(which, default_model, fast_model):
    K = (default_model if which == "default" else fast_model).acc_kernel.dense()
    assert np.all(K >= 0)
    np.testing.assert_allclose(K.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.all(np.tril(K, -1) == 0)


def test_kernel_deterministic_rule():
    K = accumulation_kernel(10, 0.3, 0.0, "deterministic").dense()
    want = np.zeros((11, 11))
    for x in range(11):
        want[x, min(x + 3, 10)] = 1.0
    np.testing.assert_array_equal(K, want)


# ---------------------------------------------------------------------------------------------
# actions, transitions, feasibility


def test_action_layout(default_model):
    m = default_model
    assert m.action_names == NAMES and m.n_actions == 9
    assert m.use.tolist() == USES
    assert m.kind.tolist() == [ActionKind.INSTRUMENT] * 6 + [ActionKind.ACCUMULATE] + \
        [ActionKind.DECLARE] * 2
    assert m.declares.tolist() == [-1] * 7 + [0, 1]
    assert m.accumulate == 6 and m.instruments.tolist() == [0, 1, 2, 3, 4, 5]
    assert m.n_volumes == 101 and m.capacity == 100 and m.n_hidden == 2
    assert m.discount == 0.9 and m.prior.tolist() == [0.9, 0.1] and m.declaration == "terminal"
    assert m.action_index("ESA") == 3
    with pytest.raises(KeyError):
        m.action_index("telescope")


@pytest.mark.parametrize("which", ["default", "authors"])
def test_transitions_and_feasibility(which, default_model, authors_model):
    m = models(default_model, authors_model)[which]
    for a in range(9):
        for x in range(101):
            u = USES[a]
            if a < 6:
                assert m.next_volume[a, x] == max(x - u, 0)
                assert m.feasible[a, x] == (x >= u)
            elif a == 6:
                assert m.next_volume[a, x] == -1 and m.feasible[a, x]
            else:
                assert m.next_volume[a, x] == x and m.feasible[a, x]


def test_outcome_table_uninformative_cases(default_model, authors_model):
    one = np.ones((1, 2))
    np.testing.assert_array_equal(default_model.outcome_table(1, 5), one)  # SMS infeasible at 5
    assert default_model.outcome_table(1, 6) is default_model.obs[1]
    np.testing.assert_array_equal(authors_model.outcome_table(1, 11), one)  # post-volume rule
    assert authors_model.outcome_table(1, 12) is authors_model.obs[1]
    for a in (6, 7, 8):
        np.testing.assert_array_equal(default_model.outcome_table(a, 50), one)
    assert default_model.outcome_label(0, ((12 * 5 + 2) * 5 + 3) * 10 + 4) == \
        "o5=12, o7=2, o8=3, o10=4"


# ---------------------------------------------------------------------------------------------
# rewards (§7)


def expected_rewards(lam: float, tau: float) -> np.ndarray:
    R = np.empty((9, 101, 2))
    for a in range(9):
        for x in range(101):
            for y in range(2):
                if a == 7:
                    R[a, x, y] = -tau * lam if y == 0 else -lam
                elif a == 8:
                    R[a, x, y] = 0.0 if y == 1 else -lam
                elif x < USES[a]:
                    R[a, x, y] = -10000.0
                else:
                    R[a, x, y] = -(1.0 - lam) * x / 100
    return R


def test_rewards_default(default_model):
    np.testing.assert_allclose(default_model.reward, expected_rewards(0.72, 0.0), rtol=0,
                               atol=1e-15)
    # spot values written out
    assert default_model.reward[7, 40].tolist() == [0.0, -0.72]
    assert default_model.reward[8, 40].tolist() == [-0.72, 0.0]
    assert default_model.reward[0, 50, 1] == pytest.approx(-0.14, abs=1e-15)
    assert default_model.reward[6, 0].tolist() == [0.0, 0.0]  # accumulate from empty is free
    assert default_model.reward[5, 88].tolist() == [-10000.0, -10000.0]
    assert default_model.reward[5, 89, 0] == pytest.approx(-0.28 * 0.89, abs=1e-15)


def test_rewards_with_lambda_and_tau(default_mission, default_model):
    m = default_mission.with_overrides(lam=0.935, tau=0.5)
    model = build_model(m, likelihoods=default_model.likelihoods)
    np.testing.assert_allclose(model.reward, expected_rewards(0.935, 0.5), rtol=0, atol=1e-15)
    assert model.reward[7, 3, 0] == pytest.approx(-0.4675, abs=1e-15)


# ---------------------------------------------------------------------------------------------
# Bayes update by hand


def test_bayes_update_microscope_by_hand(default_model):
    """Membrane and autofluorescence both seen: P(o|abiotic) = 0.05·0.05 = 0.0025,
    P(o|biotic) = 0.8·0.9 = 0.72; from P(biotic) = 0.1:
    0.1·0.72 / (0.1·0.72 + 0.9·0.0025) = 0.072 / 0.07425 = 32/33."""
    lik = default_model.obs[4]
    np.testing.assert_allclose(lik[3], [0.0025, 0.72], rtol=0, atol=1e-15)
    post, zero = bayes_update(np.array([0.9, 0.1]), lik[3])
    assert not zero
    np.testing.assert_allclose(post, [1 / 33, 32 / 33], rtol=0, atol=1e-15)


def test_bayes_update_hrms_by_hand(default_model, reference_tables):
    """HRMS outcome o5 = 12, o7 = 2, o8 = 3, o10 = 3 (0-based bins), default (intended) model.
    P(o|y) = P(o5=12|y) · P(o7=2|y) · Σ_o4 P(o4|y) P(o8=3|o4, o5=12) · P(o10=3|o5=12), with
    P(o7=2|y) = Σ_o2 P(o2|y) P(o7=2|o2)."""
    t = reference_tables["version_A"]
    o5, o2, o4, o7, o8i, o10 = (t[k] for k in ("o5", "o2", "o4", "o7", "o8_intended[o4][o5][o8]",
                                                "o10"))
    lik = []
    for y in (0, 1):
        p5 = o5[y][12]
        p7 = o2[y][0] * o7[0][2] + o2[y][1] * o7[1][2]
        p8 = o4[y][0] * o8i[0][12][3] + o4[y][1] * o8i[1][12][3]
        p10 = o10[12][3]
        lik.append(p5 * p7 * p8 * p10)
    # the printed factors of §4.4, as a sanity check of the arithmetic
    assert o5[0][12] == pytest.approx(0.000302966, rel=1e-5)
    assert o5[1][12] == pytest.approx(0.0379447, rel=1e-5)
    assert o10[12][3] == pytest.approx(0.274616, rel=1e-5)
    want_bio = 0.1 * lik[1] / (0.1 * lik[1] + 0.9 * lik[0])
    k = ((12 * 5 + 2) * 5 + 3) * 10 + 3
    np.testing.assert_allclose(default_model.obs[0][k], lik, rtol=1e-12)
    post, zero = bayes_update(np.array([0.9, 0.1]), default_model.obs[0][k])
    assert not zero
    assert post[1] == pytest.approx(want_bio, rel=1e-12)
    assert post[0] == pytest.approx(1 - want_bio, rel=1e-12)
    assert 0.9 < want_bio < 0.99  # the outcome is strong evidence of life


def test_bayes_update_vectorised(default_model):
    rng = np.random.default_rng(7)
    p = rng.random(13)
    beliefs = np.stack([1 - p, p], axis=1)
    lik = default_model.obs[1]  # SMS, 230 outcomes, some impossible under one class
    post, zero = bayes_update(beliefs[:, None, :], lik[None, :, :])
    assert post.shape == (13, 230, 2) and zero.shape == (13, 230)
    for i in range(13):
        for k in range(230):
            b0, b1 = beliefs[i]
            l0, l1 = lik[k]
            z = b0 * l0 + b1 * l1
            if z == 0:
                assert zero[i, k] and post[i, k].tolist() == [b0, b1]
            else:
                assert not zero[i, k]
                assert abs(post[i, k, 1] - b1 * l1 / z) < 1e-14
                assert abs(post[i, k, 0] - b0 * l0 / z) < 1e-14
    # a single belief against a whole table broadcasts too
    post1, zero1 = bayes_update(beliefs[3], lik)
    np.testing.assert_array_equal(post1, post[3])
    np.testing.assert_array_equal(zero1, zero[3])


def test_zero_likelihood_outcome_keeps_belief_and_is_flagged(default_model):
    hrms = default_model.obs[0]
    # o10 bin 0 has probability 0 under every o5 (Beta(3, b) vanishes at 0): impossible outcome
    k = ((5 * 5 + 1) * 5 + 2) * 10 + 0
    assert hrms[k].tolist() == [0.0, 0.0]
    b = np.array([0.7, 0.3])
    post, zero = bayes_update(b, hrms[k])
    assert zero and post.tolist() == [0.7, 0.3]
    # possible only if biotic (o5 = 22), but the belief is certain of abiotic
    sms = default_model.obs[1]
    k = 22 * 10 + 4
    assert sms[k, 0] == 0.0 and sms[k, 1] > 0
    post, zero = bayes_update(np.array([1.0, 0.0]), sms[k])
    assert zero and post.tolist() == [1.0, 0.0]
    post, zero = bayes_update(np.array([0.9, 0.1]), sms[k])
    assert not zero and post.tolist() == [0.0, 1.0]
    # flags are per outcome in a batch
    post, zero = bayes_update(np.array([[1.0, 0.0], [0.5, 0.5]]), sms[[k, k]])
    assert zero.tolist() == [True, False]
    assert post.tolist() == [[1.0, 0.0], [0.0, 1.0]]


def test_outcome_probabilities(default_model):
    lik = default_model.obs[4]
    p = outcome_probabilities(np.array([0.9, 0.1]), lik)
    np.testing.assert_allclose(p, [0.9 * 0.9025 + 0.1 * 0.02, 0.9 * 0.0475 + 0.1 * 0.18,
                                   0.9 * 0.0475 + 0.1 * 0.08, 0.9 * 0.0025 + 0.1 * 0.72],
                               rtol=0, atol=1e-15)
    for a in default_model.instruments:
        pb = outcome_probabilities(np.array([[0.3, 0.7], [1.0, 0.0]]), default_model.obs[a])
        np.testing.assert_allclose(pb.sum(axis=1), 1.0, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# property tests

belief_p = st.floats(0.0, 1.0, allow_nan=False)
which_model = st.sampled_from(["default", "authors"])


@st.composite
def outcome(draw, n_out=(5750, 230, 230, 25, 4, 2)):
    a = draw(st.integers(0, 5))
    return a, draw(st.integers(0, n_out[a] - 1))


@settings(max_examples=100, deadline=None)
@given(which=which_model, p=belief_p, ak=outcome())
def test_posterior_stays_in_simplex(default_model, authors_model, which, p, ak):
    m = models(default_model, authors_model)[which]
    a, k = ak
    post, zero = bayes_update(np.array([1 - p, p]), m.obs[a][k])
    assert np.all(post >= 0)
    assert abs(post.sum() - 1.0) <= 1e-12
    assert bool(zero) == (((1 - p) * m.obs[a][k, 0] + p * m.obs[a][k, 1]) == 0)


def _sequential(b, liks):
    for lik in liks:
        b, _ = bayes_update(b, lik)
    return b


@settings(max_examples=60, deadline=None)
@given(which=which_model, p=st.floats(0.001, 0.999), seq=st.lists(outcome(), min_size=2,
                                                                   max_size=6),
       data=st.data())
def test_update_order_does_not_matter(default_model, authors_model, which, p, seq, data):
    m = models(default_model, authors_model)[which]
    # map each drawn index onto an outcome that is possible under some class
    possible = [np.flatnonzero((m.obs[a] > 0).any(axis=1)) for a in range(6)]
    liks = [m.obs[a][possible[a][k % len(possible[a])]] for a, k in seq]
    b = np.array([1 - p, p])
    joint = b * np.prod(liks, axis=0)
    assume(joint.sum() > 0)  # a consistent sequence (some class can produce all of it)
    perm = data.draw(st.permutations(liks))
    one, other = _sequential(b, liks), _sequential(b, perm)
    np.testing.assert_allclose(one, other, rtol=0, atol=1e-12)
    # and both equal the batch posterior ∝ b · Π P(o_i | y)
    np.testing.assert_allclose(one, joint / joint.sum(), rtol=0, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(which=which_model, p=st.floats(1e-6, 1 - 1e-6), ak=outcome())
def test_log_odds_addition_agrees(default_model, authors_model, which, p, ak):
    m = models(default_model, authors_model)[which]
    a, k = ak
    all_llr = log_likelihood_ratio(m.obs[a])
    finite = np.flatnonzero(np.isfinite(all_llr))  # outcomes possible under both classes
    k = finite[k % len(finite)]
    llr = all_llr[k]
    logit = math.log(p / (1 - p)) + llr
    post, zero = bayes_update(np.array([1 - p, p]), m.obs[a][k])
    assert not zero
    assert post[1] == pytest.approx(1 / (1 + math.exp(-logit)), rel=1e-9, abs=1e-300)


def test_log_likelihood_ratio_special_values():
    llr = log_likelihood_ratio(np.array([[0.2, 0.4], [0.0, 0.3], [0.3, 0.0], [0.0, 0.0]]))
    assert llr[0] == pytest.approx(math.log(2), abs=1e-15)
    assert llr[1] == math.inf and llr[2] == -math.inf and math.isnan(llr[3])


# ---------------------------------------------------------------------------------------------
# fingerprint


def test_fingerprint_is_sha256_hex(default_model):
    assert re.fullmatch(r"[0-9a-f]{64}", default_model.fingerprint)
    assert fingerprint(default_model) == default_model.fingerprint


def test_fingerprint_same_for_separate_builds_and_comments(default_mission, default_model):
    fresh = build_model(M.load())  # a separate build, pgmpy inference included
    assert fresh is not default_model and fresh.obs[0] is not default_model.obs[0]
    assert fresh.fingerprint == default_model.fingerprint
    lines = default_mission.text.splitlines()
    i = next(n for n, ln in enumerate(lines) if ln.startswith("[nodes.o5]"))
    lines.insert(i, "# a comment added by a reviewer")
    lines[0] += "  (edited)"
    commented = M.loads("\n".join(lines) + "\n# trailing comment\n")
    assert commented.text != default_mission.text
    assert build_model(commented).fingerprint == default_model.fingerprint


def test_fingerprint_changes_with_the_decision_problem(default_mission, default_model,
                                                       fast_model):
    fps = {default_model.fingerprint, fast_model.fingerprint}
    lam = build_model(default_mission.with_overrides(lam=0.8), likelihoods=default_model.likelihoods)
    tau = build_model(default_mission.with_overrides(tau=0.1), likelihoods=default_model.likelihoods)
    fps |= {lam.fingerprint, tau.fingerprint}
    assert len(fps) == 4
    # a tiny but real change in one likelihood
    obs = list(default_model.obs)
    obs[4] = obs[4] * np.array([1.0, 1.0 + 1e-9])
    assert dataclasses.replace(default_model, obs=tuple(obs)).fingerprint != default_model.fingerprint


def test_fingerprint_ignores_labels(default_model):
    renamed = dataclasses.replace(default_model, name="other",
                                  action_names=tuple(n.upper() for n in default_model.action_names))
    assert renamed.fingerprint == default_model.fingerprint


def _ulp(a: np.ndarray, direction: float) -> np.ndarray:
    return np.where(a != 0, np.nextafter(a, direction), 0.0)


@pytest.mark.parametrize("direction", [math.inf, -math.inf])
def test_fingerprint_ignores_last_bit_of_likelihoods_and_rewards(default_model, direction):
    """Last-bit differences (another pgmpy or scipy) must not change the fingerprint."""
    m = default_model
    perturbed = dataclasses.replace(
        m, obs=tuple(None if o is None else _ulp(o, direction) for o in m.obs),
        reward=_ulp(m.reward, direction), prior=_ulp(m.prior, direction))
    assert not np.array_equal(perturbed.obs[0], m.obs[0])
    assert perturbed.fingerprint == m.fingerprint


@pytest.mark.parametrize("direction", [math.inf, -math.inf])
def test_fingerprint_ignores_last_bit_of_kernel(default_model, direction):
    """A last-bit difference in `exp` or in a sum between numpy builds or CPUs (the kernel's
    base weights and row normalisers) must not change the fingerprint ("identical across runs
    and machines")."""
    m = default_model
    k = m.acc_kernel
    kp = dataclasses.replace(k, base=_ulp(k.base, direction), norm=_ulp(k.norm, direction))
    assert not np.array_equal(kp.dense(), k.dense())
    perturbed = dataclasses.replace(m, acc_kernel=kp)
    assert perturbed.fingerprint == m.fingerprint


def test_fingerprint_ignores_flush_to_zero_of_subnormals(default_model):
    """A process with flush-to-zero enabled (some BLAS / -ffast-math libraries set it) computes
    the kernel's subnormal tail as exact zeros; the model is the same decision problem. (The
    explicit support keeps subnormals out of the kernel; the fingerprint's canonical text of
    the kernel is that of its dense matrix with subnormals flushed.)"""
    from lifedet.model import _canon, _kernel_chunks

    K = default_model.acc_kernel.dense()
    ftz = np.where(np.abs(K) < np.finfo(float).tiny, 0.0, K)
    assert b"".join(_kernel_chunks(default_model.acc_kernel)) == _canon(ftz)


# ---------------------------------------------------------------------------------------------
# outcome groups


def test_group_outcomes_by_hand():
    lik = np.array([[0.1, 0.2], [0.2, 0.4], [0.3, 0.0], [0.0, 0.0], [0.4, 0.4]])
    g = group_outcomes(lik)
    assert g.llr[0] == -math.inf
    assert g.llr[1] == pytest.approx(0.0, abs=1e-15)
    assert g.llr[2] == pytest.approx(math.log(2), abs=1e-12)
    np.testing.assert_allclose(g.lik, [[0.3, 0.0], [0.4, 0.4], [0.3, 0.6]], rtol=0, atol=1e-15)
    assert sorted(g.representative.tolist()) == [0, 2, 4] or \
        sorted(g.representative.tolist()) == [1, 2, 4]
    assert g.finite.tolist() == [False, True, True]


def _group_of(g, llr_k: float) -> int:
    if math.isinf(llr_k):
        idx = np.flatnonzero(g.llr == llr_k)
        assert len(idx) == 1
        return int(idx[0])
    d = np.abs(np.where(np.isfinite(g.llr), g.llr, np.inf) - llr_k)
    j = int(np.argmin(d))
    assert d[j] < 1e-9
    return j


@pytest.mark.parametrize("which", ["default", "authors"])
def test_group_outcomes_preserve_totals_and_posteriors(which, default_model, authors_model):
    m = models(default_model, authors_model)[which]
    beliefs = np.array([[0.9, 0.1], [0.5, 0.5], [0.01, 0.99]])
    for a in m.instruments:
        lik = m.obs[a]
        g = group_outcomes(lik)
        assert np.all(np.diff(g.llr) > 0)  # distinct, sorted
        assert len(g.llr) <= lik.shape[0]
        np.testing.assert_allclose(g.lik.sum(axis=0), lik.sum(axis=0), rtol=0, atol=1e-12)
        keep = np.flatnonzero((lik > 0).any(axis=1))
        with np.errstate(divide="ignore"):
            llr = np.log(lik[keep, 1]) - np.log(lik[keep, 0])
        members = np.array([_group_of(g, v) for v in llr])
        sums = np.zeros_like(g.lik)
        np.add.at(sums, members, lik[keep])
        np.testing.assert_allclose(sums, g.lik, rtol=1e-12, atol=1e-300)
        for j, r in enumerate(g.representative):
            assert members[np.searchsorted(keep, r)] == j
        post_o, _ = bayes_update(beliefs[:, None, :], lik[keep][None])
        post_g, _ = bayes_update(beliefs[:, None, :], g.lik[members][None])
        np.testing.assert_allclose(post_o, post_g, rtol=0, atol=1e-9)
