"""Work items and the process pool that runs them.

A job carries everything a fresh interpreter needs (the effective mission text, the planning
model's likelihood tables, the controller) so the pool can spawn instead of fork: no worker
inherits a process holding pgmpy or matplotlib. Each job writes its result into the cache
atomically; the parent reads the cache back, so an interrupted run loses only unfinished jobs.
"""
from __future__ import annotations

import json
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lifedet.experiments.config import SOLVER
from lifedet.fileio import write_text
from lifedet.metrics import Metrics


@dataclass(frozen=True)
class PolicySpec:
    """Roll out the solved policy stored at `path`."""

    path: str


@dataclass(frozen=True)
class ConopsSpec:
    """Roll out the threshold ConOps `variant` (`lifedet.conops.VARIANTS`)."""

    variant: str
    t_biotic: float
    t_abiotic: float


Controller = PolicySpec | ConopsSpec


@dataclass(frozen=True)
class SolveJob:
    """Solve the mission `mission_text` with SARSOP and save the policy at `path`."""

    key: str
    path: str
    mission_text: str = field(repr=False)
    source: str
    likelihoods: tuple[np.ndarray, ...] = field(repr=False, compare=False)
    precision: float
    timeout: float


@dataclass(frozen=True)
class RunJob:
    """Roll out `controller` on the mission `mission_text` against the test network
    `truth_text` (None: the mission's own CPDs) and store the metrics at `path`."""

    key: str
    path: str
    mission_text: str = field(repr=False)
    source: str
    likelihoods: tuple[np.ndarray, ...] = field(repr=False, compare=False)
    truth_text: str | None = field(repr=False)
    continuous: bool
    env_rate: float | None  # None: the model's accumulation rate
    controller: Controller
    episodes: int
    steps: int
    seed: int


Job = SolveJob | RunJob


def work(job: Job) -> None:
    """Run one job (in a worker or in process)."""
    from lifedet import mission as M
    from lifedet.model import build_model

    mission = M.loads(job.mission_text, source=job.source)
    model = build_model(mission, likelihoods=job.likelihoods)
    if isinstance(job, SolveJob):
        from lifedet import solvers

        sol = solvers.run(model, SOLVER, precision=job.precision, timeout=job.timeout, seed=0)
        sol.to_policy(model, mission.text, mission.reward.lam).save(job.path)
        return
    from lifedet import simulate as S

    truth = M.loads(job.truth_text, source="truth") if job.truth_text is not None else None
    env = S.environment(model, mission, truth=truth, continuous=job.continuous,
                        accumulation_rate=job.env_rate)
    c = job.controller
    if isinstance(c, PolicySpec):
        from lifedet.policy import AlphaVectorPolicy

        controller = S.PolicyController(AlphaVectorPolicy.load(c.path))
    else:
        from lifedet.conops import conops

        controller = conops(model, c.variant, c.t_biotic, c.t_abiotic)
    met = S.simulate(env, controller, episodes=job.episodes, steps=job.steps, seed=job.seed)
    write_run(job.path, job.key, met)


def execute(jobs: Sequence[Job], workers: int, label: str, quiet: bool,
            scheduler: str | None = None) -> None:
    """Run `jobs` on `workers` spawned processes (in process for one worker or one job), or on
    the Dask scheduler at `scheduler` (`lifedet.experiments.backends`), with a progress bar;
    the first failure cancels what has not started and is re-raised."""
    from lifedet.progress import ProgressBar

    if not jobs:
        return
    bar = ProgressBar(len(jobs), label, quiet=quiet)
    if scheduler is not None:  # results come back as bytes: the workers may not share our disk
        from lifedet.experiments.backends import remote_job, run_remote, run_unordered
        from lifedet.fileio import write_bytes

        for path, data in run_unordered(run_remote, None, [remote_job(j) for j in jobs],
                                        scheduler=scheduler, tag=f"lifedet-{label}"):
            write_bytes(path, data)
            bar.update()
        return
    if workers <= 1 or len(jobs) == 1:
        for j in jobs:
            work(j)
            bar.update()
        return
    ctx = multiprocessing.get_context("spawn")  # no fork of a process holding pgmpy/matplotlib
    ex = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx)
    try:
        futures = [ex.submit(work, j) for j in jobs]
        for f in as_completed(futures):
            f.result()
            bar.update()
    except BaseException:
        ex.shutdown(wait=True, cancel_futures=True)
        raise
    ex.shutdown(wait=True)


def write_run(path: str | Path, key: str, metrics: Metrics) -> None:
    """The cached run file: {"key": key, "metrics": metrics.to_dict()}."""
    write_text(path, json.dumps({"key": key, "metrics": metrics.to_dict()}, sort_keys=True))


def load_run(path: str | Path, key: str) -> Metrics | None:
    """Cached metrics, or None if absent, unreadable or for another key (then the run is
    recomputed)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    if not isinstance(data, dict) or data.get("key") != key or not isinstance(data.get("metrics"), dict):
        return None
    try:
        return Metrics.from_dict(data["metrics"])
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
