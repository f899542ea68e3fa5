"""The files of an experiment: runs.csv, results.json, the SVG figures and index.html.

Everything is a function of the result (and the cached policies for the figures), written
atomically and byte-identical for identical inputs, so a rerun from the cache reproduces the
folder exactly. index.html comes from templates/index.html.j2 with autoescape on: labels come
from configuration and mission files and are escaped like every other value.
"""
from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lifedet.experiments.plan import Plan, ResultRow, Row
from lifedet.experiments.summary import ERRORS, Brief, ExperimentResult, Throughput, pct, rate_label
from lifedet.fileio import write_text
from lifedet.metrics import Metrics, PaperRate, Rate

CSV_FIELDS = ("section", "pairing", "method", "variant", "lambda", "t_biotic", "t_abiotic",
              "policy_mode", "solve_rate", "env_rate", "seed", "episodes", "steps", "declarations",
              "tp", "fn", "fp", "tn", "fnr", "fnr_lo", "fnr_hi", "fpr", "fpr_lo", "fpr_hi",
              "paper_fnr", "paper_fnr_undefined", "paper_fpr", "paper_fpr_undefined",
              "paper_fpr_package",
              "declarations_per_episode", "steps_per_declaration", "volume_per_declaration",
              "discarded_biotic", "discarded_abiotic", "zero_likelihood", "impossible_under_truth",
              "informative_uses", "mean_reward", "policy_hash", "model_fingerprint", "run")


def write_outputs(res: ExperimentResult, plan: Plan, figures: bool) -> None:
    """runs.csv, results.json, the figures (`figures`: the experiment has the λ sweep) and
    index.html, in `res.out`."""
    out = Path(res.out)
    write_text(out / "runs.csv", csv_text(res.rows))
    write_text(out / "results.json", results_json(res))
    figs = write_figures(res, plan) if figures else []
    write_text(out / "index.html", render_html(res, figs))


# ---------------------------------------------------------------------------------------------
# runs.csv and results.json


def _cell(v: object) -> object:
    """A CSV cell: empty for None and for an undefined (nan) rate."""
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else v


