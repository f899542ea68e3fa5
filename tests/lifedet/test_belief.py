"""lifedet.belief: the log-odds update against the probability-space Bayes rule and exact
rationals, the zero-likelihood rules, and the rule read from the mission."""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lifedet import belief as B
from lifedet import mission as M
from lifedet import simulate as S
from lifedet.conops import conops
from lifedet.model import build_model

PRIOR_B = 0.1
PRIOR_L = math.log(0.1 / 0.9)


def test_logit_expit_round_trip_and_ends():
    b = np.array([1e-12, 0.1, 0.5, 0.9, 1 - 1e-12])
    assert np.allclose(B.expit(B.logit(b)), b, rtol=1e-12, atol=0)
    assert B.logit(0.0) == -math.inf and B.logit(1.0) == math.inf
    assert B.expit(-math.inf) == 0.0 and B.expit(math.inf) == 1.0
    assert B.logit(np.array([0.0, 1.0])).tolist() == [-math.inf, math.inf]
    assert B.prior_logodds(np.array([0.9, 0.1])) == pytest.approx(PRIOR_L, abs=0)


def test_exact_update_by_hand():
    # b = 1/10, P(o|0) = 1/2, P(o|1) = 1/4: posterior (1/40) / (9/20 + 1/40) = 1/19
    assert B.exact_update(Fraction(1, 10), Fraction(1, 2), Fraction(1, 4)) == Fraction(1, 19)
    assert B.exact_update(Fraction(1), Fraction(1, 2), Fraction(0)) is None  # impossible under b


