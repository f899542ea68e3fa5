"""The plan of an experiment: which policies to solve, which rollouts to run, and one `Row` per
run a reader sees.

Policies and rollouts are identified by content (model fingerprint, policy hash or ConOps
parameters, test network, seed, rollout size, solver settings), so two rows that need the same
computation share one job and a rerun finds it in the cache. The plan is mutable while it is
assembled; the rows it produces are frozen.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from lifedet.errors import InputError
from lifedet.experiments.config import EXPERIMENT_VERSION, SOLVER, Config, Pairing
from lifedet.experiments.jobs import ConopsSpec, Controller, PolicySpec, RunJob, SolveJob
from lifedet.metrics import Metrics


@dataclass(frozen=True)
class Prepared:
    """A pairing with its nominal planning mission loaded and its model's likelihoods built."""

    pairing: Pairing
    mission: Any  # lifedet.mission.Mission, nominal
    likelihoods: tuple[np.ndarray, ...] = field(repr=False, compare=False)
    truth_text: str | None = field(repr=False)
    nominal_rate: float = 0.03


def prepare(p: Pairing, built: dict[str, tuple]) -> Prepared:
    """Load a pairing's missions; `built` shares (mission, model) between pairings that plan
    with the same mission (pgmpy inference runs once per mission)."""
    from lifedet import mission as M
    from lifedet.model import build_model
    from lifedet.testnet import check_compatible

    if p.planning not in built:
        mission = M.load(p.planning)
        if mission.kind != "bayesnet":
            raise InputError(f"{mission.source}: experiments need a bayesnet mission")
        built[p.planning] = (mission, build_model(mission))
    mission, model = built[p.planning]
    truth_text = None
    if p.truth is not None:
        truth = M.load(p.truth)
        check_compatible(model, truth)
        truth_text = truth.text
    return Prepared(pairing=p, mission=mission, likelihoods=model.likelihoods,
                    truth_text=truth_text, nominal_rate=mission.accumulation.rate)


def same(a: float | None, b: float | None) -> bool:
    """Two λ or rate settings are the same (None — a ConOps row's λ — matches only None)."""
    if a is None or b is None:
        return a is b
    return abs(a - b) < 1e-12


def cache_key(obj: dict) -> str:
    """The cache file name of a job: a hash of its identity, a JSON-serialisable dict."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:32]


def policy_hash(policy) -> str:
    """Hash of what a policy does (vectors, actions, volumes, model); ignores solver timing."""
    h = hashlib.sha256()
    for arr in (policy.alpha, policy.action, policy.volume):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(policy.model_fingerprint.encode())
    return h.hexdigest()[:32]


@dataclass(frozen=True)
class Row:
    """One planned run as a reader sees it (a line of runs.csv without the metrics)."""

    section: str  # "pareto" | "offnominal"
    pairing: str  # Pairing.key
    method: str  # "sarsop" | "sarsop-rules" (planned inside the flight rules) | "conops"
    variant: str  # the ConOps variant; "" for SARSOP
    lam: float | None  # λ of the policy; None for the ConOps
    t_biotic: float | None  # ConOps thresholds; None for SARSOP
    t_abiotic: float | None
    policy_mode: str  # "nominal" | "re-solved" | "nominal fixed"; "" for the ConOps
    solve_rate: float | None  # accumulation rate the policy was solved for; None for the ConOps
    env_rate: float  # true accumulation rate of the rollouts
    seed: int
    episodes: int
    steps: int
    run: str  # the run's cache key
    model_fingerprint: str
    policy_hash: str  # "" for the ConOps

    def to_dict(self) -> dict:
        """The row's fields, λ under the key "lambda" (runs.csv and results.json)."""
        d = {f.name: getattr(self, f.name) for f in fields(Row)}
        d["lambda"] = d.pop("lam")
        return d


@dataclass(frozen=True)
class ResultRow(Row):
    """A planned run with its metrics."""

    metrics: Metrics

    @classmethod
    def of(cls, row: Row, metrics: Metrics) -> ResultRow:
        return cls(**{f.name: getattr(row, f.name) for f in fields(Row)}, metrics=metrics)

    def to_dict(self) -> dict:
        return {**super().to_dict(), "metrics": self.metrics.to_dict()}


