"""The ConOps baseline (lifedet/conops.py): Algorithm 1 and the authors' coded variant, step by
step on scripted outcome sequences, and the vectorised controllers against their scalar twins."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lifedet import mission as M
from lifedet import simulate as S
from lifedet.belief import bayes_update, log_likelihood_ratio
from lifedet.conops import AuthorsScalar, conops
from lifedet.errors import InputError
from lifedet.model import deterministic_kernel

HRMS, SMS, UCE, ESA, MIC, NANO, ACC, DA, DB = range(9)


class ScriptedSampler:
    """Outcomes from fixed per-instrument queues (one episode), instead of random draws."""

    n_slots = 1
    label = "script"
    prior = np.array([0.9, 0.1])

    def __init__(self, outcomes: dict[int, list[int]]):
        self.queue = {i: list(v) for i, v in outcomes.items()}

    def sample(self, i, y, u):
        return np.array([self.queue[i].pop(0) for _ in range(len(y))], dtype=np.int64)

    def sample_one(self, i, y, u):
        return self.queue[i].pop(0)


def _deterministic(model, step: int):
    return deterministic_kernel(model.capacity, step)


def _neutral(model, a: int) -> int:
    """An outcome of instrument a with the smallest |log-likelihood ratio|."""
    llr = log_likelihood_ratio(model.obs[a])
    llr = np.where(np.isfinite(llr), np.abs(llr), np.inf)
    return int(np.argmin(llr))


def _scripted_env(model, mission, outcomes, step):
    env = S.environment(model, mission, sampler=ScriptedSampler(outcomes))
    return replace(env, acc_kernel=_deterministic(model, step), truth_cdf=np.array([0.0, 1.0]))


def _beliefs(model, seq) -> list[float]:
    """P(biotic) after each (instrument, outcome) from the prior, by Bayes' rule in probability."""
    b, out = model.prior.copy(), []
    for a, k in seq:
        b, _ = bayes_update(b, model.obs[a][k])
        out.append(float(b[1]))
    return out


@pytest.fixture(scope="module")
def outcomes(default_model):
    m = default_model
    k_mod = int(np.flatnonzero((log_likelihood_ratio(m.obs[HRMS]) > 0.5)
                               & (log_likelihood_ratio(m.obs[HRMS]) < 3))[0])
    k_bio = 22 * 10 + 5  # SMS o5 = 22: impossible if abiotic
    k_abio = 0 * 10 + 5  # SMS o5 = 0: impossible if biotic
    assert m.obs[SMS][k_bio, 0] == 0 < m.obs[SMS][k_bio, 1]
    assert m.obs[SMS][k_abio, 1] == 0 < m.obs[SMS][k_abio, 0]
    return {"mod": k_mod, "bio": k_bio, "abio": k_abio,
            **{f"n{a}": _neutral(m, a) for a in (HRMS, SMS, UCE, ESA, MIC)}}


def _run(env, ctrl, steps):
    r1 = S.rollout(env, ctrl, episodes=1, steps=steps, seed=0, trace=True)
    return r1.trace


def test_algorithm1_step_by_step(default_model, default_mission, outcomes):
    o = outcomes
    script = {HRMS: [o["mod"], o["mod"], o["mod"], o[f"n{HRMS}"]],
              SMS: [o["bio"], o["abio"], o[f"n{SMS}"]], UCE: [o[f"n{UCE}"]], ESA: [o[f"n{ESA}"]],
              MIC: [o[f"n{MIC}"]]}
    ctrl = conops(default_model, "algorithm1", 0.999, 0.001)
    expected = ([ACC] * 10 + [HRMS, SMS, DB]  # accumulate 0 -> 100 by +10, run, certain biotic
                + [ACC, HRMS, SMS, DA]  # reset at 93: refill to full; certain abiotic
                + [ACC, HRMS, SMS, UCE, ESA, MIC]  # inconclusive: all five that fit (100 -> 88)
                + [ACC, ACC, HRMS])  # the nanopore (89) does not fit at 88: accumulate again
    volumes = [10 * i for i in range(10)] + [100, 99, 93] + [93, 100, 99, 93] + \
        [93, 100, 99, 93, 92, 89] + [88, 98, 100]
    for run in (S.rollout, S.rollout_reference):
        env = _scripted_env(default_model, default_mission, script, 10)
        tr = run(env, ctrl, episodes=1, steps=len(expected), seed=0, trace=True).trace
        assert tr["action"][:, 0].tolist() == expected
        assert tr["volume"][:, 0].tolist() == volumes
        b = tr["belief"][:, 0]
        assert b[11] == pytest.approx(_beliefs(default_model, [(HRMS, o["mod"])])[0], rel=1e-12)
        assert b[12] == 1.0 and b[13] == 0.1 and b[16] == 0.0
        inconclusive = _beliefs(default_model, [(HRMS, o["mod"]), (SMS, o[f"n{SMS}"]), (UCE, o[f"n{UCE}"]),
                                                (ESA, o[f"n{ESA}"]), (MIC, o[f"n{MIC}"])])
        assert all(0.001 < v < 0.999 for v in inconclusive)  # the script's premise
        np.testing.assert_allclose(b[19:24], inconclusive, rtol=1e-12)


