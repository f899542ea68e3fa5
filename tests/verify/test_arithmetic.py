"""verify.arithmetic is a second, independent implementation of the belief arithmetic: it must
agree with lifedet.belief (the planner's) on random beliefs and outcomes of the real tables."""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lifedet import belief as B
from verify import arithmetic as VA


@pytest.fixture(scope="module")
def tables(default_model):
    return [default_model.obs[a] for a in default_model.instruments]


@settings(max_examples=300, deadline=None)
@given(num=st.integers(0, 10**6), data=st.data())
def test_exact_updates_agree(tables, num, data):
    b = Fraction(num, 10**6)
    lik = tables[data.draw(st.integers(0, len(tables) - 1))]
    o = data.draw(st.integers(0, len(lik) - 1))
    l0, l1 = float(lik[o, 0]), float(lik[o, 1])
    mine = VA.posterior(b, l0, l1)
    theirs = B.exact_update(b, Fraction(l0), Fraction(l1))
    assert mine == theirs
    if mine is not None:  # the float log-odds update lands next to the exact posterior
        l2, b2, zero = B.update_one(B.logit(float(b)), float(b), float(B.log_likelihood_ratio(lik[[o]])[0]),
                                    "keep_belief", 0.0, 0.5)
        assert not zero
        assert b2 == pytest.approx(float(mine), rel=1e-9, abs=1e-300)
        assert VA.outcome_probability(b, l0, l1) > 0


@settings(max_examples=300, deadline=None)
@given(num=st.integers(0, 10**9))
def test_logit_and_expit_agree(num):
    b = Fraction(float(Fraction(num, 10**9)))  # both see the same float belief
    lv, lb = VA.logit(b), B.logit(float(b))
    if math.isinf(lv):
        assert lv == lb
    else:
        assert lv == pytest.approx(lb, rel=1e-12, abs=1e-12)
        assert float(VA.expit(np.array([lv]))[0]) == pytest.approx(float(B.expit(lv)), rel=1e-15)
    assert VA.two_class(b) == (1 - b, b)


def test_prior_belief_is_exact(default_model):
    pb = VA.prior_belief(default_model.prior)
    assert pb == Fraction(0.1) / (Fraction(0.9) + Fraction(0.1))
    assert float(pb) == pytest.approx(0.1, rel=1e-15)