@dataclass
class Plan:
    """Mutable while the plan is assembled (one run); rows refer to runs by key."""

    cfg: Config
    cache: Path
    preps: dict[str, Prepared]  # by pairing key, in the configuration's order
    solves: dict[str, SolveJob] = field(default_factory=dict)  # by key
    runs: dict[str, RunJob] = field(default_factory=dict)  # by key
    rows: list[Row] = field(default_factory=list)
    models: dict[tuple, tuple[str, str]] = field(default_factory=dict)  # (pairing, λ, rate, ruled) -> (text, fingerprint)
    hashes: dict[str, str] = field(default_factory=dict)  # policy path -> policy_hash

    def effective(self, prep: Prepared, lam: float | None, rate: float | None,
                  ruled: bool = False) -> tuple[str, str]:
        """(mission text, model fingerprint) at λ and accumulation rate (None: the file's),
        inside the configuration's flight rules when `ruled`."""
        k = (prep.pairing.key, lam, rate, ruled)
        if k not in self.models:
            from lifedet.model import build_model

            m = prep.mission.with_overrides(lam=lam, accumulation_rate=None if rate is None or
                                            same(rate, prep.nominal_rate) else rate)
            if ruled:
                from lifedet.rules import from_dict

                if self.cfg.rules is None:
                    raise ValueError("a ruled solve needs Config.rules")
                m = m.with_rules(from_dict(self.cfg.rules), origin="experiment --rules-from")
            self.models[k] = (m.text, build_model(m, likelihoods=prep.likelihoods).fingerprint)
        return self.models[k]

    def policy_id(self, path: str) -> str:
        if path not in self.hashes:
            from lifedet.policy import AlphaVectorPolicy

            self.hashes[path] = policy_hash(AlphaVectorPolicy.load(path))
        return self.hashes[path]

    def _solve_job(self, prep: Prepared, lam: float, rate: float | None, ruled: bool = False) -> SolveJob:
        text, fp = self.effective(prep, lam, rate, ruled)
        precision = self.cfg.rules_precision if ruled else self.cfg.precision
        key = cache_key({"v": EXPERIMENT_VERSION, "solver": SOLVER, "model": fp,
                         "precision": precision, "timeout": self.cfg.timeout, "seed": 0})
        return SolveJob(key=key, path=str(self.cache / "policies" / f"{key}.npz"), mission_text=text,
                        source=prep.mission.source, likelihoods=prep.likelihoods,
                        precision=precision, timeout=self.cfg.timeout)

    def policy_path(self, prep: Prepared, lam: float, rate: float | None, ruled: bool = False) -> str:
        """The cache path of the policy for (λ, rate), whether or not it is registered."""
        return self._solve_job(prep, lam, rate, ruled).path

    def policy(self, prep: Prepared, lam: float, rate: float | None, ruled: bool = False) -> str:
        """Register the solve of (λ, rate); returns the policy's cache path."""
        job = self._solve_job(prep, lam, rate, ruled)
        self.solves.setdefault(job.key, job)
        return job.path

    def run(self, prep: Prepared, controller: Controller, section: str, *, lam: float | None = None,
            solve_rate: float | None = None, env_rate: float | None = None,
            policy_mode: str = "", ruled: bool = False) -> None:
        """Register a rollout and its row; a `PolicySpec` needs its policy solved already.
        `lam`, `solve_rate`: the planning model's (None: the file's); `env_rate`: the true
        accumulation rate (None: the model's); `ruled`: the policy was planned inside the rules."""
        text, fp = self.effective(prep, lam, solve_rate, ruled)
        if isinstance(controller, PolicySpec):
            ctrl_id: dict = {"policy": self.policy_id(controller.path)}
        else:
            ctrl_id = {"variant": controller.variant, "t_biotic": controller.t_biotic,
                       "t_abiotic": controller.t_abiotic}
        model_rate = solve_rate if solve_rate is not None else prep.nominal_rate
        env = None if env_rate is None or same(env_rate, model_rate) else env_rate
        truth_id = None if prep.truth_text is None else hashlib.sha256(prep.truth_text.encode()).hexdigest()
        cfg = self.cfg
        key = cache_key({"v": EXPERIMENT_VERSION, "model": fp, "controller": ctrl_id,
                         "truth": truth_id, "continuous": prep.pairing.continuous, "env_rate": env,
                         "episodes": cfg.episodes, "steps": cfg.steps, "seed": cfg.seed,
                         "sim": _sim_version()})
        self.runs.setdefault(key, RunJob(
            key=key, path=str(self.cache / "runs" / f"{key}.json"), mission_text=text,
            source=prep.mission.source, likelihoods=prep.likelihoods, truth_text=prep.truth_text,
            continuous=prep.pairing.continuous, env_rate=env, controller=controller,
            episodes=cfg.episodes, steps=cfg.steps, seed=cfg.seed))
        policy = isinstance(controller, PolicySpec)
        conops = controller if isinstance(controller, ConopsSpec) else None
        self.rows.append(Row(
            section=section, pairing=prep.pairing.key,
            method=("sarsop-rules" if ruled else "sarsop") if policy else "conops",
            variant=conops.variant if conops else "", lam=lam,
            t_biotic=conops.t_biotic if conops else None,
            t_abiotic=conops.t_abiotic if conops else None, policy_mode=policy_mode,
            solve_rate=model_rate if policy else None,
            env_rate=env_rate if env_rate is not None else model_rate, seed=cfg.seed,
            episodes=cfg.episodes, steps=cfg.steps, run=key, model_fingerprint=fp,
            policy_hash=ctrl_id.get("policy", "")))