def csv_text(rows: tuple[ResultRow, ...]) -> str:
    """One line per run (`CSV_FIELDS`); undefined values are empty cells."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        m = r.metrics
        w.writerow({**{k: _cell(v) for k, v in Row.to_dict(r).items()},  # the Row's fields
                    "declarations": m.declarations, "tp": m.tp, "fn": m.fn, "fp": m.fp, "tn": m.tn,
                    "fnr": _cell(m.fnr.value), "fnr_lo": m.fnr.lo, "fnr_hi": m.fnr.hi,
                    "fpr": _cell(m.fpr.value), "fpr_lo": m.fpr.lo, "fpr_hi": m.fpr.hi,
                    "paper_fnr": _cell(m.paper_fnr.value), "paper_fnr_undefined": m.paper_fnr.undefined,
                    "paper_fpr": _cell(m.paper_fpr.value), "paper_fpr_undefined": m.paper_fpr.undefined,
                    "paper_fpr_package": _cell(m.paper_fpr_package.value),
                    "declarations_per_episode": m.declarations_per_episode,
                    "steps_per_declaration": _cell(m.steps_per_declaration),
                    "volume_per_declaration": _cell(m.volume_per_declaration),
                    "discarded_biotic": m.discarded_biotic, "discarded_abiotic": m.discarded_abiotic,
                    "zero_likelihood": m.zero_likelihood,
                    "impossible_under_truth": m.impossible_under_truth,
                    "informative_uses": m.informative_uses, "mean_reward": m.mean_reward})
    return buf.getvalue()


def results_json(res: ExperimentResult) -> str:
    """{"which", "config", "summary", "runs"}: the configuration, the summary and every run
    with its metrics (`Metrics.to_dict`)."""
    return json.dumps({"which": res.which, "config": asdict(res.config),
                       "summary": res.summary.to_dict(), "runs": [r.to_dict() for r in res.rows]},
                      indent=1, sort_keys=True)


# ---------------------------------------------------------------------------------------------
# figures (lifedet.figures)


@dataclass(frozen=True)
class Figure:
    file: str  # in the output folder
    pairing: str  # Pairing.key
    title: str
    caption: str


_COLOURS = {"sarsop": "#2471a3", "sarsop-rules": "#17a589", "algorithm1": "#c0392b", "authors": "#e67e22"}
_NAMES = {"algorithm1": "ConOps Algorithm 1", "authors": "ConOps authors' code"}
# (panel title, (FPR, FNR) of a run): the headline pooled rates, then the paper's metric
_PANELS: tuple[tuple[str, Callable[[Metrics], tuple[Rate | PaperRate, Rate | PaperRate]]], ...] = (
    ("pooled over declarations (headline)", lambda m: (m.fpr, m.fnr)),
    ("paper's metric (per-episode mean, discarded biotic = FN)", lambda m: (m.paper_fpr, m.paper_fnr)),
)


def _xy(rows: list[ResultRow], pick) -> tuple[list[float], list[float]]:
    pairs = [pick(r.metrics) for r in rows]
    return [float(x.value) for x, _ in pairs], [float(y.value) for _, y in pairs]


def write_figures(res: ExperimentResult, plan: Plan) -> list[Figure]:
    """Per pairing in the sweep: the Pareto figure, the action maps and the alpha vectors."""
    from lifedet import figures
    from lifedet.policy import AlphaVectorPolicy

    cfg, out = res.config, Path(res.out)
    figs = []
    for key, prep in plan.preps.items():
        if not prep.pairing.pareto:
            continue
        mine = [r for r in res.rows if r.pairing == key and r.section == "pareto"]
        sar = [r for r in mine if r.method == "sarsop"]
        ruled = [r for r in mine if r.method == "sarsop-rules"]
        low = [r for r in sar if r.lam <= 0.8 + 1e-9]
        panels = []
        for title, pick in _PANELS:
            x, y = _xy(sar, pick)
            series = [{"label": f"SARSOP λ ∈ [{min(cfg.lambdas):g}, {max(cfg.lambdas):g}]",
                       "x": x, "y": y, "color": _COLOURS["sarsop"], "frontier": True}]
            if ruled:
                x, y = _xy(ruled, pick)
                series.append({"label": "SARSOP inside the flight rules", "x": x, "y": y,
                               "color": _COLOURS["sarsop-rules"], "frontier": True, "marker": "^"})
            for variant in prep.pairing.conops_variants:
                x, y = _xy([r for r in mine if r.method == "conops" and r.variant == variant], pick)
                series.append({"label": _NAMES.get(variant, variant) + " (threshold grid)",
                               "x": x, "y": y, "color": _COLOURS.get(variant, "#7f8c8d"), "marker": "s"})
            panels.append({"title": title, "xlabel": "FPR", "ylabel": "FNR", "series": series,
                           "inset": _inset(low, pick), "inset_title": "SARSOP λ ≤ 0.8"})
        name = f"pareto-{key}.svg"
        figures.plot_pareto(panels, out / name, title=f"Pareto: {prep.pairing.label}")
        figs.append(Figure(name, key, f"Pareto frontier — {prep.pairing.label}",
                           "FNR against FPR for every λ of the sweep (blue) and every ConOps "
                           "threshold pair (red/orange); the inset zooms on the SARSOP "
                           "policies with λ ≤ 0.8."))
        tp = res.summary.pairing(key).pareto
        if tp is not None and tp.throughput is not None:
            name = f"throughput-{key}.svg"
            _throughput_figure(mine, prep.pairing.conops_variants, tp.throughput, out / name,
                               f"Error against throughput: {prep.pairing.label}")
            figs.append(Figure(name, key, f"Error against throughput — {prep.pairing.label}",
                               "Pooled FNR + FPR against declarations per episode (left) and "
                               "volume per declaration (right) for every λ of the sweep and every "
                               "ConOps threshold pair; ringed: the non-dominated points (no other "
                               "run has lower error and better throughput)."
                               + (" Green triangles: the sweep solved inside the flight rules (not "
                                  "part of the ringed set)." if ruled else "")))
        pols = {lam: AlphaVectorPolicy.load(plan.policy_path(prep, lam, None)) for lam in cfg.highlight}
        maps = []
        beliefs = np.linspace(0.0, 1.0, 501)
        for lam, pol in pols.items():
            X = pol.n_volumes
            xx, bb = np.meshgrid(np.arange(X), beliefs, indexing="ij")
            acts = pol.regions.actions(xx.ravel(), bb.ravel()).reshape(X, len(beliefs))
            maps.append({"title": f"λ = {lam:g}", "actions": acts, "beliefs": beliefs})
        name = f"action-maps-{key}.svg"
        first = pols[cfg.highlight[0]]
        figures.plot_action_maps(maps, first.action_names, figures.policy_colours(first, prep.mission), out / name)
        figs.append(Figure(name, key, f"Action maps — {prep.pairing.label}",
                           "The policy's action at each belief P(biotic) and sample volume "
                           f"(λ = {', '.join(f'{v:g}' for v in cfg.highlight)})."))
        pol = AlphaVectorPolicy.load(plan.policy_path(prep, cfg.alpha_lambda, None))
        x = int(round(cfg.alpha_volume * (pol.n_volumes - 1)))
        s, e = pol.start[x], pol.start[x + 1]
        name = f"alpha-vectors-{key}.svg"
        figures.plot_alpha_vectors(pol.alpha[s:e], pol.action[s:e], pol.action_names,
                                   figures.policy_colours(pol, prep.mission),
                                   f"alpha vectors at volume {x} (λ = {cfg.alpha_lambda:g}, "
                                   f"{e - s} vectors) — {prep.pairing.key}", out / name)
        figs.append(Figure(name, key, f"Alpha vectors — {prep.pairing.label}",
                           f"Every alpha vector of volume level {x} ({100 * cfg.alpha_volume:g} % "
                           f"of capacity) for λ = {cfg.alpha_lambda:g}; black: the upper "
                           "envelope (the policy's value)."))
    return figs


def _throughput_figure(rows: list[ResultRow], variants: tuple[str, ...], tp: Throughput,
                       path: Path, title: str) -> None:
    """Error (FNR + FPR) against declarations per episode and volume per declaration."""
    from lifedet import figures

    groups = [("sarsop", "SARSOP λ sweep", [r for r in rows if r.method == "sarsop"], "o")]
    if any(r.method == "sarsop-rules" for r in rows):
        groups.append(("sarsop-rules", "SARSOP λ sweep inside the flight rules",
                       [r for r in rows if r.method == "sarsop-rules"], "^"))
    groups += [(v, _NAMES.get(v, v) + " (threshold grid)",
                [r for r in rows if r.method == "conops" and r.variant == v], "s") for v in variants]
    panels = []
    for title_, xlabel, get, on_front, at in (
            ("declarations per episode", "declarations per episode (higher is better)",
             lambda m: m.declarations_per_episode, lambda p: p.front_declarations,
             lambda p: p.declarations_per_episode),
            ("volume per declaration", "volume per declaration, units (lower is better)",
             lambda m: m.volume_per_declaration, lambda p: p.front_volume,
             lambda p: p.volume_per_declaration)):
        series = [{"label": label, "x": [get(r.metrics) for r in rs],
                   "y": [r.metrics.fnr.value + r.metrics.fpr.value for r in rs],
                   "color": _COLOURS.get(key, "#7f8c8d"), "marker": marker}
                  for key, label, rs, marker in groups]
        on = [p for p in tp.points if on_front(p)]
        panels.append({"title": title_, "xlabel": xlabel, "ylabel": "pooled FNR + FPR",
                       "series": series, "front": ([at(p) for p in on], [p.error for p in on])})
    figures.plot_throughput(panels, path, title=title)


def _inset(rows: list[ResultRow], pick) -> tuple[float, float, float, float] | None:
    """The bounding box (x0, x1, y0, y1) of the rows' defined points, or None."""
    x, y = _xy(rows, pick)
    xs, ys = np.array(x), np.array(y)
    ok = np.isfinite(xs) & np.isfinite(ys)
    if not ok.any():
        return None
    return (float(xs[ok].min()), float(xs[ok].max()), float(ys[ok].min()), float(ys[ok].max()))


