"""The paper's experiments, reproducible with one command: `lifedet experiment pareto|offnominal|all`.

* **pareto** — a λ sweep (SARSOP policies for λ = 0.700, 0.705, …, 1.000) and the ConOps grid
  T_biotic ∈ {0.90, …, 1.00} × T_abiotic ∈ {0.00, …, 0.10} at the nominal accumulation rate;
  the Pareto figure (FNR against FPR, pooled and the paper's metric, with an inset of the
  low-error region), the action maps for λ = 0.72 and 0.935 and the alpha vectors at 60 %
  volume for λ = 0.72.
* **offnominal** — v_acc = 0.03 (nominal) and 0.1, for λ = 0.72 and 0.935 with policies
  re-solved for each rate and with the nominal policy kept fixed, and the ConOps at the
  authors' stored thresholds (0.999 / 0.001), printed beside the paper's Table IV.

Everything runs for several **pairings** of planning model and test network: the consistent
default model (outcomes from its own CPDs), the default model with a continuous test network
(off-nominal only), and the authors' model with the authors' test network — so a reader sees
how much of the paper's 30–70 % error rates each choice explains.

Every rollout uses the same seed (`Config.seed`, common random numbers across policies) and is
cached in DIR/.cache by (model fingerprint, policy hash or ConOps parameters, truth, seed,
settings); policies are cached by (model fingerprint, solver settings). Work runs on a process
pool (every core by default) with a progress bar; outputs are written atomically: runs.csv,
results.json, the SVG figures and index.html. The pool spawns fresh interpreters, so a script
calling `run(..., jobs > 1)` needs the usual `if __name__ == "__main__":` guard.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from lifedet.errors import InputError
from lifedet.fileio import write_text

EXPERIMENT_VERSION = "1"
SOLVER = "sarsop"

# The paper's Table IV (percent): (FNR, FPR) per accumulation rate.
PAPER_TABLE = {
    ("sarsop", 0.72): {0.03: (31.7, 31.9), 0.1: (12.9, 18.6)},
    ("sarsop", 0.935): {0.03: (59.4, 59.3), 0.1: (17.5, 17.0)},
    ("conops", None): {0.03: (72.4, 68.9), 0.1: (42.1, 43.3)},
}


def grid(lo: float, hi: float, step: float) -> tuple[float, ...]:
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
    conops_thresholds: tuple[float, float] = (0.999, 0.001)  # off-nominal ConOps (ref §8)
    episodes: int = 10_000
    steps: int = 200
    seed: int = 0
    precision: float = 1e-6
    timeout: float = 120.0
    pairings: tuple[Pairing, ...] = DEFAULT_PAIRINGS


@dataclass(frozen=True)
class ExperimentResult:
    which: str
    out: str
    config: Config
    rows: tuple[dict, ...] = field(repr=False)
    summary: dict = field(repr=False)
    computed: int = 0
    cached: int = 0


# ---------------------------------------------------------------------------------------------
# planning side: missions, models and policies per pairing


@dataclass(frozen=True)
class _Prepared:
    pairing: Pairing
    mission: Any  # the nominal planning Mission
    likelihoods: tuple[np.ndarray, ...] = field(repr=False)
    truth_text: str | None = field(repr=False)
    nominal_rate: float = 0.03


def _prepare(p: Pairing, built: dict[str, tuple]) -> _Prepared:
    """Load a pairing's missions; `built` shares (mission, model) between pairings that plan
    with the same mission (pgmpy inference runs once per mission)."""
    from lifedet import mission as M
    from lifedet.model import build_model

    if p.planning not in built:
        mission = M.load(p.planning)
        if mission.kind != "bayesnet":
            raise InputError(f"{mission.source}: experiments need a bayesnet mission")
        built[p.planning] = (mission, build_model(mission))
    mission, model = built[p.planning]
    truth_text = None
    if p.truth is not None:
        truth = M.load(p.truth)
        from lifedet.simulate import check_compatible

        check_compatible(model, truth)
        truth_text = truth.text
    return _Prepared(pairing=p, mission=mission, likelihoods=model.likelihoods,
                     truth_text=truth_text, nominal_rate=mission.accumulation.rate)


def _effective(prep: _Prepared, lam: float | None, rate: float | None) -> tuple[str, str]:
    """(mission text, model fingerprint) at λ and accumulation rate (None: the file's)."""
    from lifedet.model import build_model

    m = prep.mission.with_overrides(lam=lam, accumulation_rate=None if rate is None or
                                    _same(rate, prep.nominal_rate) else rate)
    return m.text, build_model(m, likelihoods=prep.likelihoods).fingerprint


def _same(a: float, b: float) -> bool:
    return abs(a - b) < 1e-12


def _key(obj: dict) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:32]


