"""The study's section of the validation report (`lifedet report POLICY --study DIR`): plain
data (text, numbers, two figures as inline SVG) that the report escapes and renders. The
verifier does not import the studies (docs/architecture.md), so the study prepares it."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from lifedet.errors import InputError
from lifedet.experiments.study.folder import MANIFEST, StudyFolder
from lifedet.experiments.study.summary import SEVERITY_RANK, WORST_SHOWN, failure_bars, pct, rate_panels, summarise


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
    rows = folder.rows(man)  # read once: the summary and the figures see the same rows
    s = summarise(rows, folder.nominal(man), man)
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
