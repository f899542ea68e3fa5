"""What an experiment runs: the pairings of planning model and test network, the grids and the
rollout size. The defaults are the paper's; `tiny_config` is small enough for tests.

Every value here enters a cache key, so a changed default recomputes exactly what it affects.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from lifedet.conops import DEFAULT_T_ABIOTIC, DEFAULT_T_BIOTIC
from lifedet.solvers import DEFAULT_PRECISION, RULED_PRECISION

EXPERIMENT_VERSION = "1"  # part of every cache key: bump when a job's meaning changes
SOLVER = "sarsop"

# The paper's Table IV (percent): (FNR, FPR) per accumulation rate, by (method, λ).
PAPER_TABLE: dict[tuple[str, float | None], dict[float, tuple[float, float]]] = {
    ("sarsop", 0.72): {0.03: (31.7, 31.9), 0.1: (12.9, 18.6)},
    ("sarsop", 0.935): {0.03: (59.4, 59.3), 0.1: (17.5, 17.0)},
    ("conops", None): {0.03: (72.4, 68.9), 0.1: (42.1, 43.3)},
}


def grid(lo: float, hi: float, step: float) -> tuple[float, ...]:
    """lo, lo + step, …, hi, rounded to 6 decimals (so 0.72 is exactly the literal 0.72)."""
    n = int(round((hi - lo) / step))
    return tuple(round(lo + i * step, 6) for i in range(n + 1))


@dataclass(frozen=True)
class Pairing:
    """A planning model and the test network its policies are evaluated against."""

    key: str  # file-name safe
    label: str
    planning: str  # mission file or shipped name
    truth: str | None = None  # None: the planning mission's own network
    continuous: bool = False
    conops_variants: tuple[str, ...] = ("algorithm1", "authors")
    pareto: bool = True  # in the λ sweep and ConOps grid (else off-nominal only)


DEFAULT_PAIRINGS = (
    Pairing("consistent", "default model; outcomes from its own CPDs (consistent)", "orbilander"),
    Pairing("continuous", "default model; continuous test network (its Betas drawn and binned "
                          "equal-width)", "orbilander", continuous=True, pareto=False),
    Pairing("authors", "authors' model + authors' test network (the paper's evaluation)",
            "orbilander-authors", truth="orbilander-authors-testnet"),
)


@dataclass(frozen=True)
class Config:
    lambdas: tuple[float, ...] = grid(0.70, 1.00, 0.005)
    t_biotic: tuple[float, ...] = grid(0.90, 1.00, 0.01)
    t_abiotic: tuple[float, ...] = grid(0.00, 0.10, 0.01)
    rates: tuple[float, ...] = (0.03, 0.1)
    highlight: tuple[float, ...] = (0.72, 0.935)  # action maps and off-nominal table
    alpha_lambda: float = 0.72
    alpha_volume: float = 0.6  # fraction of capacity
    conops_thresholds: tuple[float, float] = (DEFAULT_T_BIOTIC, DEFAULT_T_ABIOTIC)  # off-nominal ConOps
    episodes: int = 10_000
    steps: int = 200
    seed: int = 0
    precision: float = DEFAULT_PRECISION
    timeout: float = 120.0
    pairings: tuple[Pairing, ...] = DEFAULT_PAIRINGS
    # flight rules (a `[rules]` table as a dict, `lifedet.rules.from_dict`): the λ sweep is
    # solved inside them as well, a second SARSOP front (`experiment pareto --rules-from`)
    rules: dict | None = None
    rules_precision: float = RULED_PRECISION


def tiny_config(**kw) -> Config:
    """A small configuration for tests and smoke runs (few λ, few thresholds, small N/T)."""
    base = Config(lambdas=(0.72, 0.935), t_biotic=(0.95, 1.0), t_abiotic=(0.0, 0.05),
                  episodes=200, steps=60, precision=1e-3)
    return replace(base, **kw)
