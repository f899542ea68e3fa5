"""Belief arithmetic: the one home of the Bayes update the planner and the simulator share.

A belief over the hidden classes is a probability vector; for two classes it is one number,
b = P(class 1), or its log-odds l = log(b / (1 − b)). In log-odds the Bayes update by an
outcome o is an addition, l' = l + llr(o) with llr(o) = log P(o | 1) − log P(o | 0), which is
why solvers, rollouts and the onboard executor carry beliefs as log-odds:

* an outcome impossible under class 0 has llr = +∞ and makes the belief certain (b = 1), and
  the reverse −∞ gives b = 0; a certain belief stays certain under every outcome it allows;
* an outcome of probability 0 under the current belief (impossible under both classes, or under
  the one class a certain belief holds: l + llr = ∞ − ∞) cannot happen in the model, only when
  outcomes come from another network. The mission's `choices.zero_likelihood` says what then
  happens (`ZERO_LIKELIHOOD_RULES`): `keep_belief` (default) ignores the outcome, `reset_prior`
  discards the sample's evidence and returns to the prior. Callers count such events.

Outcomes with equal LLR move every belief to the same posterior, so backups and rollouts work
on `OutcomeGroups` (an HRMS use has 5750 outcomes but about 420 distinct shifts).

`exact_update` is the same update in rational arithmetic. The verifier deliberately does not
import this module: it keeps an independent implementation (`verify/arithmetic.py`), and a test
pits the two against each other.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from lifedet.vocab import ZeroLikelihood

ZERO_LIKELIHOOD_RULES = tuple(ZeroLikelihood)
LLR_DECIMALS = 10


# ---------------------------------------------------------------------------------------------
# log-odds <-> probability


def logit(b):
    """log(b / (1 − b)), ±inf at 1 and 0 (float or array)."""
    with np.errstate(divide="ignore"):
        if np.ndim(b) == 0:
            b = float(b)
            if b <= 0.0:
                return -math.inf
            if b >= 1.0:
                return math.inf
            return math.log(b / (1.0 - b))
        b = np.asarray(b, dtype=float)
        return np.log(b / (1.0 - b))


def _exp(v: float) -> float:
    try:
        return math.exp(v)
    except OverflowError:
        return math.inf


_EXP = np.frompyfunc(_exp, 1, 1)
SCIPY_FROM = 20_000  # arrays at least this long go to scipy's ufunc (its import pays off there)


def expit(l):
    """1 / (1 + e^−l), bit for bit `scipy.special.expit` (exactly 0 and 1 at ∓inf, no overflow).

    scipy computes 1 / (1 + exp(−l)) with the C library's exp; numpy's own (SIMD) exp differs
    from it in the last bit on ~4 % of inputs, so short arrays and scalars use the same formula
    with `math.exp` (the C library's), element by element — no `import scipy.special` (0.3 s)
    for `solve` — and long arrays (or any, once scipy.special is imported anyway) call scipy's
    ufunc, which gives the same bits faster
    (tests/lifedet/test_belief.py checks both on every belief the committed policies visit)."""
    if np.ndim(l) == 0:
        return np.float64(1.0 / (1.0 + _exp(-float(l))))
    a = np.asarray(l, dtype=float)
    if a.size >= SCIPY_FROM or "scipy.special" in sys.modules:  # imported already: use it
        from scipy.special import expit as _expit

        return _expit(a)
    with np.errstate(over="ignore", invalid="ignore"):
        return 1.0 / (1.0 + _EXP(-a).astype(float))


def prior_logodds(prior: np.ndarray) -> float:
    """Log-odds of class 1 under a two-class prior vector."""
    return math.log(float(prior[1]) / float(prior[0]))


def log_likelihood_ratio(lik: np.ndarray) -> np.ndarray:
    """For two hidden classes: log P(o|y=1) − log P(o|y=0) per outcome (rows of `lik`, shape
    (K, 2)); ±inf where one likelihood is zero, nan where both are."""
    lik = np.asarray(lik, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.log(lik[:, 1]) - np.log(lik[:, 0])


# ---------------------------------------------------------------------------------------------
# outcome groups


@dataclass(frozen=True)
class OutcomeGroups:
    """An outcome table grouped by log-likelihood ratio (two hidden classes).

    `lik[g] = Σ_{o in g} P(o | y)`; `llr[g]` is +inf for outcomes impossible under class 0
    (posterior certainty of class 1) and −inf for the reverse. `representative[g]` is an outcome
    of the group (for traces). Outcomes of probability 0 under both classes are dropped."""

    llr: np.ndarray  # (G,) sorted ascending
    lik: np.ndarray  # (G, 2)
    representative: np.ndarray  # (G,)
    count: np.ndarray | None = None  # (G,) outcomes per group (bounds the rounding of `lik`)

    @property
    def finite(self) -> np.ndarray:
        return np.isfinite(self.llr)


def group_outcomes(lik: np.ndarray, decimals: int = LLR_DECIMALS) -> OutcomeGroups:
    """Group outcomes whose LLRs agree to `decimals` places (1e-10 by default).

    Merging outcomes whose shifts differ by < 1e-10 changes a posterior by < 1e-10 relative:
    far below any solver precision, and lower-bound backups stay valid lower bounds."""
    lik = np.asarray(lik, dtype=float)
    if lik.shape[1] != 2:
        raise ValueError("outcome groups are defined for two hidden classes")
    keep = np.flatnonzero((lik > 0).any(axis=1))
    llr = log_likelihood_ratio(lik[keep])
    key = np.where(np.isfinite(llr), np.round(llr, decimals), llr)
    uniq, first, inv = np.unique(key, return_index=True, return_inverse=True)
    sums = np.zeros((len(uniq), 2))
    np.add.at(sums, inv, lik[keep])
    # the group's own LLR from the summed likelihoods (exact for identical members)
    g_llr = np.where(np.isfinite(uniq), log_likelihood_ratio(sums), uniq)
    return OutcomeGroups(llr=g_llr, lik=sums, representative=keep[first],
                         count=np.bincount(inv, minlength=len(uniq)))


def group_probabilities(b, lik: np.ndarray) -> np.ndarray:
    """P(outcome | b) = (1 − b)·P(o | 0) + b·P(o | 1) for two classes; `lik` (K, 2), b a float
    (-> (K,)) or an array of beliefs (-> (n, K))."""
    lik = np.asarray(lik, dtype=float)
    if np.ndim(b) == 0:
        return (1.0 - b) * lik[:, 0] + b * lik[:, 1]
    b = np.asarray(b, dtype=float)[:, None]
    return (1.0 - b) * lik[None, :, 0] + b * lik[None, :, 1]


def posteriors(b: float, llr: np.ndarray) -> np.ndarray:
    """Posterior b' of one belief under every outcome (group) shift: expit(logit(b) + llr);
    a certain belief (b = 0 or 1) stays where it is."""
    if 0.0 < b < 1.0:
        return expit(math.log(b / (1.0 - b)) + llr)
    return np.full(len(llr), b)


# ---------------------------------------------------------------------------------------------
# the update


def update(l: np.ndarray, b: np.ndarray, shift: np.ndarray, rule: str, prior_l: float,
           prior_b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Bayes update of beliefs held both as log-odds `l` and probability `b` (arrays): add
    the outcomes' LLR `shift`. Returns (l', b', zero) with `zero` flagging outcomes of
    probability 0 under the belief, handled by the zero-likelihood `rule` (module docstring).
    b is kept as given where the belief does not change, so no round trip perturbs it."""
    with np.errstate(invalid="ignore"):
        new = l + shift  # inf + -inf (or a nan shift): probability 0 under the belief
    zero = np.isnan(new)
    if rule == "keep_belief":
        return np.where(zero, l, new), np.where(zero, b, expit(new)), zero
    if rule == "reset_prior":
        return np.where(zero, prior_l, new), np.where(zero, prior_b, expit(new)), zero
    raise ValueError(f"unknown zero-likelihood rule '{rule}' (expected one of "
                     f"{', '.join(ZERO_LIKELIHOOD_RULES)})")


def update_one(l: float, b: float, shift: float, rule: str, prior_l: float,
               prior_b: float) -> tuple[float, float, bool]:
    """`update` for one belief in plain Python floats (the reference rollout loop)."""
    new = l + shift  # inf + -inf is nan in plain floats too
    if math.isnan(new):
        if rule == "keep_belief":
            return l, b, True
        if rule == "reset_prior":
            return prior_l, prior_b, True
        raise ValueError(f"unknown zero-likelihood rule '{rule}'")
    return new, float(expit(new)), False


def bayes_update(belief: np.ndarray, lik: np.ndarray, rule: str = "keep_belief",
                 prior: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Posterior ∝ belief ⊙ P(o | y) for any number of classes, broadcast over leading axes
    (many beliefs × outcomes). Returns (posterior, zero); where `zero` (the outcome has
    probability 0 under the belief) the rule applies: the belief is kept, or the `prior`."""
    joint = np.asarray(belief, dtype=float) * np.asarray(lik, dtype=float)
    z = joint.sum(axis=-1, keepdims=True)
    zero = z[..., 0] <= 0.0
    if rule == "keep_belief":
        fallback = np.broadcast_to(belief, joint.shape)
    elif rule == "reset_prior":
        if prior is None:
            raise ValueError("the reset_prior rule needs the prior")
        fallback = np.broadcast_to(prior, joint.shape)
    else:
        raise ValueError(f"unknown zero-likelihood rule '{rule}'")
    post = np.where(zero[..., None], fallback, joint / np.where(z > 0.0, z, 1.0))
    return post, zero


def outcome_probabilities(belief: np.ndarray, lik: np.ndarray) -> np.ndarray:
    """P(o | b) = Σ_y b_y P(o | y); belief (..., n_y), lik (K, n_y) -> (..., K)."""
    return np.asarray(belief) @ np.asarray(lik).T


def exact_update(b: Fraction, l0: Fraction, l1: Fraction) -> Fraction | None:
    """P(class 1 | o) in rational arithmetic from P(o | 0) = l0, P(o | 1) = l1; None when the
    outcome has probability 0 under b (the zero-likelihood rule then decides)."""
    pz = (1 - b) * l0 + b * l1
    if pz == 0:
        return None
    return b * l1 / pz
