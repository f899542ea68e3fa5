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

import decimal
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


def _logit_decimal(p: Fraction, prec: int) -> tuple[decimal.Decimal, decimal.Decimal, decimal.Context]:
    """(L, err, ctx): logit(p) = ln(n / (d − n)) in decimal arithmetic at `prec` digits and a
    bound err ≥ |L − logit(p)|. `decimal` rounds division and ln correctly, so the quotient has
    relative error ≤ ½·10^(1−prec) (an absolute error of at most that in its ln) and L one more
    half-unit of its own; err = 10^(2−prec)·(1 + |L|) is ten times both."""
    ctx = decimal.Context(prec=prec, Emax=10 ** 9, Emin=-(10 ** 9))
    n, m = p.numerator, p.denominator - p.numerator
    L = ctx.divide(decimal.Decimal(n), decimal.Decimal(m)).ln(ctx)
    err = ctx.multiply(ctx.add(abs(L), 1), decimal.Decimal(10) ** (2 - prec))
    return L, err, ctx


def compare_logit(d: float, p: Fraction) -> int:
    """The sign of d − logit(p) for a finite double d and a rational 0 < p < 1, decided exactly:
    the double is compared with a decimal logit (`_logit_decimal`) whose error bound is below
    half their distance, the precision doubled until it is. logit(p) is a double only for
    p = 1/2 (ln of a rational ≠ 1 is irrational: Lindemann–Weierstrass), decided first, so the
    loop ends."""
    if not (0 < p < 1) or not math.isfinite(d):
        raise ValueError(f"compare_logit needs a finite double and 0 < p < 1, got {d!r}, {p}")
    if p == Fraction(1, 2):
        return (d > 0) - (d < 0)
    prec = 30
    while prec <= 20_000:
        L, err, ctx = _logit_decimal(p, prec)
        diff = ctx.subtract(decimal.Decimal(d), L)  # rounding never flips the sign of a difference
        if abs(diff) > 2 * err:
            return 1 if diff > 0 else -1
        prec *= 2
    raise ArithmeticError(f"compare_logit: cannot separate {d!r} from logit({p})")  # pragma: no cover


def logit_bracket(p: Fraction) -> tuple[float, float]:
    """(d_lo, d_hi): the doubles on either side of the real log-odds of a rational 0 < p < 1.
    d_lo = d_hi when logit(p) is itself a double (only p = 1/2, logit 0); otherwise they are
    adjacent doubles with d_lo < logit(p) < d_hi, decided exactly. A cell boundary that stands
    for an exact region breakpoint is placed at these, never at a float guess of logit(p), so
    no real belief lies on the wrong side of a cut (`verify.abstraction.cells`)."""
    if not 0 < p < 1:
        raise ValueError(f"logit_bracket needs 0 < p < 1, got {p}")
    if p == Fraction(1, 2):
        return 0.0, 0.0
    prec = 30
    while prec <= 20_000:
        L, err, ctx = _logit_decimal(p, prec)
        g = float(L)  # the double nearest L
        for d in (g, math.nextafter(g, -math.inf)):
            below = ctx.subtract(L, decimal.Decimal(d))
            above = ctx.subtract(decimal.Decimal(math.nextafter(d, math.inf)), L)
            if below > 2 * err and above > 2 * err:
                return d, math.nextafter(d, math.inf)
        prec *= 2
    raise ArithmeticError(f"logit_bracket: cannot place logit({p}) between doubles")  # pragma: no cover


def sliver_witness(p: Fraction, d: float, side: int) -> Fraction:
    """An exact rational belief between the double d and the breakpoint p, in log-odds: for
    side = −1 (d below logit(p)) some b < p with d < logit(b); for side = +1 some b > p with
    logit(b) < d. The witness of a sliver cell, which holds no double: b = p ∓ p(1 − p)·u·2^-k
    with u the spacing of doubles at d (logit moves by about u·2^-k), k increased until the
    exact comparison confirms it."""
    u = math.ulp(d)
    w = p * (1 - p) * Fraction(u)
    for k in range(1, 2000):
        b = p + side * w / 2 ** k
        if 0 < b < 1 and compare_logit(d, b) == side:
            return b
    raise ArithmeticError(f"sliver_witness: no belief found between {d!r} and logit({p})")  # pragma: no cover


def expit(l: np.ndarray | float) -> np.ndarray:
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


# ---------------------------------------------------------------------------------------------
# outward rounding: floats that are sure to lie below (above) the real value they approximate

ULP = 2.0 ** -52  # relative spacing of floats at 1
TINY = 2.0 ** -1074  # the smallest positive float
# how every bound of the interval iteration is rounded (reported with each bound in the JSON)
ROUNDING = ("outward: hyperedge probabilities ×(1 ∓ p_rel), p_rel = (largest outcome group + 8)·2^-52; "
            "each operator application ×(1 ∓ (n+2)·2^-52) ∓ (n+1)·2^-1074 for n hyperedges per "
            "cell, then one float further out; beliefs at cell ends as expit(±l) (3 ulps), the prior exact")


def down(x: np.ndarray, rel: float = 4 * ULP) -> np.ndarray:
    """A float at most the real number `x` approximates, when `x` carries a relative error of
    at most `rel` (and an absolute one below the smallest subnormal): x·(1 − rel) − TINY, one
    float further down, never below 0 for non-negative x. Exact 0 stays 0."""
    x = np.asarray(x, dtype=float)
    y = np.nextafter(x * (1.0 - rel) - TINY, -np.inf)
    return np.where(x == 0.0, 0.0, np.where(x > 0, np.maximum(y, 0.0), y))


def up(x: np.ndarray, rel: float = 4 * ULP, cap: float = np.inf) -> np.ndarray:
    """A float at least the real number `x` approximates (see `down`), at most `cap` (pass 1
    for a probability). Exact 0 stays 0 only where the caller knows the value is exactly 0;
    here 0 stays 0 too, so callers inflate a sum that may have underflowed themselves."""
    x = np.asarray(x, dtype=float)
    y = np.nextafter(x * (1.0 + rel) + TINY, np.inf)
    return np.where(x == 0.0, 0.0, np.minimum(y, cap))


def class_weights(l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(1 − b, b) of log-odds l, each computed directly (expit(−l), expit(l)) so that both keep
    a small relative error even where b is within 1e-17 of 0 or 1 (where 1 − b in floats would
    be 0). Relative error at most 3 ulps each; exact at ±inf."""
    l = np.asarray(l, dtype=float)
    return expit(-l), expit(l)
