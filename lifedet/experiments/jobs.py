"""The experiments' work items, and how they run on the backends of `lifedet.experiments.backends`.

A job carries everything a fresh interpreter needs (the effective mission text, the planning
model's likelihood tables, the controller) so it runs in a spawned worker (no worker inherits a
process holding pgmpy or matplotlib) or on a Dask worker. Each job writes its result into the
cache atomically; the parent reads the cache back, so an interrupted run loses only unfinished
jobs. The jobs run through the same backends as a robustness study: a local pool that restarts
after a worker died and stops its workers on Ctrl-C, or a Dask cluster (where a job reads no
file of this machine and its result comes back as bytes: `RemoteJob`).
"""
from __future__ import annotations

import contextlib
import json
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from lifedet.errors import InputError
from lifedet.experiments.backends import run_unordered
from lifedet.experiments.config import SOLVER
from lifedet.fileio import read_input_bytes, read_input_text, write_bytes, write_text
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
        sol.to_policy(model, mission).save(job.path)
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


def run_job(_shared: None, job: Job) -> str:
    """One job on a worker that shares this machine's disk (in process or the local pool): it
    writes its result into the cache itself; returns the cache path."""
    work(job)
    return job.path


@dataclass(frozen=True)
class RemoteJob:
    """An experiment job and, for a rollout of a stored policy, that policy's bytes: a Dask
    worker may not see this machine's files, so it reads nothing and writes only its own
    temporary folder; the result file comes back as bytes."""

    job: Job
    policy: bytes | None = None


def remote_job(job: Job) -> RemoteJob:
    if isinstance(job, RunJob) and isinstance(job.controller, PolicySpec):
        return RemoteJob(job, read_input_bytes(job.controller.path, "policy file"))
    return RemoteJob(job)


def run_remote(_shared: None, rj: RemoteJob) -> tuple[str, bytes]:
    """Run one job in a temporary folder; (the job's cache path, the file it wrote)."""
    job = rj.job
    with tempfile.TemporaryDirectory(prefix="lifedet-job-") as d:
        local = replace(job, path=str(Path(d) / Path(job.path).name))
        if rj.policy is not None and isinstance(local, RunJob):
            pol = Path(d) / "policy.npz"
            pol.write_bytes(rj.policy)
            local = replace(local, controller=PolicySpec(str(pol)))
        work(local)
        return job.path, read_input_bytes(local.path, "job result")


def execute(jobs: Sequence[Job], workers: int, label: str, quiet: bool,
            scheduler: str | None = None) -> None:
    """Run `jobs` on `workers` spawned processes (in process for one worker or one job), or on
    the Dask scheduler at `scheduler`, with a progress bar. The first failure stops the workers
    and is re-raised; so does Ctrl-C (the jobs that finished are in the cache already)."""
    from lifedet.progress import ProgressBar

    if not jobs:
        return
    bar = ProgressBar(len(jobs), label, quiet=quiet)
    if scheduler is None:
        with contextlib.closing(run_unordered(run_job, None, list(jobs), jobs=workers)) as done:
            for _ in done:
                bar.update()
        return
    # the results come back as bytes: the workers may not share our disk
    remote = [remote_job(j) for j in jobs]
    with contextlib.closing(run_unordered(run_remote, None, remote, scheduler=scheduler,
                                          tag=f"lifedet-{label}")) as results:
        for path, data in results:
            write_bytes(path, data)
            bar.update()


def write_run(path: str | Path, key: str, metrics: Metrics) -> None:
    """The cached run file: {"key": key, "metrics": metrics.to_dict()}."""
    write_text(path, json.dumps({"key": key, "metrics": metrics.to_dict()}, sort_keys=True))


def load_run(path: str | Path, key: str) -> Metrics | None:
    """Cached metrics, or None if absent, unreadable or for another key (then the run is
    recomputed)."""
    try:
        data = json.loads(read_input_text(path, "cached run"))
    except (InputError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict) or data.get("key") != key or not isinstance(data.get("metrics"), dict):
        return None
    try:
        return Metrics.from_dict(data["metrics"])
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