# ---------------------------------------------------------------------------------------------
# index.html (jinja2, autoescape: every value is escaped)

TEMPLATE = "index.html.j2"  # in lifedet/experiments/templates/


@dataclass(frozen=True)
class _HighlightRow:
    name: str
    fnr: str
    fnr_ci: str
    fpr: str
    fpr_ci: str
    paper_fnr: str
    paper_fpr: str
    package: str
    dpe: str
    zero: int

    @classmethod
    def of(cls, name: str, b: Brief) -> _HighlightRow:
        return cls(name=name, fnr=pct(b.fnr), fpr=pct(b.fpr),
                   fnr_ci=f"[{pct(b.fnr_ci[0])}, {pct(b.fnr_ci[1])}]",
                   fpr_ci=f"[{pct(b.fpr_ci[0])}, {pct(b.fpr_ci[1])}]",
                   paper_fnr=pct(b.paper_fnr), paper_fpr=pct(b.paper_fpr),
                   package=pct(b.paper_fpr_package), dpe=f"{b.declarations_per_episode:.2f}",
                   zero=b.zero_likelihood)


@dataclass(frozen=True)
class _OffCell:
    pooled: str
    paper: str
    package: str
    reported: str


@dataclass(frozen=True)
class _OffRow:
    method: str
    metric: str
    cells: tuple[_OffCell, ...]


