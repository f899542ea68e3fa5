"""The headline numbers of an experiment, built from its result rows: per pairing the highlighted
policies, the best ConOps and SARSOP settings, and the off-nominal table beside the paper's
Table IV. `format_summary` prints them; outputs.py writes them to results.json and index.html.

Undefined rates (no declaration of that kind) are None here, as in results.json.
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Literal

from lifedet.experiments.config import PAPER_TABLE, Config
from lifedet.experiments.plan import ResultRow, same

ErrorKind = Literal["fnr", "fpr"]
ERRORS: tuple[ErrorKind, ...] = ("fnr", "fpr")


def rate_label(v: float | None) -> str:
    """How a λ or an accumulation rate is named in the summary (results.json keys, tables);
    "-" for a row without one (the ConOps has no λ)."""
    return "-" if v is None else f"{v:g}"


def _defined(v: float) -> float | None:
    return None if math.isnan(v) else v


@dataclass(frozen=True)
class Brief:
    """The numbers of one run that the summary reports."""

    lam: float | None
    t_biotic: float | None
    t_abiotic: float | None
    variant: str
    fnr: float | None  # pooled
    fnr_ci: tuple[float, float]
    fpr: float | None
    fpr_ci: tuple[float, float]
    paper_fnr: float | None
    paper_fpr: float | None
    paper_fpr_package: float | None
    declarations_per_episode: float
    zero_likelihood: int
    run: str

    @classmethod
    def of(cls, r: ResultRow) -> Brief:
        m = r.metrics
        return cls(lam=r.lam, t_biotic=r.t_biotic, t_abiotic=r.t_abiotic, variant=r.variant,
                   fnr=_defined(m.fnr.value), fnr_ci=(m.fnr.lo, m.fnr.hi),
                   fpr=_defined(m.fpr.value), fpr_ci=(m.fpr.lo, m.fpr.hi),
                   paper_fnr=_defined(m.paper_fnr.value), paper_fpr=_defined(m.paper_fpr.value),
                   paper_fpr_package=_defined(m.paper_fpr_package.value),
                   declarations_per_episode=m.declarations_per_episode,
                   zero_likelihood=m.zero_likelihood, run=r.run)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["lambda"] = d.pop("lam")
        return d


@dataclass(frozen=True)
class Best:
    """The run with the lowest mean of FNR and FPR, by the pooled rates and by the paper's."""

    by_pooled: Brief
    by_paper: Brief

    @property
    def variant(self) -> str:
        return self.by_pooled.variant

    def to_dict(self) -> dict:
        return {"by_pooled": self.by_pooled.to_dict(), "by_paper": self.by_paper.to_dict()}


@dataclass(frozen=True)
class ThroughputPoint:
    """A run of the sweep or the grid on the error-against-throughput fronts."""

    method: str  # "sarsop" | "conops"
    variant: str
    lam: float | None
    t_biotic: float | None
    t_abiotic: float | None
    fnr: float
    fpr: float
    error: float  # pooled FNR + FPR
    declarations_per_episode: float
    volume_per_declaration: float
    front_declarations: bool  # non-dominated: lower error or more declarations per episode
    front_volume: bool  # non-dominated: lower error or less volume per declaration
    run: str

    def to_dict(self) -> dict:
        d = asdict(self)
        d["lambda"] = d.pop("lam")
        return d


@dataclass(frozen=True)
class Throughput:
    """Pooled error against throughput for the sweep and the ConOps grid together: the points
    on either non-dominated front, and the finding in one sentence."""

    points: tuple[ThroughputPoint, ...]  # on a front; by method, then λ / thresholds
    finding: str

    def to_dict(self) -> dict:
        return {"front": [p.to_dict() for p in self.points], "finding": self.finding}


@dataclass(frozen=True)
class ParetoSummary:
    """The λ sweep and the ConOps grid of one pairing."""

    highlight: tuple[Brief, ...]  # the sweep's runs at Config.highlight
    no_declarations: tuple[float, ...]  # λ whose policy never declares
    best_conops: tuple[Best, ...]  # per ConOps variant
    best_sarsop: Best
    throughput: Throughput | None = None
    highlight_rules: tuple[Brief, ...] = ()  # the sweep inside the flight rules, at Config.highlight

    def to_dict(self) -> dict:
        d = {"highlight": {rate_label(b.lam): b.to_dict() for b in self.highlight},
             "no_declarations": list(self.no_declarations),
             "best_conops": {b.variant: b.to_dict() for b in self.best_conops},
             "best_sarsop": self.best_sarsop.to_dict()}
        if self.throughput is not None:
            d["throughput"] = self.throughput.to_dict()
        if self.highlight_rules:  # only with --rules-from (results.json of a plain sweep unchanged)
            d["highlight_rules"] = {rate_label(b.lam): b.to_dict() for b in self.highlight_rules}
        return d