def _sim_version() -> str:
    from lifedet.simulate import SIM_VERSION

    return SIM_VERSION


def pareto_policies(plan: Plan) -> None:
    for prep in plan.preps.values():
        if prep.pairing.pareto:
            for lam in plan.cfg.lambdas:
                plan.policy(prep, lam, None)
                if plan.cfg.rules is not None:
                    plan.policy(prep, lam, None, ruled=True)


def offnominal_policies(plan: Plan) -> None:
    for prep in plan.preps.values():
        for lam in plan.cfg.highlight:
            plan.policy(prep, lam, None)
            for r in plan.cfg.rates:
                plan.policy(prep, lam, r)


def pareto_runs(plan: Plan) -> None:
    """The λ sweep and the ConOps threshold grid at the nominal rate."""
    cfg = plan.cfg
    for prep in plan.preps.values():
        if not prep.pairing.pareto:
            continue
        for lam in cfg.lambdas:
            plan.run(prep, PolicySpec(plan.policy(prep, lam, None)), "pareto", lam=lam,
                     policy_mode="nominal")
            if cfg.rules is not None:
                plan.run(prep, PolicySpec(plan.policy(prep, lam, None, ruled=True)), "pareto", lam=lam,
                         policy_mode="nominal", ruled=True)
        for variant in prep.pairing.conops_variants:
            for tb in cfg.t_biotic:
                for ta in cfg.t_abiotic:
                    plan.run(prep, ConopsSpec(variant, tb, ta), "pareto")


def offnominal_runs(plan: Plan) -> None:
    """Per true rate: the highlighted λ re-solved for it and kept nominal, and the ConOps at
    the stored thresholds."""
    cfg = plan.cfg
    tb, ta = cfg.conops_thresholds
    for prep in plan.preps.values():
        for r in cfg.rates:
            for lam in cfg.highlight:
                plan.run(prep, PolicySpec(plan.policy(prep, lam, r)), "offnominal", lam=lam,
                         solve_rate=r, env_rate=r, policy_mode="re-solved")
                plan.run(prep, PolicySpec(plan.policy(prep, lam, None)), "offnominal", lam=lam,
                         env_rate=r, policy_mode="nominal fixed")
            for variant in prep.pairing.conops_variants:
                plan.run(prep, ConopsSpec(variant, tb, ta), "offnominal", env_rate=r)
