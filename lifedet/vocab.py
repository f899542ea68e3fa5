"""The closed vocabularies every layer shares, as enums instead of strings.

A mission's kind and modelling choices, why a solver stopped, a property's severity and a
verdict's status each take one of a few values; a typo in a string comparison would be a silent
bug, a typo in an enum member is an AttributeError. The string-valued ones are `StrEnum`s: they
compare equal to, print as and serialise (JSON, TOML) exactly like the strings they replace, so
files and reports are unchanged. Layer 0: the planning side (missions, solvers, studies) and the
verifier both use them, so they live below both.
"""
from __future__ import annotations

from enum import IntEnum, StrEnum


class MissionKind(StrEnum):
    BAYESNET = "bayesnet"  # a Bayesian network, instruments, a sample chamber (the Orbilander)
    TABULAR = "tabular"  # explicit outcome tables, one volume level (Tiger)


class Discretisation(StrEnum):
    POINT = "point"  # continuous CPDs as normalised densities at the bin points (the authors')
    BIN = "bin"  # as the probability mass of each bin


class Informative(StrEnum):
    FEASIBLE = "feasible"  # an instrument observes when the chamber holds enough to feed it
    POST_VOLUME = "post_volume"  # ... when volume remains after the use (the authors' code)


class DeclarationEffect(StrEnum):
    TERMINAL = "terminal"  # a declaration ends the episode
    RESET = "reset"  # a declaration resets the belief to the prior at the same volume


class ZeroLikelihood(StrEnum):
    """What an outcome of probability 0 under the current belief does (lifedet.belief)."""

    KEEP_BELIEF = "keep_belief"
    RESET_PRIOR = "reset_prior"


class RunningCost(StrEnum):
    CURRENT_VOLUME = "current_volume"  # the running cost scales with the chamber's volume
    VOLUME_USED = "volume_used"  # ... with the volume the action uses


class KernelShape(StrEnum):
    TRUNCATED_NORMAL = "truncated_normal"
    DETERMINISTIC = "deterministic"


class ConopsVariant(StrEnum):
    ALGORITHM1 = "algorithm1"  # the paper's Algorithm 1
    AUTHORS = "authors"  # the authors' code


class StopReason(StrEnum):
    """Why a solver returned (its bounds are valid whatever the reason)."""

    PRECISION = "precision"  # the root gap reached the target
    TIMEOUT = "timeout"
    INTERRUPTED = "interrupted"  # Ctrl-C: the best policy so far
    CONVERGED = "converged"  # a sweep changed nothing beyond the tolerance
    MAX_ITERATIONS = "max_iterations"


class Severity(IntEnum):
    """How much a violated property blocks: critical and major ones fail the gate."""

    MINOR = 0
    MAJOR = 1
    CRITICAL = 2

    @property
    def label(self) -> str:
        return self.name.lower()


class Status(IntEnum):
    """A verdict's status, ordered by badness, so `max()` over verdicts gives the worst."""

    PROVED = 0
    INCONCLUSIVE = 1
    VIOLATED = 2
