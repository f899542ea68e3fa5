"""A study's summary as data (`summarise`, `load_summary`), as text (summary.txt, the
command's output) and as figures; summary.json is strict JSON with unbounded values "inf".

A per-draw quantity is summarised over the draws where it is defined (a NaN — an FNR without
biotic samples — is *undefined* and counted apart); an infinite value (the proved upper bound
on the expected steps of a policy that never declares) is a value, unbounded, and its
quantiles are infinite where they reach it.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from lifedet import jsonsafe
from lifedet.errors import InputError
from lifedet.experiments.study.folder import FIG_FAILURES, FIG_RATES, MANIFEST, SUMMARY_JSON, SUMMARY_TXT, StudyFolder
from lifedet.experiments.study.rows import DrawRow
from lifedet.metrics import Rate, wilson

SEVERITY_RANK = {"minor": 0, "major": 1, "critical": 2}
WORST_SHOWN = 10  # failing draws listed in summary.txt (summary.json has them all)
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def quantiles(v: np.ndarray, qs: Sequence[float] = QUANTILES) -> list[float]:
    """`np.quantile` (linear interpolation) of values without NaN, extended to infinities: a
    quantile that interpolates towards an infinite neighbour is that infinity (numpy gives NaN
    between two infinities). Finite data takes numpy's path, bit for bit."""
    if np.isfinite(v).all():
        return [float(x) for x in np.quantile(v, qs)]
    s = np.sort(v)
    out = []
    for q in qs:
        h = (len(s) - 1) * q
        lo = int(math.floor(h))
        hi, t = min(lo + 1, len(s) - 1), h - lo
        a, b = float(s[lo]), float(s[hi])
        if t == 0 or a == b:
            out.append(a)
        elif math.isinf(a) or math.isinf(b):
            out.append(b if math.isinf(b) and (t >= 0.5 or not math.isinf(a)) else a)
        else:
            out.append(a + (b - a) * t)
    return out


# ---------------------------------------------------------------------------------------------
# the summary (data)


@dataclass(frozen=True)
class Distribution:
    """Of a per-draw quantity over the draws where it is defined (not NaN; ±inf is defined)."""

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
        ok = v[~np.isnan(v)]
        nom = None if nominal is None or math.isnan(nominal) else float(nominal)
        if not len(ok):
            return cls(0, len(v), None, None, None, None, None, None, None, None, nom)
        q = quantiles(ok)
        with np.errstate(invalid="ignore"):
            mean = float(ok.mean())  # NaN only with both +inf and -inf: no mean
        return cls(n=len(ok), undefined=len(v) - len(ok), mean=None if math.isnan(mean) else mean,
                   minimum=float(ok.min()), q05=q[0], q25=q[1], median=q[2], q75=q[3], q95=q[4],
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
                                       worst_severity=max((p.severity for p in new), key=lambda s: SEVERITY_RANK.get(s, 0)),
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
    """The summary of the study in folder `out` (finished or not), as data: from its usable
    rows only (a row that fails its digest is left out, with a `StudyRowWarning`)."""
    folder = StudyFolder(out)
    man = folder.manifest()
    if man is None:
        raise InputError(f"{out}: no study here ({MANIFEST} not found)")
    return summarise(folder.rows(man), folder.nominal(man), man)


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


def write_summary(folder: StudyFolder, s: StudySummary, rows: Sequence[DrawRow], figures: bool) -> None:
    folder.write(SUMMARY_JSON, jsonsafe.dumps(s.to_dict(), indent=1, sort_keys=True) + "\n")
    folder.write(SUMMARY_TXT, format_summary(s) + "\n")
    if figures:
        with folder.writing("the figures"):
            write_figures(folder, s, rows)


def rate_panels(s: StudySummary, rows: Sequence[DrawRow]) -> list[dict]:
    """The FNR and FPR histograms' data (`lifedet.figures.study.draw_histogram` panels)."""
    return [{"title": "pooled FNR (missed biotic samples)", "xlabel": "FNR", "percent": True,
             "values": [r.fixed.fnr.value for r in rows], "nominal": s.fnr.nominal},
            {"title": "pooled FPR (false detections of life)", "xlabel": "FPR", "percent": True,
             "values": [r.fixed.fpr.value for r in rows], "nominal": s.fpr.nominal}]


def failure_bars(s: StudySummary) -> list[dict]:
    """The per-property failure rates' data (`lifedet.figures.study.draw_failure_rates` bars)."""
    return [{"label": f"{p.id} ({p.severity})", "rate": p.violated.value if p.violated.n else 0.0,
             "lo": p.violated.lo, "hi": p.violated.hi, "nominal_violated": p.nominal == "VIOLATED"}
            for p in s.properties]


def write_figures(folder: StudyFolder, s: StudySummary, rows: Sequence[DrawRow]) -> None:
    from lifedet.figures import plot_failure_rates, plot_histograms

    plot_histograms(rate_panels(s, rows), folder.path(FIG_RATES),
                    title=f"{s.policy}: the fixed policy over {s.draws_done} draws")
    if s.properties:
        plot_failure_rates(failure_bars(s), folder.path(FIG_FAILURES),
                           title=f"How often each property fails ({s.draws_done} draws)")