@dataclass(frozen=True)
class Side:
    """FNR or FPR of an off-nominal cell as the table shows it."""

    pooled: float | None
    ci: tuple[float, float]
    paper: float | None
    package: float | None  # the authors' package counter (its FNR is the paper metric's)
    reported: float | None  # the paper's Table IV


@dataclass(frozen=True)
class OffnominalCell:
    """One method at one true accumulation rate, beside the paper's reported numbers."""

    env_rate: float
    brief: Brief
    paper_reported_fnr: float | None
    paper_reported_fpr: float | None

    def side(self, kind: ErrorKind) -> Side:
        b = self.brief
        if kind == "fnr":
            return Side(b.fnr, b.fnr_ci, b.paper_fnr, b.paper_fnr, self.paper_reported_fnr)
        return Side(b.fpr, b.fpr_ci, b.paper_fpr, b.paper_fpr_package, self.paper_reported_fpr)

    def to_dict(self) -> dict:
        return {**self.brief.to_dict(), "paper_reported_fnr": self.paper_reported_fnr,
                "paper_reported_fpr": self.paper_reported_fpr}


@dataclass(frozen=True)
class OffnominalEntry:
    """One method (a SARSOP λ and policy mode, or a ConOps variant) of the off-nominal table."""

    method: str
    cells: tuple[OffnominalCell, ...]  # per true accumulation rate

    def at(self, rate: str) -> OffnominalCell | None:
        """The cell at the rate labelled `rate` (`rate_label`), if it was run."""
        return next((c for c in self.cells if rate_label(c.env_rate) == rate), None)

    def to_dict(self) -> dict:
        return {"method": self.method, "rates": {rate_label(c.env_rate): c.to_dict() for c in self.cells}}


@dataclass(frozen=True)
class PairingSummary:
    key: str
    label: str
    planning: str
    truth: str  # mission name, or "(its own CPDs)"
    continuous: bool
    pareto: ParetoSummary | None  # None: no sweep in this experiment
    offnominal: tuple[OffnominalEntry, ...] = ()

    def to_dict(self) -> dict:
        d: dict = {"label": self.label, "planning": self.planning, "truth": self.truth,
                   "continuous": self.continuous}
        if self.pareto is not None:
            d.update(self.pareto.to_dict())
        if self.offnominal:
            d["offnominal"] = [e.to_dict() for e in self.offnominal]
        return d


@dataclass(frozen=True)
class Summary:
    pairings: tuple[PairingSummary, ...]

    def pairing(self, key: str) -> PairingSummary:
        return next(p for p in self.pairings if p.key == key)

    def to_dict(self) -> dict:
        return {"pairings": {p.key: p.to_dict() for p in self.pairings}}


@dataclass(frozen=True)
class ExperimentResult:
    which: str
    out: str
    config: Config
    rows: tuple[ResultRow, ...] = field(repr=False)
    summary: Summary = field(repr=False)
    computed: int = 0
    cached: int = 0


# ---------------------------------------------------------------------------------------------
# building the summary


def _mean_err(fnr: float, fpr: float) -> float:
    return math.inf if math.isnan(fnr) or math.isnan(fpr) else (fnr + fpr) / 2


def _pooled_err(r: ResultRow) -> float:
    return _mean_err(r.metrics.fnr.value, r.metrics.fpr.value)


def _paper_err(r: ResultRow) -> float:
    return _mean_err(r.metrics.paper_fnr.value, r.metrics.paper_fpr.value)


def _best(rows: list[ResultRow]) -> Best:
    return Best(by_pooled=Brief.of(min(rows, key=_pooled_err)),
                by_paper=Brief.of(min(rows, key=_paper_err)))