def test_authors_variant_step_by_step(default_model, default_mission, outcomes):
    """12-unit refill, a1..a5 with the strict volume test, and the one-step-lagged belief."""
    o = outcomes
    script = {HRMS: [o["mod"], o[f"n{HRMS}"], o[f"n{HRMS}"]], SMS: [o["bio"], o[f"n{SMS}"]],
              UCE: [o[f"n{UCE}"], o[f"n{UCE}"]], ESA: [o[f"n{ESA}"]], MIC: []}
    ctrl = conops(default_model, "authors", 0.999, 0.001)
    assert ctrl.refill == 12
    expected = ([ACC] * 3 + [HRMS, SMS, UCE]  # refill to 15 >= 12; a1, a2, a3
                + [DB]  # declared on the lagged belief (after SMS); b was 1 already a step before
                + [ACC, HRMS, SMS, UCE, ESA]  # refill 7 -> 12; 12: a1..a4 (6 < 11, 1 < 5, 3 < 4)
                + [ACC, ACC, ACC, HRMS])  # the microscope needs 1 < 1: back to accumulation
    volumes = [0, 5, 10, 15, 14, 8, 7, 7, 12, 11, 5, 4, 1, 6, 11, 16]
    for run in (S.rollout, S.rollout_reference):
        env = _scripted_env(default_model, default_mission, script, 5)
        tr = run(env, ctrl, episodes=1, steps=len(expected), seed=0, trace=True).trace
        assert tr["action"][:, 0].tolist() == expected
        assert tr["volume"][:, 0].tolist() == volumes
        assert tr["belief"][5, 0] == 1.0  # certain at step 5, declared only at step 6 (the lag)


def test_authors_lag_after_accumulation(default_model):
    """Right after falling back to accumulation, the check reads the old sample's belief: a
    declaration can land on the freshly drawn sample (docs/model.md §8)."""
    c = conops(default_model, "authors", 0.6, 0.001)
    steps = [(12, 0.1, HRMS), (11, 0.1, SMS), (5, 0.2, UCE), (4, 0.3, ESA), (1, 0.7, ACC),
             (6, 0.1, DB), (6, 0.1, ACC)]
    one = c.scalar()
    assert isinstance(one, AuthorsScalar)
    st = c.begin(2)
    for x, b, a in steps:
        assert one.act(x, b) == a
        got = c.decide(st, np.array([x, x]), np.array([b, b]))
        assert got.tolist() == [a, a]


def test_authors_threshold_at_the_prior_declares_every_step(default_model, default_mission):
    env = S.environment(default_model, default_mission)
    m = S.simulate(env, conops(default_model, "authors", 0.999, 0.1), episodes=50, steps=30, seed=0)
    assert m.action_counts["declare-abiotic"] == 50 * 30
    a1 = S.simulate(env, conops(default_model, "algorithm1", 0.999, 0.1), episodes=50, steps=30, seed=0)
    assert a1.action_counts["accumulate"] > 0  # Algorithm 1 checks only after an instrument


@pytest.mark.parametrize("variant", ["algorithm1", "authors"])
@pytest.mark.parametrize("tb, ta", [(0.999, 0.001), (1.0, 0.0), (0.9, 0.1), (0.95, 0.03)])
def test_vectorised_conops_equals_scalar_twin(variant, tb, ta, authors_model, authors_mission):
    truth = M.load("orbilander-authors-testnet")
    env = S.environment(authors_model, authors_mission, truth=truth)
    ctrl = conops(authors_model, variant, tb, ta)
    r1 = S.rollout(env, ctrl, episodes=30, steps=200, seed=4, trace=True)
    r2 = S.rollout_reference(env, ctrl, episodes=30, steps=200, seed=4, trace=True)
    for k in r1.trace:
        assert np.array_equal(r1.trace[k], r2.trace[k]), k
    assert np.array_equal(r1.conf, r2.conf) and np.array_equal(r1.zero_likelihood, r2.zero_likelihood)


def test_conops_never_runs_an_infeasible_instrument(default_model, default_mission):
    env = S.environment(default_model, default_mission, continuous=True)
    for variant in ("algorithm1", "authors"):
        tr = S.rollout(env, conops(default_model, variant), episodes=200, steps=200, seed=1,
                       trace=True).trace
        a, x = tr["action"], tr["volume"]
        inst = a < 6
        assert np.all(default_model.feasible[a[inst], x[inst]])
        if variant == "authors":
            assert not np.any(a == NANO)


def test_mission_choice_and_bad_thresholds(default_model, tiger_model):
    assert default_model.n_hidden == 2
    for tb, ta in ((1.2, 0.0), (0.9, -0.1), (0.5, 0.5)):
        with pytest.raises(InputError):
            conops(default_model, "algorithm1", tb, ta)
    with pytest.raises(InputError, match="ConOps variant") as e:  # the library names no flag
        conops(default_model, "greedy")
    assert "--" not in str(e.value)
    with pytest.raises(InputError, match="bayesnet"):
        conops(tiger_model)
