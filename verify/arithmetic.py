"""The verifier's own belief arithmetic, kept independent of `lifedet.belief` on purpose.

A proof is only as good as the arithmetic under it, and a second implementation that agrees is
evidence; so the verifier does not import the planner's update. Here, written separately:

* exact beliefs as `fractions.Fraction` (alpha entries and likelihoods are floats, hence exact
  dyadic rationals, so an exact Bayes product of them is a rational): `prior_belief`,
  `posterior`, `outcome_probability`;
* `logit` of an exact rational with big-integer precision (±inf at 0 and 1);
* `expit` in floats, exactly 0 and 1 at ∓inf, without overflow warnings.

The float abstraction (`verify.abstraction`) widens every image by far more than the rounding
of these floats. `tests/verify/test_arithmetic.py` pits this module against `lifedet.belief` on
random beliefs and outcomes.
"""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np


def logit(p: Fraction) -> float:
    """log(p / (1 − p)) of an exact rational, ±inf at 0 and 1 (big integers keep precision)."""
    if p <= 0:
        return -math.inf
    if p >= 1:
        return math.inf
    n, d = p.numerator, p.denominator
    return math.log(n) - math.log(d - n)


def expit(l: np.ndarray) -> np.ndarray:
    """b = 1 / (1 + e^-l), exact 0 and 1 at ∓∞, no overflow warnings."""
    l = np.asarray(l, dtype=float)
    with np.errstate(over="ignore"):
        e = np.exp(-np.abs(l))
        return np.where(l >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


def two_class(b: Fraction) -> tuple[Fraction, Fraction]:
    """The belief vector (P(class 0), P(class 1)) of b = P(class 1)."""
    return (1 - b, b)


def prior_belief(prior: np.ndarray) -> Fraction:
    """The exact P(class 1) of the model's (float) prior, normalised in rationals."""
    p0, p1 = Fraction(float(prior[0])), Fraction(float(prior[1]))
    return p1 / (p0 + p1)


def outcome_probability(b: Fraction, lik0: float, lik1: float) -> Fraction:
    """P(o | b) = (1 − b)·P(o | 0) + b·P(o | 1), exactly."""
    return (1 - b) * Fraction(float(lik0)) + b * Fraction(float(lik1))


def posterior(b: Fraction, lik0: float, lik1: float) -> Fraction | None:
    """P(class 1 | o) exactly, or None when the outcome has probability 0 under b."""
    pz = outcome_probability(b, lik0, lik1)
    if pz == 0:
        return None
    return b * Fraction(float(lik1)) / pz