def policy_hash(policy) -> str:
    """Hash of what a policy does (vectors, actions, volumes, model); ignores solver timing."""
    h = hashlib.sha256()
    for arr in (policy.alpha, policy.action, policy.volume):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(policy.model_fingerprint.encode())
    return h.hexdigest()[:32]


# ---------------------------------------------------------------------------------------------
# work items (plain dicts, so they cross process boundaries) and the worker


def _work(job: dict) -> dict:
    """Run one job in a worker: solve a policy or roll out one controller. Writes its result
    to the cache atomically and returns a small summary."""
    from lifedet import mission as M
    from lifedet.model import build_model

    mission = M.loads(job["mission_text"], source=job["source"])
    model = build_model(mission, likelihoods=job["likelihoods"])
    if job["kind"] == "solve":
        from lifedet import solvers

        sol = solvers.run(model, SOLVER, precision=job["precision"], timeout=job["timeout"], seed=0)
        policy = sol.to_policy(model, mission.text, mission.reward.lam)
        policy.save(job["path"])
        return {"path": job["path"], "stop_reason": sol.stop_reason}
    from lifedet import simulate as S

    truth = M.loads(job["truth_text"], source="truth") if job["truth_text"] is not None else None
    env = S.environment(model, mission, truth=truth, continuous=job["continuous"],
                        accumulation_rate=job["env_rate"])
    c = job["controller"]
    if c["kind"] == "policy":
        from lifedet.policy import AlphaVectorPolicy

        controller = S.PolicyController(AlphaVectorPolicy.load(c["path"]))
    else:
        from lifedet.conops import conops

        controller = conops(model, c["variant"], c["t_biotic"], c["t_abiotic"])
    met = S.simulate(env, controller, episodes=job["episodes"], steps=job["steps"], seed=job["seed"])
    write_text(job["path"], json.dumps({"key": job["key"], "metrics": met.to_dict()}, sort_keys=True))
    return {"path": job["path"]}


def _execute(jobs: list[dict], workers: int, label: str, quiet: bool) -> None:
    from lifedet.progress import ProgressBar

    if not jobs:
        return
    bar = ProgressBar(len(jobs), label, quiet=quiet)
    if workers <= 1 or len(jobs) == 1:
        for j in jobs:
            _work(j)
            bar.update()
        return
    ctx = multiprocessing.get_context("spawn")  # no fork of a process holding pgmpy/matplotlib
    ex = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx)
    try:
        futures = [ex.submit(_work, j) for j in jobs]
        for f in as_completed(futures):
            f.result()
            bar.update()
    except BaseException:
        ex.shutdown(wait=True, cancel_futures=True)
        raise
    ex.shutdown(wait=True)


# ---------------------------------------------------------------------------------------------
# the plan: which policies and runs a command needs


@dataclass
class _Plan:
    """Mutable while the plan is assembled (one run); rows refer to runs by key."""

    cfg: Config
    cache: Path
    preps: dict[str, _Prepared]
    solves: dict[str, dict] = field(default_factory=dict)  # key -> job
    runs: dict[str, dict] = field(default_factory=dict)  # key -> job
    rows: list[dict] = field(default_factory=list)
    models: dict[tuple, tuple] = field(default_factory=dict)  # (pairing, λ, rate) -> (text, fingerprint)
    hashes: dict[str, str] = field(default_factory=dict)  # policy path -> policy_hash

    def effective(self, prep: _Prepared, lam: float | None, rate: float | None) -> tuple:
        k = (prep.pairing.key, lam, rate)
        if k not in self.models:
            self.models[k] = _effective(prep, lam, rate)
        return self.models[k]

    def policy_id(self, path: str) -> str:
        if path not in self.hashes:
            from lifedet.policy import AlphaVectorPolicy

            self.hashes[path] = policy_hash(AlphaVectorPolicy.load(path))
        return self.hashes[path]

    def policy(self, prep: _Prepared, lam: float, rate: float | None) -> str:
        """Register the solve of (λ, rate); returns the policy's cache path."""
        text, fp = self.effective(prep, lam, rate)
        key = _key({"v": EXPERIMENT_VERSION, "solver": SOLVER, "model": fp,
                    "precision": self.cfg.precision, "timeout": self.cfg.timeout, "seed": 0})
        path = str(self.cache / "policies" / f"{key}.npz")
        self.solves.setdefault(key, {"kind": "solve", "key": key, "path": path, "mission_text": text,
                                     "source": prep.mission.source, "likelihoods": prep.likelihoods,
                                     "precision": self.cfg.precision, "timeout": self.cfg.timeout})
        return path

    def run(self, prep: _Prepared, controller: dict, lam: float | None, solve_rate: float | None,
            env_rate: float | None, meta: dict) -> None:
        """Register a rollout; controller {'kind': 'policy', 'path'} needs the policy solved."""
        text, fp = self.effective(prep, lam, solve_rate)
        ctrl = dict(controller)
        if ctrl["kind"] == "policy":
            ctrl_id = {"policy": self.policy_id(ctrl["path"])}
        else:
            ctrl_id = {k: ctrl[k] for k in ("variant", "t_biotic", "t_abiotic")}
        model_rate = solve_rate if solve_rate is not None else prep.nominal_rate
        env = None if env_rate is None or _same(env_rate, model_rate) else env_rate
        truth_id = None if prep.truth_text is None else hashlib.sha256(prep.truth_text.encode()).hexdigest()
        cfg = self.cfg
        key = _key({"v": EXPERIMENT_VERSION, "model": fp, "controller": ctrl_id,
                    "truth": truth_id, "continuous": prep.pairing.continuous, "env_rate": env,
                    "episodes": cfg.episodes, "steps": cfg.steps, "seed": cfg.seed,
                    "sim": _sim_version()})
        path = str(self.cache / "runs" / f"{key}.json")
        self.runs.setdefault(key, {"kind": "run", "key": key, "path": path, "mission_text": text,
                                   "source": prep.mission.source, "likelihoods": prep.likelihoods,
                                   "truth_text": prep.truth_text, "continuous": prep.pairing.continuous,
                                   "env_rate": env, "controller": ctrl, "episodes": cfg.episodes,
                                   "steps": cfg.steps, "seed": cfg.seed})
        self.rows.append({**meta, "pairing": prep.pairing.key, "run": key,
                          "model_fingerprint": fp,
                          "policy_hash": ctrl_id.get("policy", ""), "seed": cfg.seed,
                          "episodes": cfg.episodes, "steps": cfg.steps,
                          "solve_rate": model_rate if ctrl["kind"] == "policy" else None,
                          "env_rate": env_rate if env_rate is not None else model_rate})


