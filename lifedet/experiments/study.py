"""`lifedet study robustness`: how a fixed policy holds up when the experts' CPDs are off.

The mission's `[uncertainty]` table (`lifedet.uncertainty`) says how far each CPD may be off.
Draw i (a function of (seed, i) alone) is one perturbed mission; for each draw the study

* **verifies** the fixed policy against the spec set with the draw's model in the verifier's
  place — the mechanism of `robust_to`: the same policy, the verifier's beliefs and outcome
  probabilities from the draw's likelihoods. The verifier's belief is a posterior that starts
  where the onboard belief starts, so its model keeps the planning prior (the draw's prior
  enters the simulation only). The verifier is not imported here (docs/architecture.md: only
  the CLI imports `verify`): the caller passes a `Verifier` (`verify.study.DrawVerifier`);
* **simulates** the policy as it flies: beliefs updated with the *planning* model's
  likelihoods, outcomes and life states drawn from the draw (`lifedet.simulate.environment(
  planning, mission, truth=draw)`), every draw with the same rollout seed (common random
  numbers: differences between draws are the models', not Monte Carlo noise);
* with `resolve`, **re-solves** SARSOP on the draw and simulates that policy on the same truth
  and seed: the difference in mean reward is the price of not knowing the model.

The nominal model runs the same way (row `draw = -1`, `nominal.json`) as the reference the
summary compares with. Work runs on a backend (`lifedet.experiments.backends`: in process, a
local pool, or Dask); rows are appended to DIR/rows.jsonl and DIR/rows.csv as they arrive
(each line written whole and flushed), so an interrupted study keeps what it finished and
`resume=True` computes only the missing draws. A finished study rewrites both files sorted by
draw, so its folder is byte-identical whatever the backend and worker count, then writes
summary.json, summary.txt and the figures (atomically). `summarise` / `load_summary` return
the summary as data (for the HTML report).
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from lifedet.errors import InputError
from lifedet.fileio import write_text
from lifedet.metrics import Metrics, Rate, wilson

STUDY_SCHEMA = "lifedet-study/1"
STUDY_VERSION = "1"  # part of a study's identity: bump when a row's meaning changes
NOMINAL = -1  # the draw index of the nominal model
MANIFEST, ROWS_JSONL, ROWS_CSV, NOMINAL_JSON = "study.json", "rows.jsonl", "rows.csv", "nominal.json"
SUMMARY_JSON, SUMMARY_TXT = "summary.json", "summary.txt"
FIG_RATES, FIG_FAILURES = "fnr-fpr.svg", "property-failures.svg"
SEVERITY_RANK = {"minor": 0, "major": 1, "critical": 2}
WORST_SHOWN = 10  # failing draws listed in summary.txt (summary.json has them all)


# ---------------------------------------------------------------------------------------------
# what the caller supplies


class VerdictRecord(Protocol):
    """One property's verdict on one draw (`verify.study.PropertyVerdict` is one)."""

    @property
    def id(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def scope(self) -> str: ...
    @property
    def severity(self) -> str: ...
    @property
    def status(self) -> str: ...
    @property
    def lower(self) -> float | None: ...
    @property
    def upper(self) -> float | None: ...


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


# ---------------------------------------------------------------------------------------------
# one row per draw


@dataclass(frozen=True)
class PropertyResult:
    id: str
    kind: str
    scope: str
    severity: str
    status: str  # PROVED | VIOLATED | INCONCLUSIVE
    lower: float | None
    upper: float | None

    @classmethod
    def of(cls, v: VerdictRecord) -> PropertyResult:
        return cls(id=v.id, kind=v.kind, scope=v.scope, severity=v.severity, status=v.status,
                   lower=v.lower, upper=v.upper)


@dataclass(frozen=True)
class DrawRow:
    """The results of one draw (`draw = -1`: the nominal model)."""

    draw: int
    model_fingerprint: str  # the model the verifier checked (draw's likelihoods, planning prior)
    prior_biotic: float  # the draw's P(biotic): how often a new sample is biotic in the rollouts
    divergence: float  # max over instruments and classes of KL(draw ‖ planning), nats
    properties: tuple[PropertyResult, ...]
    fixed: Metrics  # the fixed policy's rollouts
    resolved: Metrics | None = None  # the policy re-solved on the draw, same truth and seed

    @property
    def violated(self) -> tuple[str, ...]:
        return tuple(p.id for p in self.properties if p.status == "VIOLATED")

    @property
    def pooled_error(self) -> float:
        """FNR + FPR of the fixed policy (NaN when either is undefined)."""
        return self.fixed.fnr.value + self.fixed.fpr.value

    def to_dict(self) -> dict[str, Any]:
        return {"draw": self.draw, "model_fingerprint": self.model_fingerprint,
                "prior_biotic": self.prior_biotic, "divergence": self.divergence,
                "properties": [asdict(p) for p in self.properties], "fixed": self.fixed.to_dict(),
                "resolved": None if self.resolved is None else self.resolved.to_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DrawRow:
        return cls(draw=int(d["draw"]), model_fingerprint=str(d["model_fingerprint"]),
                   prior_biotic=float(d["prior_biotic"]), divergence=float(d["divergence"]),
                   properties=tuple(PropertyResult(**p) for p in d["properties"]),
                   fixed=Metrics.from_dict(d["fixed"]),
                   resolved=None if d["resolved"] is None else Metrics.from_dict(d["resolved"]))

    def line(self) -> str:
        """The row as one JSON line (floats round-trip exactly)."""
        return json.dumps(self.to_dict(), sort_keys=True, allow_nan=False) + "\n"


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
        again = sol.to_policy(truth_model, truth.text, truth.reward.lam)
        resolved = S.simulate(S.environment(truth_model, truth, truth=truth), S.PolicyController(again),
                              episodes=cfg.episodes, steps=cfg.steps, seed=cfg.seed)
    return DrawRow(draw=index, model_fingerprint=world_model.fingerprint,
                   prior_biotic=float(truth.prior[1]),
                   divergence=U.divergence(planning.obs, world_model.obs), properties=props,
                   fixed=fixed, resolved=resolved)


# ---------------------------------------------------------------------------------------------
# the study folder


def identity(inp: StudyInputs) -> dict[str, Any]:
    """What makes two runs the same study (a resumed study must match it exactly; file paths
    are not part of it, so a study folder may move and its policy be copied)."""
    from lifedet import mission as M
    from lifedet.experiments.plan import policy_hash
    from lifedet.simulate import SIM_VERSION

    mission = M.loads(inp.mission_text, source=inp.source)
    cfg = asdict(inp.config)
    cfg.pop("draws")
    return {"schema": STUDY_SCHEMA, "version": STUDY_VERSION, "sim_version": SIM_VERSION,
            "policy_hash": policy_hash(inp.policy), "mission": mission.name,
            "model_fingerprint": inp.policy.model_fingerprint,
            "uncertainty": mission.uncertainty.to_dict(),
            "network_sha256": _network_digest(mission),
            "specs_identity": None if inp.verifier is None else inp.verifier.identity(),
            "properties": [] if inp.verifier is None else list(inp.verifier.ids),
            "config": cfg}


def _network_digest(mission) -> str:
    """The nominal CPDs the draws start from (a study of another network is another study)."""
    h = hashlib.sha256()
    for n in mission.nodes.values():
        h.update(f"{n.name};{n.parents};{n.cpd.shape};".encode())
        h.update(np.ascontiguousarray(n.cpd, dtype=np.float64).tobytes())
    return h.hexdigest()


def csv_fields(ids: Sequence[str], resolve: bool) -> tuple[str, ...]:
    base = ("draw", "prior_biotic", "divergence", "fnr", "fnr_lo", "fnr_hi", "fpr", "fpr_lo",
            "fpr_hi", "pooled_error", "declarations", "declarations_per_episode",
            "volume_per_declaration", "mean_reward", "zero_likelihood", "impossible_under_truth",
            "violated")
    extra = ("resolved_fnr", "resolved_fpr", "resolved_declarations_per_episode",
             "resolved_mean_reward", "price_of_robustness") if resolve else ()
    return base + extra + tuple(ids) + ("model_fingerprint",)


def _num(v: float) -> object:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else v


def csv_row(r: DrawRow, resolve: bool) -> dict[str, object]:
    m = r.fixed
    out: dict[str, object] = {
        "draw": r.draw, "prior_biotic": r.prior_biotic, "divergence": r.divergence,
        "fnr": _num(m.fnr.value), "fnr_lo": m.fnr.lo, "fnr_hi": m.fnr.hi,
        "fpr": _num(m.fpr.value), "fpr_lo": m.fpr.lo, "fpr_hi": m.fpr.hi,
        "pooled_error": _num(r.pooled_error), "declarations": m.declarations,
        "declarations_per_episode": m.declarations_per_episode,
        "volume_per_declaration": _num(m.volume_per_declaration), "mean_reward": m.mean_reward,
        "zero_likelihood": m.zero_likelihood, "impossible_under_truth": m.impossible_under_truth,
        "violated": " ".join(r.violated), "model_fingerprint": r.model_fingerprint,
        **{p.id: p.status for p in r.properties}}
    if resolve and r.resolved is not None:
        s = r.resolved
        out.update(resolved_fnr=_num(s.fnr.value), resolved_fpr=_num(s.fpr.value),
                   resolved_declarations_per_episode=s.declarations_per_episode,
                   resolved_mean_reward=s.mean_reward,
                   price_of_robustness=s.mean_reward - m.mean_reward)
    return out


def csv_text(rows: Iterable[DrawRow], ids: Sequence[str], resolve: bool, header: bool = True) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=csv_fields(ids, resolve), lineterminator="\n")
    if header:
        w.writeheader()
    for r in rows:
        w.writerow(csv_row(r, resolve))
    return buf.getvalue()


def read_rows(path: str | Path) -> list[DrawRow]:
    """The valid rows of a rows.jsonl (a line cut short by a crash, or any unreadable line, is
    dropped: that draw is simply computed again); one row per draw, the first kept."""
    rows: dict[int, DrawRow] = {}
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    for line in text.splitlines():
        try:
            r = DrawRow.from_dict(json.loads(line))
        except (ValueError, KeyError, TypeError, AttributeError):
            continue
        rows.setdefault(r.draw, r)
    return [rows[k] for k in sorted(rows)]


class StudyFolder:
    """DIR of one study: the manifest, the rows as they arrive, the nominal row, the outputs."""

    def __init__(self, out: str | Path):
        self.out = Path(out)
        if self.out.exists() and not self.out.is_dir():
            raise InputError(f"output folder {self.out}: exists and is not a folder")

    def path(self, name: str) -> Path:
        return self.out / name

    def manifest(self) -> dict[str, Any] | None:
        try:
            data = json.loads(self.path(MANIFEST).read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise InputError(f"{self.path(MANIFEST)}: not a study manifest ({e})") from None
        if not isinstance(data, dict) or data.get("identity", {}).get("schema") != STUDY_SCHEMA:
            raise InputError(f"{self.path(MANIFEST)}: not a {STUDY_SCHEMA} manifest")
        return data

    def start(self, manifest: dict[str, Any], resume: bool) -> tuple[list[DrawRow], DrawRow | None]:
        """Prepare the folder for `manifest` ({"identity", "draws", "policy"}); returns the rows
        and the nominal row already there (resume)."""
        ident, draws = manifest["identity"], manifest["draws"]
        ids, resolve = ident["properties"], ident["config"]["resolve"]
        old = self.manifest()
        if old is not None and not resume:
            raise InputError(f"{self.out}: already holds a study (resume it with --resume, or "
                             "choose another --out)")
        if old is None and resume and self.out.exists() and any(self.out.iterdir()):
            raise InputError(f"{self.out}: --resume: no study manifest ({MANIFEST}) in this folder")
        if old is not None and old["identity"] != ident:
            diff = sorted(k for k in set(old["identity"]) | set(ident)
                          if old["identity"].get(k) != ident.get(k))
            raise InputError(f"{self.out}: --resume: the folder holds another study (differs in: "
                             f"{', '.join(diff)})")
        if old is not None and draws < old["draws"]:
            raise InputError(f"{self.out}: --resume: --draws {draws} is below the study's {old['draws']}")
        self.out.mkdir(parents=True, exist_ok=True)
        rows = [r for r in read_rows(self.path(ROWS_JSONL)) if 0 <= r.draw < draws] if old else []
        nominal = None
        if old is not None:
            got = read_rows(self.path(NOMINAL_JSON))
            nominal = got[0] if got and got[0].draw == NOMINAL else None
        write_text(self.path(MANIFEST), json.dumps(manifest, indent=1, sort_keys=True) + "\n")
        self.rewrite(rows, ids, resolve)  # drops a torn last line, rebuilds the CSV
        return rows, nominal

    def rewrite(self, rows: Sequence[DrawRow], ids: Sequence[str], resolve: bool) -> None:
        rows = sorted(rows, key=lambda r: r.draw)
        write_text(self.path(ROWS_JSONL), "".join(r.line() for r in rows))
        write_text(self.path(ROWS_CSV), csv_text(rows, ids, resolve))

    def append(self, row: DrawRow, ids: Sequence[str], resolve: bool) -> None:
        """One row, appended whole to both files and flushed to disk."""
        if row.draw == NOMINAL:
            write_text(self.path(NOMINAL_JSON), row.line())
            return
        for name, text in ((ROWS_JSONL, row.line()), (ROWS_CSV, csv_text([row], ids, resolve, header=False))):
            with open(self.path(name), "a", encoding="utf-8", newline="") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())


# ---------------------------------------------------------------------------------------------
# the summary (data)


@dataclass(frozen=True)
class Distribution:
    """Of a per-draw quantity over the draws where it is defined."""

    n: int
    undefined: int
    mean: float | None
    minimum: float | None
    q05: float | None
    q25: float | None
    median: float | None
    q75: float | None
    q95: float | None
    maximum: float | None
    nominal: float | None

    @classmethod
    def of(cls, values: Iterable[float], nominal: float | None = None) -> Distribution:
        v = np.asarray(list(values), dtype=float)
        ok = v[np.isfinite(v)]
        nom = None if nominal is None or not math.isfinite(nominal) else float(nominal)
        if not len(ok):
            return cls(0, len(v), None, None, None, None, None, None, None, None, nom)
        q = np.quantile(ok, [0.05, 0.25, 0.5, 0.75, 0.95])
        return cls(n=len(ok), undefined=len(v) - len(ok), mean=float(ok.mean()), minimum=float(ok.min()),
                   q05=float(q[0]), q25=float(q[1]), median=float(q[2]), q75=float(q[3]), q95=float(q[4]),
                   maximum=float(ok.max()), nominal=nom)


@dataclass(frozen=True)
class PropertySummary:
    id: str
    kind: str
    scope: str
    severity: str
    nominal: str | None  # the nominal model's status (None: not computed yet)
    violated: Rate  # draws where VIOLATED, with a 95 % Wilson interval
    inconclusive: int
    proved: int
    changed: int  # draws whose status differs from the nominal one
    upper: Distribution | None  # the proved upper bound over the draws, where the kind has one

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["violated"] = self.violated.to_dict()
        return d


@dataclass(frozen=True)
class FailingDraw:
    """A draw where a property is violated that the nominal model satisfies."""

    draw: int
    new_violations: tuple[str, ...]
    worst_severity: str
    fnr: float | None
    fpr: float | None
    divergence: float
    prior_biotic: float


@dataclass(frozen=True)
class StudySummary:
    policy: str
    mission: str
    draws_planned: int
    draws_done: int
    seed: int
    episodes: int
    steps: int
    resolve: bool
    specs: str | None
    properties: tuple[PropertySummary, ...]
    fnr: Distribution
    fpr: Distribution
    pooled_error: Distribution
    declarations_per_episode: Distribution
    volume_per_declaration: Distribution
    divergence: Distribution
    prior_biotic: Distribution
    failing: tuple[FailingDraw, ...]  # worst first
    resolved_fnr: Distribution | None = None
    resolved_fpr: Distribution | None = None
    price_of_robustness: Distribution | None = None  # resolved − fixed mean reward per episode

    @property
    def complete(self) -> bool:
        return self.draws_done >= self.draws_planned

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["properties"] = [p.to_dict() for p in self.properties]
        for k in ("fnr", "fpr", "pooled_error", "declarations_per_episode", "volume_per_declaration",
                  "divergence", "prior_biotic", "resolved_fnr", "resolved_fpr", "price_of_robustness"):
            d[k] = None if d[k] is None else asdict(d[k])
        d["failing"] = [asdict(f) for f in self.failing]
        d["complete"] = self.complete
        return d


def _undef(v: float) -> float | None:
    return None if math.isnan(v) else v


def _rate(k: int, n: int) -> Rate:
    """`wilson(k, n)` with its ends exact: the interval starts at 0 for k = 0 and ends at 1 for
    k = n (in floats the formula leaves ~1e-18 there)."""
    r = wilson(k, n)
    return replace(r, lo=0.0 if k == 0 else r.lo, hi=1.0 if k == n else r.hi)


def summarise(rows: Sequence[DrawRow], nominal: DrawRow | None, manifest: dict[str, Any]) -> StudySummary:
    """The study's headline numbers from its rows (and the nominal row, if computed);
    `manifest` is the study's {"identity", "draws", "policy", "specs"} (paths outside the
    identity: a study folder may move, and be resumed from another checkout)."""
    rows = sorted(rows, key=lambda r: r.draw)
    ident, draws = manifest["identity"], manifest["draws"]
    cfg = ident["config"]
    nom_status = {p.id: p.status for p in nominal.properties} if nominal is not None else {}
    ids = list(ident["properties"])
    props = []
    for pid in ids:
        mine = [p for r in rows for p in r.properties if p.id == pid]
        meta = next(iter(mine), None) or next((p for p in (nominal.properties if nominal else ())
                                               if p.id == pid), None)
        k = sum(p.status == "VIOLATED" for p in mine)
        uppers = [p.upper for p in mine if p.upper is not None]
        nom_p = next((p for p in (nominal.properties if nominal else ()) if p.id == pid), None)
        props.append(PropertySummary(
            id=pid, kind=meta.kind if meta else "", scope=meta.scope if meta else "",
            severity=meta.severity if meta else "", nominal=nom_status.get(pid),
            violated=_rate(k, len(mine)), inconclusive=sum(p.status == "INCONCLUSIVE" for p in mine),
            proved=sum(p.status == "PROVED" for p in mine),
            changed=sum(p.status != nom_status[pid] for p in mine) if pid in nom_status else 0,
            upper=Distribution.of(uppers, None if nom_p is None else nom_p.upper) if uppers else None))
    failing = []
    for r in rows:
        new = tuple(p for p in r.properties if p.status == "VIOLATED" and nom_status.get(p.id) != "VIOLATED")
        if new:
            failing.append(FailingDraw(draw=r.draw, new_violations=tuple(p.id for p in new),
                                       worst_severity=max((p.severity for p in new), key=SEVERITY_RANK.get),
                                       fnr=_undef(r.fixed.fnr.value), fpr=_undef(r.fixed.fpr.value),
                                       divergence=r.divergence, prior_biotic=r.prior_biotic))
    err = {r.draw: r.pooled_error for r in rows}
    failing.sort(key=lambda f: (-SEVERITY_RANK[f.worst_severity], -len(f.new_violations),
                                -(err[f.draw] if math.isfinite(err[f.draw]) else -1.0), f.draw))
    nf = nominal.fixed if nominal is not None else None

    def dist(get, nom_value: float | None = None) -> Distribution:
        return Distribution.of((get(r) for r in rows), nom_value)

    resolved = cfg["resolve"]
    return StudySummary(
        policy=manifest["policy"], mission=ident["mission"], draws_planned=draws, draws_done=len(rows),
        seed=cfg["seed"], episodes=cfg["episodes"], steps=cfg["steps"], resolve=resolved,
        specs=manifest.get("specs"), properties=tuple(props),
        fnr=dist(lambda r: r.fixed.fnr.value, nf.fnr.value if nf else None),
        fpr=dist(lambda r: r.fixed.fpr.value, nf.fpr.value if nf else None),
        pooled_error=dist(lambda r: r.pooled_error, nominal.pooled_error if nominal else None),
        declarations_per_episode=dist(lambda r: r.fixed.declarations_per_episode,
                                      nf.declarations_per_episode if nf else None),
        volume_per_declaration=dist(lambda r: r.fixed.volume_per_declaration,
                                    nf.volume_per_declaration if nf else None),
        divergence=dist(lambda r: r.divergence, 0.0), prior_biotic=dist(lambda r: r.prior_biotic,
                                                                        nominal.prior_biotic if nominal else None),
        failing=tuple(failing),
        resolved_fnr=dist(lambda r: r.resolved.fnr.value) if resolved else None,
        resolved_fpr=dist(lambda r: r.resolved.fpr.value) if resolved else None,
        price_of_robustness=dist(lambda r: r.resolved.mean_reward - r.fixed.mean_reward) if resolved else None)


def load_summary(out: str | Path) -> StudySummary:
    """The summary of the study in folder `out` (finished or not), as data."""
    folder = StudyFolder(out)
    man = folder.manifest()
    if man is None:
        raise InputError(f"{out}: no study here ({MANIFEST} not found)")
    got = read_rows(folder.path(NOMINAL_JSON))
    nominal = got[0] if got and got[0].draw == NOMINAL else None
    rows = [r for r in read_rows(folder.path(ROWS_JSONL)) if 0 <= r.draw < man["draws"]]
    return summarise(rows, nominal, man)


# ---------------------------------------------------------------------------------------------
# text and figures


def pct(v: float | None) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if 0 < abs(v) < 0.001:
        return f"{100 * v:.2g} %"
    return f"{100 * v:.2f} %"


def _g(v: float | None) -> str:
    return "–" if v is None else f"{v:.3g}"


def _dist_line(name: str, d: Distribution, fmt=pct) -> str:
    if d.n == 0:
        return f"{name}: undefined in every draw"
    nom = f"nominal {fmt(d.nominal)}; " if d.nominal is not None else ""
    und = f" ({d.undefined} draws undefined)" if d.undefined else ""
    return (f"{name}: {nom}over {d.n} draws median {fmt(d.median)}, 5–95 % [{fmt(d.q05)}, "
            f"{fmt(d.q95)}], range [{fmt(d.minimum)}, {fmt(d.maximum)}]{und}")


def format_summary(s: StudySummary) -> str:
    """The summary as text (stdout of `lifedet study robustness`, summary.txt)."""
    state = "" if s.complete else f" — PARTIAL: {s.draws_done} of {s.draws_planned} draws (resume with --resume)"
    lines = [f"lifedet study robustness: {s.policy} on {s.draws_done} draws of the uncertainty model "
             f"of '{s.mission}' (seed {s.seed}; {s.episodes} episodes × {s.steps} steps per draw){state}",
             "verification: the fixed policy against each draw's model (robust_to); simulation: "
             "planning-model beliefs, outcomes from the draw (common random numbers)"]
    if s.properties:
        lines += ["", f"{'property':<38} {'severity':<9} {'nominal':<13} {'violated in draws':<20} "
                      f"{'95 % CI':<20} ≠ nominal"]
        for p in s.properties:
            v = p.violated
            frac = f"{v.k}/{v.n} ({pct(v.value)})"
            lines.append(f"{p.id:<38} {p.severity:<9} {p.nominal or '–':<13} {frac:<20} "
                         f"{'[' + pct(v.lo) + ', ' + pct(v.hi) + ']':<20} {p.changed}"
                         + (f"  ({p.inconclusive} inconclusive)" if p.inconclusive else ""))
        moving = [p for p in s.properties if p.upper is not None and p.upper.minimum != p.upper.maximum]
        if moving:
            lines += ["", "proved upper bounds over the draws (the property's quantity or P(bad event)):"]
            for p in moving:
                u = p.upper
                lines.append(f"  {p.id:<36} nominal {_g(u.nominal)}, median {_g(u.median)}, 95 % of "
                             f"draws ≤ {_g(u.q95)}, worst {_g(u.maximum)}")
    lines += ["", _dist_line("pooled FNR", s.fnr), _dist_line("pooled FPR", s.fpr),
              _dist_line("FNR + FPR", s.pooled_error),
              _dist_line("declarations per episode", s.declarations_per_episode, lambda v: "–" if v is None else f"{v:.2f}"),
              _dist_line("draw's P(biotic)", s.prior_biotic, lambda v: "–" if v is None else f"{v:.3f}"),
              _dist_line("KL(draw ‖ planning), max over instruments (nats)", s.divergence,
                         lambda v: "–" if v is None else f"{v:.3g}")]
    if s.resolve and s.resolved_fnr is not None and s.price_of_robustness is not None:
        lines += [_dist_line("re-solved pooled FNR", s.resolved_fnr),
                  _dist_line("re-solved pooled FPR", s.resolved_fpr) if s.resolved_fpr else "",
                  _dist_line("price of robustness (re-solved − fixed mean reward per episode)",
                             s.price_of_robustness, lambda v: "–" if v is None else f"{v:.4g}")]
    if s.properties:
        if not s.failing:
            lines += ["", "failing draws (a property violated that holds for the nominal model): none"]
        else:
            lines += ["", f"failing draws (a property violated that holds for the nominal model): "
                          f"{len(s.failing)}, worst first:"]
            for f in s.failing[:WORST_SHOWN]:
                lines.append(f"  draw {f.draw:<5} {f.worst_severity:<8} {', '.join(f.new_violations)}; "
                             f"FNR {pct(f.fnr)}, FPR {pct(f.fpr)}, KL {f.divergence:.3g}, "
                             f"P(biotic) {f.prior_biotic:.3f}")
            if len(s.failing) > WORST_SHOWN:
                lines.append(f"  ... {len(s.failing) - WORST_SHOWN} more in {SUMMARY_JSON}")
    return "\n".join(x for x in lines if x is not None)


def write_summary(folder: StudyFolder, s: StudySummary, figures: bool) -> None:
    write_text(folder.path(SUMMARY_JSON), json.dumps(s.to_dict(), indent=1, sort_keys=True) + "\n")
    write_text(folder.path(SUMMARY_TXT), format_summary(s) + "\n")
    if figures:
        write_figures(folder, s, read_rows(folder.path(ROWS_JSONL)))


def rate_panels(s: StudySummary, rows: Sequence[DrawRow]) -> list[dict]:
    """The FNR and FPR histograms' data (`lifedet.plots.draw_histogram` panels)."""
    return [{"title": "pooled FNR (missed biotic samples)", "xlabel": "FNR", "percent": True,
             "values": [r.fixed.fnr.value for r in rows], "nominal": s.fnr.nominal},
            {"title": "pooled FPR (false detections of life)", "xlabel": "FPR", "percent": True,
             "values": [r.fixed.fpr.value for r in rows], "nominal": s.fpr.nominal}]


def failure_bars(s: StudySummary) -> list[dict]:
    """The per-property failure rates' data (`lifedet.plots.draw_failure_rates` bars)."""
    return [{"label": f"{p.id} ({p.severity})", "rate": p.violated.value if p.violated.n else 0.0,
             "lo": p.violated.lo, "hi": p.violated.hi, "nominal_violated": p.nominal == "VIOLATED"}
            for p in s.properties]


def write_figures(folder: StudyFolder, s: StudySummary, rows: Sequence[DrawRow]) -> None:
    from lifedet import plots

    plots.plot_histograms(rate_panels(s, rows), folder.path(FIG_RATES),
                          title=f"{s.policy}: the fixed policy over {s.draws_done} draws")
    if s.properties:
        plots.plot_failure_rates(failure_bars(s), folder.path(FIG_FAILURES),
                                 title=f"How often each property fails ({s.draws_done} draws)")


# ---------------------------------------------------------------------------------------------
# the section of the validation report (`lifedet report --study DIR`)


def report_section(out: str | Path, policy: Any) -> dict[str, Any]:
    """The study in folder `out` as the report's section "Robustness to expert uncertainty":
    plain data (text, numbers, two figures as inline SVG) that the report escapes and renders.
    `policy` is the report's: a study of another policy is flagged. InputError without a study."""
    from lifedet import figures
    from lifedet.experiments.plan import policy_hash

    folder = StudyFolder(out)
    man = folder.manifest()
    if man is None:
        raise InputError(f"{out}: no study here ({MANIFEST} not found; run "
                         "`lifedet study robustness POLICY --out DIR` first)")
    s = load_summary(out)
    rows = sorted((r for r in read_rows(folder.path(ROWS_JSONL)) if 0 <= r.draw < man["draws"]),
                  key=lambda r: r.draw)
    same_policy = man["identity"].get("policy_hash") == policy_hash(policy)
    unc = man["identity"].get("uncertainty", {})
    props = [{"id": p.id, "severity": p.severity, "nominal": p.nominal or "–",
              "violated": f"{p.violated.k}/{p.violated.n}", "rate": pct(p.violated.value),
              "ci": f"[{pct(p.violated.lo)}, {pct(p.violated.hi)}]", "changed": p.changed,
              "inconclusive": p.inconclusive,
              "upper_note": "–" if p.upper is None or p.upper.n == 0 else
              f"{p.upper.maximum:.3g} in every draw" if p.upper.minimum == p.upper.maximum else "",
              "upper": [] if p.upper is None or p.upper.n == 0 or p.upper.minimum == p.upper.maximum else
              [f"median {p.upper.median:.3g}", f"95 % of draws ≤ {p.upper.q95:.3g}", f"worst {p.upper.maximum:.3g}"]}
             for p in s.properties]

    def dist(name: str, d, fmt) -> dict:
        return {"name": name, "nominal": fmt(d.nominal), "median": fmt(d.median),
                "band": f"[{fmt(d.q05)}, {fmt(d.q95)}]", "range": f"[{fmt(d.minimum)}, {fmt(d.maximum)}]",
                "undefined": d.undefined}

    def num(digits: str):
        return lambda v: "–" if v is None else format(v, digits)

    dists = [dist("pooled FNR (missed biotic samples)", s.fnr, pct),
             dist("pooled FPR (false detections of life)", s.fpr, pct),
             dist("FNR + FPR", s.pooled_error, pct),
             dist("declarations per episode", s.declarations_per_episode, num(".2f")),
             dist("volume per declaration", s.volume_per_declaration, num(".3f")),
             dist("the draw's P(biotic)", s.prior_biotic, num(".3f")),
             dist("KL(draw ‖ planning model), max over instruments, nats", s.divergence, num(".3g"))]
    if s.resolve and s.resolved_fnr is not None:
        dists.append(dist("re-solved pooled FNR", s.resolved_fnr, pct))
        if s.resolved_fpr is not None:
            dists.append(dist("re-solved pooled FPR", s.resolved_fpr, pct))
        if s.price_of_robustness is not None:
            dists.append(dist("price of robustness (re-solved − fixed reward per episode)",
                              s.price_of_robustness, num(".4g")))
    new_fail = [p for p in s.properties if p.nominal != "VIOLATED" and p.violated.k]
    if not s.properties:
        finding = "The study simulated only (no verification)."
    elif not new_fail:
        finding = (f"No property that holds for the nominal model is violated in any of the "
                   f"{s.draws_done} draws (95 % upper bound on the failure rate "
                   f"{pct(max((p.violated.hi for p in s.properties if p.nominal != 'VIOLATED'), default=0.0))}).")
    else:
        worst = max(new_fail, key=lambda p: (SEVERITY_RANK.get(p.severity, 0), p.violated.value))
        finding = (f"{len(new_fail)} propert{'y' if len(new_fail) == 1 else 'ies'} that hold for the nominal "
                   f"model fail in some draws; the most severe is {worst.id} ({worst.severity}), violated "
                   f"in {worst.violated.k} of {worst.violated.n} draws ({pct(worst.violated.value)}, "
                   f"95 % interval [{pct(worst.violated.lo)}, {pct(worst.violated.hi)}]).")
    fails = [{"draw": f.draw, "severity": f.worst_severity, "properties": ", ".join(f.new_violations),
              "fnr": pct(f.fnr), "fpr": pct(f.fpr), "kl": f"{f.divergence:.3g}",
              "prior": f"{f.prior_biotic:.3f}"} for f in s.failing[:WORST_SHOWN]]
    return {"path": Path(out).name, "draws": s.draws_done, "planned": s.draws_planned,
            "complete": s.complete, "seed": s.seed, "episodes": s.episodes, "steps": s.steps,
            "resolve": s.resolve, "same_policy": same_policy,
            "uncertainty": unc.get("description", ""), "finding": finding, "properties": props,
            "distributions": dists, "failing": fails, "n_failing": len(s.failing),
            "figure_rates": figures.study_rates_svg(rate_panels(s, rows)),
            "figure_failures": figures.study_failures_svg(failure_bars(s)) if s.properties else ""}


# ---------------------------------------------------------------------------------------------
# running a study


@dataclass(frozen=True)
class StudyResult:
    out: str
    summary: StudySummary
    computed: int  # draws computed by this run (the nominal row not counted)
    resumed: int  # draws found finished in the folder


def run(inp: StudyInputs, policy_path: str, out: str | Path, *, jobs: int = 1,
        scheduler: str | None = None, resume: bool = False, quiet: bool = False) -> StudyResult:
    """Run (or with `resume`, complete) the study into `out`. On KeyboardInterrupt the rows so
    far stay valid, a partial summary is written, and the interrupt is re-raised."""
    from lifedet.experiments.backends import check_scheduler, run_unordered
    from lifedet.progress import ProgressBar

    cfg = inp.config
    if inp.policy is None:
        raise InputError("study: no policy")
    if scheduler is not None:
        check_scheduler(scheduler)
    folder = StudyFolder(out)
    manifest = {"identity": identity(inp), "draws": cfg.draws, "policy": policy_path,
                "specs": None if inp.verifier is None else inp.verifier.specs}
    ids = list(manifest["identity"]["properties"])
    rows, nominal = folder.start(manifest, resume)
    done = {r.draw for r in rows}
    todo = ([NOMINAL] if nominal is None else []) + [i for i in range(cfg.draws) if i not in done]
    resumed = len(rows)
    bar = ProgressBar(len(todo), "study", quiet=quiet)
    by_draw = {r.draw: r for r in rows}
    computed = 0
    results = run_unordered(run_draw, inp, todo, jobs=jobs, scheduler=scheduler, tag="lifedet-study")
    try:
        for row in results:
            folder.append(row, ids, cfg.resolve)
            if row.draw == NOMINAL:
                nominal = row
            else:
                by_draw[row.draw] = row
                computed += 1
            bar.update(note=_failing_note(by_draw.values(), nominal, inp.verifier is not None))
    except KeyboardInterrupt:
        close = getattr(results, "close", None)
        if close is not None:
            close()
        # the files as written (a row may have reached rows.jsonl but not yet rows.csv)
        kept = [r for r in read_rows(folder.path(ROWS_JSONL)) if 0 <= r.draw < cfg.draws]
        folder.rewrite(kept, ids, cfg.resolve)
        write_summary(folder, summarise(kept, nominal, manifest), figures=False)
        raise
    rows = [by_draw[k] for k in sorted(by_draw)]
    folder.rewrite(rows, ids, cfg.resolve)  # sorted: the same bytes whatever the backend
    summary = summarise(rows, nominal, manifest)
    write_summary(folder, summary, figures=True)
    return StudyResult(out=str(out), summary=summary, computed=computed, resumed=resumed)


def _failing_note(rows: Iterable[DrawRow], nominal: DrawRow | None, verified: bool) -> str:
    if not verified:
        return ""
    if nominal is None:
        return "nominal verdicts pending"
    bad = {p.id for p in nominal.properties if p.status == "VIOLATED"}
    n = sum(any(p.status == "VIOLATED" and p.id not in bad for p in r.properties) for r in rows)
    return f"{n} failing draws"


def inputs(policy: Any, mission: Any, likelihoods: tuple[np.ndarray, ...], verifier: Verifier | None,
           config: StudyConfig) -> StudyInputs:
    """Check and assemble a study's inputs: a bayesnet mission with an `[uncertainty]` table."""
    if mission.kind != "bayesnet":
        raise InputError(f"{mission.source}: a robustness study needs a bayesnet mission")
    if mission.uncertainty is None:
        raise InputError(f"{mission.source}: the mission has no [uncertainty] table (nothing to draw); "
                         "add one (see the shipped orbilander.toml) or pass --mission FILE")
    if config.draws < 1:
        raise InputError(f"draws: expected a positive integer, got {config.draws}")
    return StudyInputs(mission_text=mission.text, source=mission.source, likelihoods=likelihoods,
                       policy=policy, verifier=verifier, config=config)