def summarise(cfg: Config, rows: Iterable[ResultRow]) -> Summary:
    rows = list(rows)
    out = []
    for p in cfg.pairings:
        mine = [r for r in rows if r.pairing == p.key]
        sweep = [r for r in mine if r.section == "pareto" and r.method == "sarsop"]
        ruled = [r for r in mine if r.section == "pareto" and r.method == "sarsop-rules"]
        pareto = None
        if sweep:
            highlight = {rate_label(lam): Brief.of(r) for lam in cfg.highlight
                         for r in sweep if same(r.lam, lam)}
            best: dict[str, Best] = {}
            for variant in p.conops_variants:
                grid_rows = [r for r in mine if r.section == "pareto" and r.method == "conops"
                             and r.variant == variant]
                if grid_rows:
                    best[variant] = _best(grid_rows)
            grid_all = [r for r in mine if r.section == "pareto" and r.method == "conops"]
            pareto = ParetoSummary(
                highlight=tuple(highlight.values()),
                no_declarations=tuple(r.lam for r in sweep if r.metrics.declarations == 0),
                best_conops=tuple(best.values()), best_sarsop=_best(sweep),
                throughput=throughput(sweep, grid_all, cfg.highlight),
                highlight_rules=tuple(Brief.of(r) for lam in cfg.highlight for r in ruled if same(r.lam, lam)))
        off = [r for r in mine if r.section == "offnominal"]
        out.append(PairingSummary(key=p.key, label=p.label, planning=p.planning,
                                  truth=p.truth or "(its own CPDs)", continuous=p.continuous,
                                  pareto=pareto, offnominal=_offnominal_table(off)))
    return Summary(pairings=tuple(out))


def non_dominated(error: list[float], other: list[float], maximise: bool) -> list[bool]:
    """Which points no other point beats: error no higher and `other` no worse (higher when
    `maximise`), one of them strictly. Points with an undefined value are never on the front."""
    e = [math.inf if math.isnan(v) else v for v in error]
    o = [(-v if maximise else v) if not math.isnan(v) else math.inf for v in other]
    out = []
    for i in range(len(e)):
        if not (math.isfinite(e[i]) and math.isfinite(o[i])):
            out.append(False)
            continue
        out.append(not any(e[j] <= e[i] and o[j] <= o[i] and (e[j] < e[i] or o[j] < o[i])
                           for j in range(len(e)) if j != i))
    return out


def _count(n: int, one: str, many: str) -> str:
    return f"{n} {one if n == 1 else many}"


def point_label(p: ThroughputPoint) -> str:
    if p.method == "sarsop":
        return f"SARSOP λ = {p.lam:g}"
    name = {"algorithm1": "Algorithm 1", "authors": "authors' code"}.get(p.variant, p.variant)
    return f"ConOps {name} (T_biotic {p.t_biotic:g}, T_abiotic {p.t_abiotic:g})"


def throughput(sweep: list[ResultRow], grid_rows: list[ResultRow], highlight: tuple[float, ...]) -> Throughput | None:
    """The error-against-throughput fronts of the sweep and the grid (None without ConOps)."""
    rows = sweep + grid_rows
    if not sweep or not grid_rows:
        return None
    err = [r.metrics.fnr.value + r.metrics.fpr.value for r in rows]
    dpe = [r.metrics.declarations_per_episode for r in rows]
    vpd = [r.metrics.volume_per_declaration for r in rows]
    f_d, f_v = non_dominated(err, dpe, True), non_dominated(err, vpd, False)
    pts = [ThroughputPoint(method=r.method, variant=r.variant, lam=r.lam, t_biotic=r.t_biotic,
                           t_abiotic=r.t_abiotic, fnr=r.metrics.fnr.value, fpr=r.metrics.fpr.value,
                           error=e, declarations_per_episode=d, volume_per_declaration=v,
                           front_declarations=a, front_volume=b, run=r.run)
           for r, e, d, v, a, b in zip(rows, err, dpe, vpd, f_d, f_v)]
    conops = [p for p in pts if p.method == "conops" and not math.isnan(p.error)]
    sarsop = [p for p in pts if p.method == "sarsop" and not math.isnan(p.error)]
    front = [p for p in pts if p.front_declarations or p.front_volume]
    if not conops or not sarsop:
        return Throughput(points=tuple(front), finding="")
    c = min(conops, key=lambda p: (p.error, -p.declarations_per_episode))
    s = next((p for lam in highlight for p in sarsop if same(p.lam, lam)),
             max(sarsop, key=lambda p: (p.front_declarations, p.declarations_per_episode)))
    k = sum(p.method == "sarsop" for p in pts if p.front_declarations)
    n = sum(p.front_declarations for p in pts)
    ratio = s.declarations_per_episode / c.declarations_per_episode if c.declarations_per_episode > 0 else math.inf
    lead = ("The policies' advantage is throughput" if s.declarations_per_episode > c.declarations_per_episode
            else "The ConOps is not behind in throughput")
    finding = (f"{lead}: the best ConOps by pooled error, {point_label(c)}, errs {pct(c.error)} "
               f"(FNR + FPR) at {c.declarations_per_episode:.1f} declarations per episode, while "
               f"{point_label(s)} errs {pct(s.error)} at {s.declarations_per_episode:.1f} "
               f"({ratio:.1f}× as many); the non-dominated set (error against declarations per "
               f"episode) holds {_count(k, 'SARSOP policy', 'SARSOP policies')} and "
               f"{_count(n - k, 'ConOps setting', 'ConOps settings')}.")
    return Throughput(points=tuple(front), finding=finding)