def _sim_version() -> str:
    from lifedet.simulate import SIM_VERSION

    return SIM_VERSION


def _pareto_policies(plan: _Plan) -> None:
    for prep in plan.preps.values():
        if prep.pairing.pareto:
            for lam in plan.cfg.lambdas:
                plan.policy(prep, lam, None)


def _offnominal_policies(plan: _Plan) -> None:
    for prep in plan.preps.values():
        for lam in plan.cfg.highlight:
            plan.policy(prep, lam, None)
            for r in plan.cfg.rates:
                plan.policy(prep, lam, r)


def _pareto_runs(plan: _Plan) -> None:
    cfg = plan.cfg
    for prep in plan.preps.values():
        if not prep.pairing.pareto:
            continue
        for lam in cfg.lambdas:
            path = plan.policy(prep, lam, None)
            plan.run(prep, {"kind": "policy", "path": path}, lam, None, None,
                     {"section": "pareto", "method": "sarsop", "variant": "", "lambda": lam,
                      "t_biotic": None, "t_abiotic": None, "policy_mode": "nominal"})
        for variant in prep.pairing.conops_variants:
            for tb in cfg.t_biotic:
                for ta in cfg.t_abiotic:
                    plan.run(prep, {"kind": "conops", "variant": variant, "t_biotic": tb,
                                    "t_abiotic": ta}, None, None, None,
                             {"section": "pareto", "method": "conops", "variant": variant,
                              "lambda": None, "t_biotic": tb, "t_abiotic": ta, "policy_mode": ""})


def _offnominal_runs(plan: _Plan) -> None:
    cfg = plan.cfg
    tb, ta = cfg.conops_thresholds
    for prep in plan.preps.values():
        for r in cfg.rates:
            for lam in cfg.highlight:
                plan.run(prep, {"kind": "policy", "path": plan.policy(prep, lam, r)}, lam, r, r,
                         {"section": "offnominal", "method": "sarsop", "variant": "", "lambda": lam,
                          "t_biotic": None, "t_abiotic": None, "policy_mode": "re-solved"})
                plan.run(prep, {"kind": "policy", "path": plan.policy(prep, lam, None)}, lam, None, r,
                         {"section": "offnominal", "method": "sarsop", "variant": "", "lambda": lam,
                          "t_biotic": None, "t_abiotic": None, "policy_mode": "nominal fixed"})
            for variant in prep.pairing.conops_variants:
                plan.run(prep, {"kind": "conops", "variant": variant, "t_biotic": tb, "t_abiotic": ta},
                         None, None, r, {"section": "offnominal", "method": "conops",
                                         "variant": variant, "lambda": None, "t_biotic": tb,
                                         "t_abiotic": ta, "policy_mode": ""})


# ---------------------------------------------------------------------------------------------
# the command


WHICH = ("pareto", "offnominal", "all")