def test_log_odds_update_equals_bayes_rule_on_every_hrms_outcome(default_model):
    lik = default_model.obs[0]  # HRMS, 5750 outcomes
    llr = B.log_likelihood_ratio(lik)
    for b in (1e-6, 0.1, 0.5, 0.93, 1 - 1e-9):
        l = np.full(len(lik), B.logit(b))
        l2, b2, zero = B.update(l, np.full(len(lik), b), llr, "keep_belief", PRIOR_L, PRIOR_B)
        post, z2 = B.bayes_update(np.array([1 - b, b]), lik)
        assert np.array_equal(zero, z2)
        ok = ~zero
        assert np.allclose(b2[ok], post[ok, 1], rtol=1e-12, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(b=st.floats(0.0, 1.0), l0=st.floats(0.0, 1.0), l1=st.floats(0.0, 1.0),
       rule=st.sampled_from(B.ZERO_LIKELIHOOD_RULES))
def test_vector_and_scalar_update_agree_and_match_exact(b, l0, l1, rule):
    l = B.logit(b)
    llr = float(B.log_likelihood_ratio(np.array([[l0, l1]]))[0])
    lv, bv, zv = B.update(np.array([l]), np.array([b]), np.array([llr]), rule, PRIOR_L, PRIOR_B)
    ls, bs, zs = B.update_one(l, b, llr, rule, PRIOR_L, PRIOR_B)
    assert bool(zv[0]) == zs
    assert (lv[0] == ls or (math.isnan(lv[0]) and math.isnan(ls))) and bv[0] == bs
    exact = B.exact_update(Fraction(b), Fraction(l0), Fraction(l1))
    assert zs == (exact is None)  # zero exactly when the outcome has probability 0 under b
    if exact is None:
        assert (ls, bs) == ((l, b) if rule == "keep_belief" else (PRIOR_L, PRIOR_B))
    else:
        assert bs == pytest.approx(float(exact), rel=1e-9, abs=1e-300)


def test_groups_preserve_probabilities_and_posteriors(default_model):
    for a in default_model.instruments:
        lik = default_model.obs[a]
        g = B.group_outcomes(lik)
        for b in (0.0, 0.1, 0.7, 1.0):
            assert B.group_probabilities(b, g.lik).sum() == pytest.approx(1.0, abs=1e-12)
            post = B.posteriors(b, g.llr)
            rep = lik[g.representative]
            for k in range(0, len(g.llr), max(1, len(g.llr) // 17)):
                e = B.exact_update(Fraction(b), Fraction(rep[k, 0]), Fraction(rep[k, 1]))
                if e is not None:  # a certain belief stays certain; else Bayes' rule
                    assert post[k] == pytest.approx(float(e), rel=1e-9, abs=1e-12)


def test_zero_likelihood_rule_is_read_from_the_mission(default_mission, default_model):
    """Against the authors' test network the SMS gives outcomes impossible under the model:
    `keep_belief` leaves the belief there, `reset_prior` returns it to the prior."""
    text = default_mission.text.replace('zero_likelihood = "keep_belief"', 'zero_likelihood = "reset_prior"')
    assert text != default_mission.text
    reset = M.loads(text)
    truth = M.load("orbilander-authors-testnet")
    out = {}
    for mission in (default_mission, reset):
        model = build_model(mission)
        assert model.zero_likelihood == mission.choices.zero_likelihood
        env = S.environment(model, mission, truth=truth)
        r = S.rollout(env, conops(model, "algorithm1"), episodes=300, steps=120, seed=4, trace=True)
        out[model.zero_likelihood] = r
    for rule, r in out.items():
        tr = r.trace
        assert r.zero_likelihood.sum() > 0
        # a zero-likelihood step: belief before == belief after (keep) or the prior (reset)
        hits = 0
        for t in range(tr["action"].shape[0] - 1):
            a, o = tr["action"][t], tr["outcome"][t]
            m = (o >= 0)
            if not m.any():
                continue
            lik, use = default_model.obs, default_model.use
            for n in np.flatnonzero(m)[:50]:
                p = (1 - tr["belief"][t, n]) * lik[a[n]][o[n], 0] + tr["belief"][t, n] * lik[a[n]][o[n], 1]
                if p == 0 and tr["volume"][t + 1, n] == tr["volume"][t, n] - use[a[n]]:
                    hits += 1
                    want = tr["belief"][t, n] if rule == "keep_belief" else PRIOR_B
                    assert tr["belief"][t + 1, n] == want
            if hits > 20:
                break
        assert hits > 0
    assert B.ZERO_LIKELIHOOD_RULES == ("keep_belief", "reset_prior")


def test_expit_is_scipys_to_the_bit_on_every_belief_the_committed_policies_visit(monkeypatch, default_model,
                                                                                   default_mission):
    """`belief.expit` computes short arrays with the C library's exp (no scipy import for
    `solve`); scipy's ufunc is the reference. Every log-odds the solver and the simulator pass
    to it — solving at λ 0.72 and rolling out both committed policies — gives scipy's bits,
    and so do extreme and random values."""
    from pathlib import Path

    from scipy.special import expit as scipy_expit

    from lifedet import solvers
    from lifedet.policy import AlphaVectorPolicy

    seen: list[np.ndarray] = []
    plain = B.expit

    def spy(l):
        seen.append(np.array(l, dtype=float).ravel())
        return plain(l)

    monkeypatch.setattr(B, "expit", spy)
    solvers.run(default_model, "sarsop", precision=1e-3, timeout=60)
    root = Path(__file__).resolve().parents[2] / "reports" / "policies"
    for lam in ("0.72", "0.935"):
        env = S.environment(default_model, default_mission)
        S.simulate(env, S.PolicyController(AlphaVectorPolicy.load(root / f"orbilander-lambda-{lam}.npz")),
                   episodes=300, steps=200, seed=0)
    monkeypatch.setattr(B, "expit", plain)
    rng = np.random.default_rng(0)
    extremes = np.array([0.0, -0.0, np.inf, -np.inf, 709.78, -709.78, 709.79, -709.79, 745.0, -746.0, 5e-324])
    values = np.concatenate(seen + [extremes, rng.normal(0, 40, 50_000)])
    assert len(values) > 100_000
    step = B.SCIPY_FROM - 1
    for a in range(0, len(values), step):  # the short-array path
        chunk = values[a:a + step]
        assert np.array_equal(B.expit(chunk), scipy_expit(chunk))
    assert all(B.expit(v) == scipy_expit(v) for v in values[:2000].tolist())  # scalars
