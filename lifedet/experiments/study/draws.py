"""What one draw of a study computes, and the inputs every draw shares.

Draw i (a function of (seed, i) alone: `lifedet.uncertainty.draw`) is one perturbed mission.
`run_draw` verifies the fixed policy against it (the caller's `Verifier`), simulates the policy
on it (planning-model beliefs, outcomes from the draw, the same rollout seed for every draw) and
with `resolve` re-solves SARSOP on it: one `DrawRow`. It is a pure function of its inputs, so
any process, any backend gives the same row.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from lifedet.errors import InputError
from lifedet.experiments.study.rows import NOMINAL, DrawRow, PropertyResult, VerdictRecord

# A study's documented upper bound on --draws: a Wilson interval over 10,000 draws is already
# ±1 % wide at most, and each draw takes seconds to minutes; the rows of more draws would also
# outgrow the guarded reader's bound on rows.jsonl (`folder.rows_limit`).
MAX_DRAWS = 10_000


class Verifier(Protocol):
    """Checks a spec set for a policy against a model (`verify.study.DrawVerifier` is one). It
    crosses process boundaries, so it must pickle (a frozen dataclass of parsed specs)."""

    @property
    def specs(self) -> str: ...
    @property
    def ids(self) -> tuple[str, ...]: ...
    def identity(self) -> str: ...
    def __call__(self, model: Any, mission: Any, policy: Any) -> Sequence[VerdictRecord]: ...


@dataclass(frozen=True)
class StudyConfig:
    """What a study computes per draw (all of it enters the study's identity except `draws`,
    which a resumed study may raise: draw i does not depend on how many there are)."""

    draws: int
    seed: int = 0
    episodes: int = 10_000
    steps: int = 200
    resolve: bool = False
    precision: float = 1e-6
    timeout: float = 120.0  # a re-solve that times out is not reproducible: keep it generous


@dataclass(frozen=True)
class StudyInputs:
    """Everything a worker needs, shipped once per worker: the planning mission (text, so the
    worker re-parses it), its likelihood tables (no pgmpy run for the planning model), the
    fixed policy and the verifier (None: simulation only)."""

    mission_text: str = field(repr=False)
    source: str
    likelihoods: tuple[np.ndarray, ...] = field(repr=False)
    policy: Any = field(repr=False)  # lifedet.policy.AlphaVectorPolicy
    verifier: Verifier | None
    config: StudyConfig


def check_draws(draws: object, what: str = "draws") -> int:
    """`draws` if it is an integer in [1, MAX_DRAWS], else an `InputError` naming `what`."""
    if isinstance(draws, bool) or not isinstance(draws, int) or not 1 <= draws <= MAX_DRAWS:
        raise InputError(f"{what}: expected an integer in [1, {MAX_DRAWS}] (the documented upper "
                         f"bound of a study), got {draws!r}")
    return draws


def inputs(policy: Any, mission: Any, likelihoods: tuple[np.ndarray, ...], verifier: Verifier | None,
           config: StudyConfig) -> StudyInputs:
    """Check and assemble a study's inputs: a bayesnet mission with an `[uncertainty]` table."""
    if mission.kind != "bayesnet":
        raise InputError(f"{mission.source}: a robustness study needs a bayesnet mission")
    if mission.uncertainty is None:
        raise InputError(f"{mission.source}: the mission has no [uncertainty] table (nothing to draw); "
                         "add one (see the shipped orbilander.toml) or pass --mission FILE")
    check_draws(config.draws)
    return StudyInputs(mission_text=mission.text, source=mission.source, likelihoods=likelihoods,
                       policy=policy, verifier=verifier, config=config)


def run_draw(inp: StudyInputs, index: int) -> DrawRow:
    """Verify, simulate (and re-solve) the fixed policy on draw `index` (NOMINAL: the nominal
    model). A pure function of its inputs: any process, any backend, the same row."""
    from lifedet import mission as M
    from lifedet import simulate as S
    from lifedet import uncertainty as U
    from lifedet.model import build_model

    cfg = inp.config
    nominal = M.loads(inp.mission_text, source=inp.source)
    planning = build_model(nominal, likelihoods=inp.likelihoods)
    if index == NOMINAL:
        truth = world = nominal
    else:
        truth = U.draw(nominal, cfg.seed, index)  # every node, the prior too
        world = U.draw(nominal, cfg.seed, index, prior=False)  # the same CPDs, the planning prior
    # a draw without uncertainty is the nominal mission itself: reuse its model, bit for bit
    world_model = planning if world is nominal else build_model(world, cache=False)
    props: tuple[PropertyResult, ...] = ()
    if inp.verifier is not None:
        props = tuple(PropertyResult.of(v) for v in inp.verifier(world_model, world, inp.policy))
    env = S.environment(planning, nominal, truth=truth)
    fixed = S.simulate(env, S.PolicyController(inp.policy), episodes=cfg.episodes, steps=cfg.steps,
                       seed=cfg.seed)
    resolved = None
    if cfg.resolve:
        from lifedet import solvers

        truth_model = world_model if truth is world else build_model(truth, cache=False)
        sol = solvers.run(truth_model, "sarsop", precision=cfg.precision, timeout=cfg.timeout, seed=0)
        again = sol.to_policy(truth_model, truth)
        resolved = S.simulate(S.environment(truth_model, truth, truth=truth), S.PolicyController(again),
                              episodes=cfg.episodes, steps=cfg.steps, seed=cfg.seed)
    return DrawRow(draw=index, model_fingerprint=world_model.fingerprint,
                   prior_biotic=float(truth.prior[1]),
                   divergence=U.divergence(planning.obs, world_model.obs), properties=props,
                   fixed=fixed, resolved=resolved)