def run(which: str, cfg: Config, out: str | Path, *, jobs: int = 1, quiet: bool = False) -> ExperimentResult:
    """Plan, solve (pool), roll out (pool), then write runs.csv, results.json, figures, index.html."""
    if which not in WHICH:
        raise InputError(f"experiment: expected one of {', '.join(WHICH)}, got '{which}'")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    cache = out / ".cache"
    (cache / "policies").mkdir(parents=True, exist_ok=True)
    (cache / "runs").mkdir(parents=True, exist_ok=True)
    keys = [p.key for p in cfg.pairings]
    if len(set(keys)) != len(keys):
        raise InputError("experiment: pairing keys must be unique")
    built: dict[str, tuple] = {}
    plan = _Plan(cfg=cfg, cache=cache, preps={p.key: _prepare(p, built) for p in cfg.pairings})
    do_pareto, do_off = which in ("pareto", "all"), which in ("offnominal", "all")

    if do_pareto:
        _pareto_policies(plan)
    if do_off:
        _offnominal_policies(plan)
    todo = [j for j in plan.solves.values() if not Path(j["path"]).exists()]
    cached = len(plan.solves) - len(todo)
    _execute(todo, jobs, "solve", quiet)
    computed = len(todo)

    if do_pareto:
        _pareto_runs(plan)
    if do_off:
        _offnominal_runs(plan)
    todo = [j for j in plan.runs.values() if _load_run(j["path"], j["key"]) is None]
    cached += len(plan.runs) - len(todo)
    _execute(todo, jobs, "rollouts", quiet)
    computed += len(todo)

    rows = []
    for r in plan.rows:
        met = _load_run(plan.runs[r["run"]]["path"], r["run"])
        if met is None:  # pragma: no cover - a worker failed without raising
            raise RuntimeError(f"run {r['run']} produced no result")
        rows.append({**r, "metrics": met})
    summary = _summarise(cfg, rows, plan)
    result = ExperimentResult(which=which, out=str(out), config=cfg, rows=tuple(rows),
                              summary=summary, computed=computed, cached=cached)
    _write_outputs(result, plan, do_pareto)
    return result


def _load_run(path: str, key: str) -> dict | None:
    """Cached metrics, or None if absent or unreadable (then the run is recomputed)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    if not isinstance(data, dict) or data.get("key") != key or "metrics" not in data:
        return None
    return data["metrics"]


# ---------------------------------------------------------------------------------------------
# summary


def _pooled(m: dict) -> tuple[float | None, float | None]:
    return m["fnr"]["value"], m["fpr"]["value"]


def _paper(m: dict) -> tuple[float | None, float | None]:
    return m["paper_fnr"]["value"], m["paper_fpr"]["value"]


def _mean_err(pair: tuple) -> float:
    a, b = pair
    return math.inf if a is None or b is None else (a + b) / 2


def _summarise(cfg: Config, rows: list[dict], plan: _Plan) -> dict:
    out: dict[str, Any] = {"pairings": {}}
    for key, prep in plan.preps.items():
        mine = [r for r in rows if r["pairing"] == key]
        s: dict[str, Any] = {"label": prep.pairing.label, "planning": prep.pairing.planning,
                             "truth": prep.pairing.truth or "(its own CPDs)",
                             "continuous": prep.pairing.continuous}
        sweep = [r for r in mine if r["section"] == "pareto" and r["method"] == "sarsop"]
        if sweep:
            s["highlight"] = {f"{lam:g}": _brief(r) for lam in cfg.highlight
                              for r in sweep if _same(r["lambda"], lam)}
            s["no_declarations"] = [r["lambda"] for r in sweep if r["metrics"]["declarations"] == 0]
            best = {}
            for variant in prep.pairing.conops_variants:
                grid_rows = [r for r in mine if r["section"] == "pareto" and r["method"] == "conops"
                             and r["variant"] == variant]
                if grid_rows:
                    bp = min(grid_rows, key=lambda r: _mean_err(_pooled(r["metrics"])))
                    bq = min(grid_rows, key=lambda r: _mean_err(_paper(r["metrics"])))
                    best[variant] = {"by_pooled": _brief(bp), "by_paper": _brief(bq)}
            s["best_conops"] = best
            bs = min(sweep, key=lambda r: _mean_err(_pooled(r["metrics"])))
            bsp = min(sweep, key=lambda r: _mean_err(_paper(r["metrics"])))
            s["best_sarsop"] = {"by_pooled": _brief(bs), "by_paper": _brief(bsp)}
        off = [r for r in mine if r["section"] == "offnominal"]
        if off:
            s["offnominal"] = _offnominal_table(cfg, prep, off)
        out["pairings"][key] = s
    return out


def _brief(r: dict) -> dict:
    m = r["metrics"]
    return {"lambda": r["lambda"], "t_biotic": r["t_biotic"], "t_abiotic": r["t_abiotic"],
            "variant": r["variant"], "fnr": m["fnr"]["value"], "fnr_ci": m["fnr"]["ci95"],
            "fpr": m["fpr"]["value"], "fpr_ci": m["fpr"]["ci95"],
            "paper_fnr": m["paper_fnr"]["value"], "paper_fpr": m["paper_fpr"]["value"],
            "paper_fpr_package": m["paper_fpr_package"]["value"],
            "declarations_per_episode": m["declarations_per_episode"],
            "zero_likelihood": m["zero_likelihood"], "run": r["run"]}


def _method_label(r: dict) -> str:
    if r["method"] == "sarsop":
        return f"SARSOP λ = {r['lambda']:g} ({r['policy_mode']})"
    name = {"algorithm1": "Algorithm 1", "authors": "authors' code"}.get(r["variant"], r["variant"])
    return f"ConOps {name} (T_biotic {r['t_biotic']:g}, T_abiotic {r['t_abiotic']:g})"


def _offnominal_table(cfg: Config, prep: _Prepared, off: list[dict]) -> list[dict]:
    """One entry per method: per rate the pooled and paper rates beside the paper's numbers."""
    methods: dict[str, dict] = {}
    for r in off:
        label = _method_label(r)
        ent = methods.setdefault(label, {"method": label, "rates": {}})
        paper_key = ("sarsop", r["lambda"]) if r["method"] == "sarsop" else ("conops", None)
        reported = PAPER_TABLE.get(paper_key, {})
        rep = next((v for k, v in reported.items() if _same(k, r["env_rate"])), None)
        ent["rates"][f"{r['env_rate']:g}"] = {**_brief(r), "paper_reported_fnr": rep and rep[0] / 100,
                                            "paper_reported_fpr": rep and rep[1] / 100}
    return list(methods.values())


