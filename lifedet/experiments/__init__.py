"""The paper's experiments, reproducible with one command: `lifedet experiment pareto|offnominal|all`.

* **pareto** — a λ sweep (SARSOP policies for λ = 0.700, 0.705, …, 1.000) and the ConOps grid
  T_biotic ∈ {0.90, …, 1.00} × T_abiotic ∈ {0.00, …, 0.10} at the nominal accumulation rate;
  the Pareto figure (FNR against FPR, pooled and the paper's metric, with an inset of the
  low-error region), the action maps for λ = 0.72 and 0.935 and the alpha vectors at 60 %
  volume for λ = 0.72.
* **offnominal** — v_acc = 0.03 (nominal) and 0.1, for λ = 0.72 and 0.935 with policies
  re-solved for each rate and with the nominal policy kept fixed, and the ConOps at the
  authors' stored thresholds (0.999 / 0.001, docs/model.md §8), printed beside the paper's
  Table IV.

Everything runs for several **pairings** of planning model and test network: the consistent
default model (outcomes from its own CPDs), the default model with a continuous test network
(off-nominal only), and the authors' model with the authors' test network — so a reader sees
how much of the paper's 30–70 % error rates each choice explains.

Every rollout uses the same seed (`Config.seed`, common random numbers across policies) and is
cached in DIR/.cache by (model fingerprint, policy hash or ConOps parameters, truth, seed,
settings); policies are cached by (model fingerprint, solver settings). Work runs on the
backends of the robustness studies (`backends`: in process, a local pool of spawned workers
that restarts after a worker died and stops its workers on Ctrl-C, or a Dask cluster) with a
progress bar; outputs are written atomically: runs.csv, results.json, the SVG figures and
index.html. The pool spawns fresh interpreters, so a script calling `run(..., jobs > 1)` needs
the usual `if __name__ == "__main__":` guard.

Modules: `config` (what to run), `plan` (which jobs and rows), `jobs` (the work items and how
they run on a backend), `backends` (where work runs), `summary` (the headline numbers),
`outputs` (the files), `study/` (the robustness study). This module stays light — the CLI
reads `WHICH` when it builds its parser — so the other names load on first use.
"""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lifedet.errors import InputError

if TYPE_CHECKING:  # pragma: no cover
    from lifedet.experiments.config import DEFAULT_PAIRINGS, Config, Pairing, tiny_config
    from lifedet.experiments.summary import ExperimentResult, format_summary

WHICH = ("pareto", "offnominal", "all")

_LAZY = {"Config": "config", "Pairing": "config", "DEFAULT_PAIRINGS": "config",
         "tiny_config": "config", "ExperimentResult": "summary", "format_summary": "summary"}

__all__ = ["WHICH", "run", "InputError", "Config", "Pairing", "DEFAULT_PAIRINGS", "tiny_config",
           "ExperimentResult", "format_summary"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


def run(which: str, cfg: Config, out: str | Path, *, jobs: int = 1, quiet: bool = False,
        scheduler: str | None = None) -> ExperimentResult:
    """Plan, solve (pool), roll out (pool), then write runs.csv, results.json, figures, index.html.
    `jobs`: worker processes; `scheduler`: a Dask scheduler address instead; `quiet`: no
    progress bar."""
    from lifedet.experiments import plan as P
    from lifedet.experiments.jobs import execute, load_run
    from lifedet.experiments.outputs import write_outputs
    from lifedet.experiments.summary import ExperimentResult, summarise

    if which not in WHICH:
        raise InputError(f"experiment: expected one of {', '.join(WHICH)}, got '{which}'")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"output folder {out}: exists and is not a folder")
    keys = [p.key for p in cfg.pairings]
    if len(set(keys)) != len(keys):
        raise InputError("experiment: pairing keys must be unique")
    if scheduler is not None:  # an unreachable cluster is an input error, before any file
        from lifedet.experiments.backends import probe_scheduler

        probe_scheduler(scheduler)
    cache = out / ".cache"
    try:
        (cache / "policies").mkdir(parents=True, exist_ok=True)
        (cache / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"output folder {out}: cannot create its cache ({e.strerror or e})") from None
    built: dict[str, tuple] = {}
    plan = P.Plan(cfg=cfg, cache=cache, preps={p.key: P.prepare(p, built) for p in cfg.pairings})
    do_pareto, do_off = which in ("pareto", "all"), which in ("offnominal", "all")

    if do_pareto:
        P.pareto_policies(plan)
    if do_off:
        P.offnominal_policies(plan)
    todo = [j for j in plan.solves.values() if not Path(j.path).exists()]
    cached = len(plan.solves) - len(todo)
    execute(todo, jobs, "solve", quiet, scheduler)
    computed = len(todo)

    if do_pareto:
        P.pareto_runs(plan)
    if do_off:
        P.offnominal_runs(plan)
    todo = [j for j in plan.runs.values() if load_run(j.path, j.key) is None]
    cached += len(plan.runs) - len(todo)
    execute(todo, jobs, "rollouts", quiet, scheduler)
    computed += len(todo)

    rows = []
    for r in plan.rows:
        met = load_run(plan.runs[r.run].path, r.run)
        if met is None:  # pragma: no cover - a worker failed without raising
            raise RuntimeError(f"run {r.run} produced no result")
        rows.append(P.ResultRow.of(r, met))
    result = ExperimentResult(which=which, out=str(out), config=cfg, rows=tuple(rows),
                              summary=summarise(cfg, rows), computed=computed, cached=cached)
    write_outputs(result, plan, do_pareto)
    return result