def _method_label(r: ResultRow) -> str:
    if r.method == "sarsop":
        return f"SARSOP λ = {r.lam:g} ({r.policy_mode})"
    name = {"algorithm1": "Algorithm 1", "authors": "authors' code"}.get(r.variant, r.variant)
    return f"ConOps {name} (T_biotic {r.t_biotic:g}, T_abiotic {r.t_abiotic:g})"


def _offnominal_table(off: list[ResultRow]) -> tuple[OffnominalEntry, ...]:
    """One entry per method: per rate the pooled and paper rates beside the paper's numbers."""
    methods: dict[str, dict[str, OffnominalCell]] = {}
    for r in off:
        paper_key = ("sarsop", r.lam) if r.method == "sarsop" else ("conops", None)
        reported = PAPER_TABLE.get(paper_key, {})
        rep = next((v for k, v in reported.items() if same(k, r.env_rate)), None)
        methods.setdefault(_method_label(r), {})[rate_label(r.env_rate)] = OffnominalCell(
            env_rate=r.env_rate, brief=Brief.of(r),
            paper_reported_fnr=None if rep is None else rep[0] / 100,
            paper_reported_fpr=None if rep is None else rep[1] / 100)
    return tuple(OffnominalEntry(method=m, cells=tuple(cells.values())) for m, cells in methods.items())


# ---------------------------------------------------------------------------------------------
# text


def pct(v: float | None, digits: int = 2) -> str:
    """A rate as a percentage; "–" when undefined."""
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
    for s in res.summary.pairings:
        lines += ["", f"[{s.key}] {s.label}"]
        if s.pareto is not None:
            for b in s.pareto.highlight:
                lines.append(f"  SARSOP λ={rate_label(b.lam):<6} pooled FNR {pct(b.fnr)}, FPR "
                             f"{pct(b.fpr)}; paper FNR {pct(b.paper_fnr)}, FPR {pct(b.paper_fpr)} "
                             f"(package counter {pct(b.paper_fpr_package)})")
            for b in s.pareto.highlight_rules:
                lines.append(f"  SARSOP inside the rules λ={rate_label(b.lam):<6} pooled FNR {pct(b.fnr)}, FPR "
                             f"{pct(b.fpr)}; {b.declarations_per_episode:.2f} declarations per episode")
            for best in s.pareto.best_conops:
                p, q = best.by_pooled, best.by_paper
                lines.append(f"  best ConOps {best.variant}: by pooled (T_b {p.t_biotic:g}, T_a "
                             f"{p.t_abiotic:g}) FNR {pct(p.fnr)}, FPR {pct(p.fpr)}; by "
                             f"paper metric (T_b {q.t_biotic:g}, T_a {q.t_abiotic:g}) FNR "
                             f"{pct(q.paper_fnr)}, FPR {pct(q.paper_fpr)}")
            if s.pareto.throughput is not None and s.pareto.throughput.finding:
                lines.append(f"  throughput: {s.pareto.throughput.finding}")
            if s.pareto.no_declarations:
                lines.append(f"  no declarations at all (rates undefined) for λ = "
                             f"{', '.join(f'{v:g}' for v in s.pareto.no_declarations)}")
        if s.offnominal:
            rates = [rate_label(r) for r in cfg.rates]
            lines.append("  off-nominal (pooled | paper metric | paper reported); FPR rows add "
                         "[package counter]")
            lines.append("    " + f"{'method':<58}" + "".join(f"{'v_acc ' + r:>44}" for r in rates))
            for ent in s.offnominal:
                for kind in ERRORS:
                    cells = []
                    for r in rates:
                        c = ent.at(r)
                        if c is None:
                            cells.append("–")
                            continue
                        e = c.side(kind)
                        extra = f" [{pct(e.package)}]" if kind == "fpr" else ""
                        cells.append(f"{pct(e.pooled)} | {pct(e.paper)} | {pct(e.reported, 1)}{extra}")
                    lines.append(f"    {ent.method[:52] + ' ' + kind.upper():<58}"
                                 + "".join(f"{c:>44}" for c in cells))
    return "\n".join(lines)