def _pct(v: float | None, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if 0 < v < 0.001:
        return f"{100 * v:.2g} %"
    return f"{100 * v:.{digits}f} %"


def format_summary(res: ExperimentResult) -> str:
    """The headline numbers as text (stdout of `lifedet experiment`)."""
    cfg = res.config
    lines = [f"lifedet experiment {res.which}: {cfg.episodes} episodes × {cfg.steps} steps, "
             f"seed {cfg.seed}, SARSOP precision {cfg.precision:g}",
             "rates: pooled = declarations only (95 % Wilson CI); paper = the authors' per-episode "
             "metric (discarded biotic samples count as missed detections)"]
    for key, s in res.summary["pairings"].items():
        lines += ["", f"[{key}] {s['label']}"]
        for lam, b in s.get("highlight", {}).items():
            lines.append(f"  SARSOP λ={lam:<6} pooled FNR {_pct(b['fnr'])}, FPR {_pct(b['fpr'])}; "
                         f"paper FNR {_pct(b['paper_fnr'])}, FPR {_pct(b['paper_fpr'])} "
                         f"(package counter {_pct(b['paper_fpr_package'])})")
        for variant, b in s.get("best_conops", {}).items():
            p, q = b["by_pooled"], b["by_paper"]
            lines.append(f"  best ConOps {variant}: by pooled (T_b {p['t_biotic']:g}, T_a "
                         f"{p['t_abiotic']:g}) FNR {_pct(p['fnr'])}, FPR {_pct(p['fpr'])}; by "
                         f"paper metric (T_b {q['t_biotic']:g}, T_a {q['t_abiotic']:g}) FNR "
                         f"{_pct(q['paper_fnr'])}, FPR {_pct(q['paper_fpr'])}")
        if s.get("no_declarations"):
            lines.append(f"  no declarations at all (rates undefined) for λ = "
                         f"{', '.join(f'{v:g}' for v in s['no_declarations'])}")
        if "offnominal" in s:
            rates = [f"{r:g}" for r in cfg.rates]
            lines.append("  off-nominal (pooled | paper metric | paper reported); FPR rows add "
                         "[package counter]")
            lines.append("    " + f"{'method':<58}" + "".join(f"{'v_acc ' + r:>44}" for r in rates))
            for ent in s["offnominal"]:
                for metric in ("fnr", "fpr"):
                    cells = []
                    for r in rates:
                        e = ent["rates"].get(r)
                        extra = f" [{_pct(e['paper_fpr_package'])}]" if e and metric == "fpr" else ""
                        cells.append("–" if e is None else
                                     f"{_pct(e[metric])} | {_pct(e['paper_' + metric])} | "
                                     f"{_pct(e['paper_reported_' + metric], 1)}{extra}")
                    lines.append(f"    {ent['method'][:52] + ' ' + metric.upper():<58}"
                                 + "".join(f"{c:>44}" for c in cells))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# outputs

CSV_FIELDS = ("section", "pairing", "method", "variant", "lambda", "t_biotic", "t_abiotic",
              "policy_mode", "solve_rate", "env_rate", "seed", "episodes", "steps", "declarations",
              "tp", "fn", "fp", "tn", "fnr", "fnr_lo", "fnr_hi", "fpr", "fpr_lo", "fpr_hi",
              "paper_fnr", "paper_fnr_undefined", "paper_fpr", "paper_fpr_undefined",
              "paper_fpr_package",
              "declarations_per_episode", "steps_per_declaration", "volume_per_declaration",
              "discarded_biotic", "discarded_abiotic", "zero_likelihood", "impossible_under_truth",
              "informative_uses", "mean_reward", "policy_hash", "model_fingerprint", "run")


def _csv(rows: tuple[dict, ...]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        m = r["metrics"]
        c = m["confusion"]
        w.writerow({**{k: ("" if r.get(k) is None else r.get(k)) for k in CSV_FIELDS if k in r},
                    "declarations": m["declarations"], **c,
                    "fnr": _c(m["fnr"]["value"]), "fnr_lo": m["fnr"]["ci95"][0], "fnr_hi": m["fnr"]["ci95"][1],
                    "fpr": _c(m["fpr"]["value"]), "fpr_lo": m["fpr"]["ci95"][0], "fpr_hi": m["fpr"]["ci95"][1],
                    "paper_fnr": _c(m["paper_fnr"]["value"]), "paper_fnr_undefined": m["paper_fnr"]["undefined"],
                    "paper_fpr": _c(m["paper_fpr"]["value"]), "paper_fpr_undefined": m["paper_fpr"]["undefined"],
                    "paper_fpr_package": _c(m["paper_fpr_package"]["value"]),
                    **{k: _c(m[k]) for k in ("declarations_per_episode", "steps_per_declaration",
                                             "volume_per_declaration", "discarded_biotic",
                                             "discarded_abiotic", "zero_likelihood",
                                             "impossible_under_truth", "informative_uses",
                                             "mean_reward")}})
    return buf.getvalue()


def _c(v) -> Any:
    return "" if v is None else v


def _write_outputs(res: ExperimentResult, plan: _Plan, figures: bool) -> None:
    out = Path(res.out)
    cfg = res.config
    write_text(out / "runs.csv", _csv(res.rows))
    write_text(out / "results.json", json.dumps(
        {"which": res.which, "config": _config_dict(cfg), "summary": res.summary,
         "runs": list(res.rows)}, indent=1, sort_keys=True))
    figs: list[dict] = []
    if figures:
        figs = _figures(res, plan)
    write_text(out / "index.html", render_html(res, figs))


def _config_dict(cfg: Config) -> dict:
    from dataclasses import asdict

    return asdict(cfg)


def _figures(res: ExperimentResult, plan: _Plan) -> list[dict]:
    from lifedet import plots
    from lifedet.policy import AlphaVectorPolicy

    cfg, out = res.config, Path(res.out)
    figs = []
    colours = {"sarsop": "#2471a3", "algorithm1": "#c0392b", "authors": "#e67e22"}
    names = {"algorithm1": "ConOps Algorithm 1", "authors": "ConOps authors' code"}
    for key, prep in plan.preps.items():
        if not prep.pairing.pareto:
            continue
        mine = [r for r in res.rows if r["pairing"] == key and r["section"] == "pareto"]
        panels = []
        for metric, title in (("", "pooled over declarations (headline)"),
                              ("paper_", "paper's metric (per-episode mean, discarded biotic = FN)")):
            series = []
            sar = [r for r in mine if r["method"] == "sarsop"]
            series.append({"label": f"SARSOP λ ∈ [{min(cfg.lambdas):g}, {max(cfg.lambdas):g}]",
                           "x": [_f(r["metrics"][metric + "fpr"]["value"]) for r in sar],
                           "y": [_f(r["metrics"][metric + "fnr"]["value"]) for r in sar],
                           "color": colours["sarsop"], "frontier": True})
            for variant in prep.pairing.conops_variants:
                cr = [r for r in mine if r["method"] == "conops" and r["variant"] == variant]
                series.append({"label": names.get(variant, variant) + " (threshold grid)",
                               "x": [_f(r["metrics"][metric + "fpr"]["value"]) for r in cr],
                               "y": [_f(r["metrics"][metric + "fnr"]["value"]) for r in cr],
                               "color": colours.get(variant, "#7f8c8d"), "marker": "s"})
            low = [r for r in sar if r["lambda"] <= 0.8 + 1e-9]
            panels.append({"title": title, "xlabel": "FPR", "ylabel": "FNR",
                           "series": series, "inset": _inset(low, metric),
                           "inset_title": "SARSOP λ ≤ 0.8"})
        name = f"pareto-{key}.svg"
        plots.plot_pareto(panels, out / name, title=f"Pareto: {prep.pairing.label}")
        figs.append({"file": name, "pairing": key, "title": f"Pareto frontier — {prep.pairing.label}",
                     "caption": "FNR against FPR for every λ of the sweep (blue) and every ConOps "
                                "threshold pair (red/orange); the inset zooms on the SARSOP "
                                "policies with λ ≤ 0.8."})
        pols = {lam: AlphaVectorPolicy.load(plan.policy(prep, lam, None)) for lam in cfg.highlight}
        maps = []
        beliefs = np.linspace(0.0, 1.0, 501)
        for lam, pol in pols.items():
            X = pol.n_volumes
            xx, bb = np.meshgrid(np.arange(X), beliefs, indexing="ij")
            acts = pol.regions.actions(xx.ravel(), bb.ravel()).reshape(X, len(beliefs))
            maps.append({"title": f"λ = {lam:g}", "actions": acts, "beliefs": beliefs})
        name = f"action-maps-{key}.svg"
        plots.plot_action_maps(maps, pols[cfg.highlight[0]].action_names, out / name)
        figs.append({"file": name, "pairing": key, "title": f"Action maps — {prep.pairing.label}",
                     "caption": "The policy's action at each belief P(biotic) and sample volume "
                                f"(λ = {', '.join(f'{v:g}' for v in cfg.highlight)})."})
        pol = AlphaVectorPolicy.load(plan.policy(prep, cfg.alpha_lambda, None))
        x = int(round(cfg.alpha_volume * (pol.n_volumes - 1)))
        s, e = pol.start[x], pol.start[x + 1]
        name = f"alpha-vectors-{key}.svg"
        plots.plot_alpha_vectors(pol.alpha[s:e], pol.action[s:e], pol.action_names,
                                 f"alpha vectors at volume {x} (λ = {cfg.alpha_lambda:g}, "
                                 f"{e - s} vectors) — {prep.pairing.key}", out / name)
        figs.append({"file": name, "pairing": key, "title": f"Alpha vectors — {prep.pairing.label}",
                     "caption": f"Every alpha vector of volume level {x} ({100 * cfg.alpha_volume:g} % "
                                f"of capacity) for λ = {cfg.alpha_lambda:g}; black: the upper "
                                "envelope (the policy's value)."})
    return figs


def _f(v) -> float:
    return math.nan if v is None else float(v)


def _inset(rows: list[dict], metric: str) -> tuple[float, float, float, float] | None:
    xs = np.array([_f(r["metrics"][metric + "fpr"]["value"]) for r in rows])
    ys = np.array([_f(r["metrics"][metric + "fnr"]["value"]) for r in rows])
    ok = np.isfinite(xs) & np.isfinite(ys)
    if not ok.any():
        return None
    return (float(xs[ok].min()), float(xs[ok].max()), float(ys[ok].min()), float(ys[ok].max()))


# ---------------------------------------------------------------------------------------------
# index.html (jinja2, autoescape: every value is escaped)

HTML = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<title>lifedet experiments — {{ which }}</title>
<style>
body { font-family: system-ui, sans-serif; max-width: 1200px; margin: 2em auto; padding: 0 1em; color: #222; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
img { max-width: 100%; border: 1px solid #eee; }
.note { color: #555; font-size: 0.9em; }
</style></head><body>
<h1>lifedet experiments: {{ which }}</h1>
<p>{{ episodes }} episodes × {{ steps }} steps per run, seed {{ seed }} for every run (common
random numbers); SARSOP precision {{ precision }}. Every run is in <a href="runs.csv">runs.csv</a>
and <a href="results.json">results.json</a>.</p>
<p class="note"><b>Pooled</b> FNR = declared abiotic / declarations on biotic samples and FPR =
declared biotic / declarations on abiotic samples, over all declarations of all episodes, with
95 % Wilson intervals: classification error only (the headline). <b>Paper</b> = the metric as
the authors' code computes it: per-episode rates averaged over episodes, each accumulation
while the sample is biotic counted as a missed detection, declarations at the last step not
counted, episodes with an undefined rate skipped. Definitions: README, section
"Simulation and experiments".</p>
{% for p in pairings %}
<h2>{{ p.key }}: {{ p.label }}</h2>
<p class="note">planning model <code>{{ p.planning }}</code>; test network <code>{{ p.truth }}</code>{% if p.continuous %} (continuous){% endif %}</p>
{% if p.highlight %}
<table><tr><th>policy (nominal rate)</th><th>pooled FNR</th><th>95 % CI</th><th>pooled FPR</th><th>95 % CI</th><th>paper FNR</th><th>paper FPR</th><th>package FPR</th><th>declarations / episode</th><th>zero-likelihood outcomes</th></tr>
{% for row in p.highlight %}<tr><td>{{ row.name }}</td><td>{{ row.fnr }}</td><td>{{ row.fnr_ci }}</td><td>{{ row.fpr }}</td><td>{{ row.fpr_ci }}</td><td>{{ row.paper_fnr }}</td><td>{{ row.paper_fpr }}</td><td>{{ row.package }}</td><td>{{ row.dpe }}</td><td>{{ row.zero }}</td></tr>
{% endfor %}</table>
{% endif %}
{% for f in p.figures %}<h3>{{ f.title }}</h3><p><img src="{{ f.file }}" alt="{{ f.title }}"></p><p class="note">{{ f.caption }}</p>
{% endfor %}
{% if p.offnominal %}
<h3>Off-nominal accumulation (paper Table IV)</h3>
<table><tr><th rowspan="2">method</th><th rowspan="2">metric</th>{% for r in rates %}<th colspan="4">v_acc = {{ r }}</th>{% endfor %}</tr>
<tr>{% for r in rates %}<th>pooled [95 % CI]</th><th>paper metric</th><th>package counter</th><th>paper reported</th>{% endfor %}</tr>
{% for row in p.offnominal %}<tr><td>{{ row.method }}</td><td>{{ row.metric }}</td>{% for c in row.cells %}<td>{{ c.pooled }}</td><td>{{ c.paper }}</td><td>{{ c.package }}</td><td>{{ c.reported }}</td>{% endfor %}</tr>
{% endfor %}</table>
<p class="note">Package counter: the FPR of the authors' final package version (commit 3177174),
which also counts every accumulation on an abiotic sample as a false positive (its FNR equals
the paper metric's).</p>
{% endif %}
{% endfor %}
</body></html>
"""


def render_html(res: ExperimentResult, figs: list[dict]) -> str:
    import jinja2

    cfg = res.config
    env = jinja2.Environment(autoescape=True, undefined=jinja2.StrictUndefined)
    rates = [f"{r:g}" for r in cfg.rates]
    pairings = []
    for key, s in res.summary["pairings"].items():
        hl = []
        for lam, b in s.get("highlight", {}).items():
            hl.append(_hrow(f"SARSOP λ = {lam}", b))
        for variant, b in s.get("best_conops", {}).items():
            p, q = b["by_pooled"], b["by_paper"]
            hl.append(_hrow(f"best ConOps {variant} by pooled error (T_biotic {p['t_biotic']:g}, "
                            f"T_abiotic {p['t_abiotic']:g})", p))
            hl.append(_hrow(f"best ConOps {variant} by paper metric (T_biotic {q['t_biotic']:g}, "
                            f"T_abiotic {q['t_abiotic']:g})", q))
        if "best_sarsop" in s:
            hl.append(_hrow(f"best SARSOP by pooled error (λ = {s['best_sarsop']['by_pooled']['lambda']:g})",
                            s["best_sarsop"]["by_pooled"]))
            hl.append(_hrow(f"best SARSOP by paper metric (λ = {s['best_sarsop']['by_paper']['lambda']:g})",
                            s["best_sarsop"]["by_paper"]))
        off = []
        for ent in s.get("offnominal", []):
            for metric in ("fnr", "fpr"):
                cells = []
                for r in rates:
                    e = ent["rates"].get(r)
                    cells.append({"pooled": "–", "paper": "–", "package": "–", "reported": "–"}
                                 if e is None else
                                 {"pooled": f"{_pct(e[metric])} [{_pct(e[metric + '_ci'][0])}, "
                                            f"{_pct(e[metric + '_ci'][1])}]",
                                  "paper": _pct(e["paper_" + metric]),
                                  "package": _pct(e["paper_fpr_package"] if metric == "fpr"
                                                  else e["paper_fnr"]),
                                  "reported": _pct(e["paper_reported_" + metric], 1)})
                off.append({"method": ent["method"], "metric": metric.upper(), "cells": cells})
        pairings.append({"key": key, "label": s["label"], "planning": s["planning"],
                         "truth": s["truth"], "continuous": s["continuous"], "highlight": hl,
                         "figures": [f for f in figs if f["pairing"] == key], "offnominal": off})
    return env.from_string(HTML).render(which=res.which, episodes=cfg.episodes, steps=cfg.steps,
                                        seed=cfg.seed, precision=f"{cfg.precision:g}",
                                        pairings=pairings, rates=rates)


def _hrow(name: str, b: dict) -> dict:
    return {"name": name, "fnr": _pct(b["fnr"]), "fpr": _pct(b["fpr"]),
            "fnr_ci": f"[{_pct(b['fnr_ci'][0])}, {_pct(b['fnr_ci'][1])}]",
            "fpr_ci": f"[{_pct(b['fpr_ci'][0])}, {_pct(b['fpr_ci'][1])}]",
            "paper_fnr": _pct(b["paper_fnr"]), "paper_fpr": _pct(b["paper_fpr"]),
            "package": _pct(b["paper_fpr_package"]), "dpe": f"{b['declarations_per_episode']:.2f}", "zero": b["zero_likelihood"]}


def tiny_config(**kw) -> Config:
    """A small configuration for tests and smoke runs (few λ, few thresholds, small N/T)."""
    base = Config(lambdas=(0.72, 0.935), t_biotic=(0.95, 1.0), t_abiotic=(0.0, 0.05),
                  episodes=200, steps=60, precision=1e-3)
    return replace(base, **kw)