@dataclass(frozen=True)
class _ThroughputRow:
    name: str
    fnr: str
    fpr: str
    error: str
    dpe: str
    vpd: str
    front: str  # which fronts the run is on


@dataclass(frozen=True)
class _PairingView:
    key: str
    label: str
    planning: str
    truth: str
    continuous: bool
    highlight: tuple[_HighlightRow, ...]
    figures: tuple[Figure, ...]
    offnominal: tuple[_OffRow, ...]
    throughput: tuple[_ThroughputRow, ...] = ()
    finding: str = ""


def _throughput_rows(tp: Throughput | None) -> tuple[_ThroughputRow, ...]:
    from lifedet.experiments.summary import point_label

    if tp is None:
        return ()
    return tuple(_ThroughputRow(
        name=point_label(p), fnr=pct(p.fnr), fpr=pct(p.fpr), error=pct(p.error),
        dpe=f"{p.declarations_per_episode:.2f}", vpd=f"{p.volume_per_declaration:.2f}",
        front=" and ".join(n for n, on in (("declarations", p.front_declarations),
                                            ("volume", p.front_volume)) if on))
        for p in tp.points)


_MISSING = _OffCell("–", "–", "–", "–")


def render_html(res: ExperimentResult, figs: list[Figure]) -> str:
    import jinja2

    cfg = res.config
    env = jinja2.Environment(loader=jinja2.PackageLoader("lifedet.experiments", "templates"),
                             autoescape=True, undefined=jinja2.StrictUndefined)
    rates = [rate_label(r) for r in cfg.rates]
    pairings = []
    for s in res.summary.pairings:
        hl: list[_HighlightRow] = []
        if s.pareto is not None:
            hl += [_HighlightRow.of(f"SARSOP λ = {rate_label(b.lam)}", b) for b in s.pareto.highlight]
            hl += [_HighlightRow.of(f"SARSOP inside the flight rules λ = {rate_label(b.lam)}", b)
                   for b in s.pareto.highlight_rules]
            for best in s.pareto.best_conops:
                p, q = best.by_pooled, best.by_paper
                hl.append(_HighlightRow.of(f"best ConOps {best.variant} by pooled error (T_biotic "
                                           f"{p.t_biotic:g}, T_abiotic {p.t_abiotic:g})", p))
                hl.append(_HighlightRow.of(f"best ConOps {best.variant} by paper metric (T_biotic "
                                           f"{q.t_biotic:g}, T_abiotic {q.t_abiotic:g})", q))
            p, q = s.pareto.best_sarsop.by_pooled, s.pareto.best_sarsop.by_paper
            hl.append(_HighlightRow.of(f"best SARSOP by pooled error (λ = {p.lam:g})", p))
            hl.append(_HighlightRow.of(f"best SARSOP by paper metric (λ = {q.lam:g})", q))
        off = []
        for ent in s.offnominal:
            for kind in ERRORS:
                cells = []
                for r in rates:
                    c = ent.at(r)
                    if c is None:
                        cells.append(_MISSING)
                        continue
                    e = c.side(kind)
                    cells.append(_OffCell(pooled=f"{pct(e.pooled)} [{pct(e.ci[0])}, {pct(e.ci[1])}]",
                                          paper=pct(e.paper), package=pct(e.package),
                                          reported=pct(e.reported, 1)))
                off.append(_OffRow(method=ent.method, metric=kind.upper(), cells=tuple(cells)))
        tp = s.pareto.throughput if s.pareto is not None else None
        pairings.append(_PairingView(key=s.key, label=s.label, planning=s.planning, truth=s.truth,
                                     continuous=s.continuous, highlight=tuple(hl),
                                     figures=tuple(f for f in figs if f.pairing == s.key),
                                     offnominal=tuple(off), throughput=_throughput_rows(tp),
                                     finding=tp.finding if tp is not None else ""))
    return env.get_template(TEMPLATE).render(which=res.which, episodes=cfg.episodes, steps=cfg.steps,
                                             seed=cfg.seed, precision=f"{cfg.precision:g}",
                                             pairings=pairings, rates=rates)
