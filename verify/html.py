"""The pre-launch validation report: one self-contained HTML page a review board signs off.

`build` gathers what the page shows, in the order a reviewer reads it — the verdict banner, the
property table, every failure with its counterexample (a step table and a path on the action
map), what the policy does, the model, the abstraction, the simulation beside the ConOps, the
tool-confidence check, the baseline comparison, provenance — and `render` fills the jinja2
template `verify/templates/report.html.j2` (autoescape on: every value from a mission, spec or
policy file is escaped; figures are our own SVG, inlined). CSS is inline, nothing is fetched,
no JavaScript is needed (long traces fold with <details>), and `@media print` keeps one
property per block, so `chromium --headless --print-to-pdf` gives the PDF a board files.

Reproducible: the same inputs give byte-identical HTML apart from one line (`run-line`) that
holds the date, the timings and the git commit of the checkout that produced it.
"""
from __future__ import annotations

import datetime as dt
import platform
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from lifedet.errors import ExitCode
from lifedet.model import ActionKind
from verify.report import Report, Row, bounds_text, interrupted_note, limit_text, num, unbounded
from verify.selfcheck import SelfCheck
from verify.specs import Severity
from verify.verdict import Status

RUN_LINE = "run-line"  # the one line that differs between two renders of the same inputs


@dataclass(frozen=True)
class Baseline:
    """The previously signed policy (an opened `PolicyCase`) and its verification, for
    re-certification."""

    case: Any
    report: Report
    simulation: dict | None = None  # its rollouts (`simulate_for_report(...)["policy"]`), same protocol

    @property
    def path(self) -> str:
        return self.case.source

    @property
    def policy(self) -> Any:
        return self.case.policy

    @property
    def mission(self) -> Any:
        return self.case.mission

    @property
    def model(self) -> Any:
        return self.case.model


@dataclass(frozen=True)
class Inputs:
    """Everything the page is rendered from: the verified case (`lifedet.policy.PolicyCase`),
    the spec set it was checked against (`verify.specs.SpecSet`) and the optional sections."""

    report: Report
    case: Any
    specs: Any
    selfcheck: SelfCheck | None = None
    simulation: dict | None = None  # {"policy": metrics, "conops": metrics, "settings": {...}}
    baseline: Baseline | None = None
    command: str = ""
    executor: dict | None = None
    study: dict | None = None  # lifedet.experiments.study.report_section(...)
    alpha_volume: int | None = None
    extra_timings: dict[str, float] = field(default_factory=dict)

    @property
    def policy(self) -> Any:
        return self.case.policy

    @property
    def mission(self) -> Any:
        return self.case.mission

    @property
    def model(self) -> Any:
        return self.case.model

    @property
    def policy_path(self) -> str:
        return self.case.source

    @property
    def spec_files(self) -> tuple[Path, ...]:
        return tuple(f.path for f in self.specs.files)


# ---------------------------------------------------------------------------------------------
# what the page says


def exit_code(inp: Inputs) -> int:
    """What CI sees: the verifier's code, or 3 when the tool's own check failed."""
    if inp.selfcheck is not None and not inp.selfcheck.passed:
        return ExitCode.INTERNAL
    if inp.executor is not None and inp.executor.get("equal") == "NO":
        return ExitCode.VIOLATION  # the module that would fly is not the policy that was proved
    return int(inp.report.exit_code)


def banner(inp: Inputs) -> dict:
    rows = inp.report.rows
    so = inp.report.meta.get("second_opinion")
    if (inp.selfcheck is not None and not inp.selfcheck.passed) or (so is not None and not so["agree"]):
        word, cls = "TOOL CHECK FAILED", "tool"
    elif any(r.blocking for r in rows) or exit_code(inp) == ExitCode.VIOLATION:
        word, cls = "FAIL", "fail"
    elif any(r.verdict.status == Status.INCONCLUSIVE for r in rows):
        word, cls = "INCONCLUSIVE", "inconclusive"
    else:
        word, cls = "PASS", "pass"
    counts = []
    for sev in sorted(Severity, reverse=True):
        mine = [r for r in rows if r.prop.severity == sev]
        if mine:
            counts.append({"severity": sev.name.lower(), "total": len(mine),
                           **{st.name.lower(): sum(r.verdict.status == st for r in mine) for st in Status}})
    return {"word": word, "cls": cls, "counts": counts, "exit_code": exit_code(inp),
            "blocking": [r.prop.id for r in rows if r.blocking],
            "warnings": [r.prop.id for r in rows if r.warning],
            "inconclusive": [r.prop.id for r in rows if r.verdict.status == Status.INCONCLUSIVE]}


def _fmt(v: float | None) -> str:
    """A number as the page shows it; an unbounded one as ∞."""
    return "" if v is None else num(v)


def property_rows(inp: Inputs) -> list[dict]:
    out = []
    for r in inp.report.rows:
        v = r.verdict
        out.append({"id": r.prop.id, "kind": r.prop.kind, "scope": r.prop.scope.value,
                    "severity": r.prop.severity.name.lower(), "status": v.status.name,
                    "warning": r.warning, "blocking": r.blocking,
                    "bounds": "" if v.lower is None else bounds_text(v.lower, v.upper),
                    "unbounded": unbounded(v),
                    "limit": limit_text(r), "description": r.prop.description, "reason": v.reason,
                    "source": f"{Path(r.prop.source).name}:{r.prop.line}" if r.prop.line else Path(r.prop.source).name})
    return out


def _explain(r: Row, inp: Inputs) -> str:
    """One sentence a board reads: what the counterexample shows."""
    v, m = r.verdict, inp.model
    tr = v.trace
    if tr is None:
        ws = v.evidence.get("worst_start") if isinstance(v.evidence, dict) else None
        if r.prop.kind == "misclassification_bound" and ws:
            x = int(ws["volume"])
            blind = {n: vols for n, vols in prior_declarations(inp.policy, m).items() if x in vols}
            if blind:
                name = next(iter(blind))
                return (f"From {m.space.words(x)} a new sample is declared “{name}” at the prior, without any "
                        f"measurement, so its first declaration is wrong with the prior's probability "
                        f"(bounds [{_fmt(v.lower)}, {_fmt(v.upper)}] against ε = {r.prop.params['epsilon']:g}); "
                        f"the policy declares blind at {_where(blind[name], m)}.")
        return v.reason
    last = tr.steps[-1]
    at_prior = abs(last.belief - float(m.prior[1])) < 1e-12 and len(tr.steps) == 1
    if at_prior and m.kind[last.action] == ActionKind.DECLARE:
        span = _where(prior_declarations(inp.policy, m).get(last.action_name, []), m)
        return (f"A new sample starting at {m.space.words(last.volume)} is declared “{last.action_name}” at the "
                f"prior P(biotic) = {last.belief:g}, without any measurement; the policy does this at "
                f"{span}. With λ = {inp.case.lam}, the running cost of measuring "
                "there exceeds the expected cost of a wrong declaration, so the optimum of the paper's "
                "reward declares blind — a finding about the reward, to be fixed in the mission, not in "
                "the solver.")
    p = tr.probability
    return (f"A path of {len(tr.steps)} steps from the start, of probability {p:.3g}, ends with "
            f"“{last.action_name}” at {m.space.words(last.volume)}, P(biotic) = {last.belief:.6g}. "
            + (f"The probability of this event within the horizon is proved to lie in "
               f"[{_fmt(v.probability['lower'])}, {_fmt(v.probability['upper'])}]."
               if v.probability else ""))


def _spans(vols: list[int]) -> str:
    if not vols:
        return "none"
    out, a, b = [], vols[0], vols[0]
    for x in vols[1:]:
        if x == b + 1:
            b = x
        else:
            out.append(f"{a}–{b}" if b > a else f"{a}")
            a = b = x
    out.append(f"{a}–{b}" if b > a else f"{a}")
    return ", ".join(out)


def prior_declarations(policy, model) -> dict[str, list[int]]:
    """Observed states (volumes without resources) at which the policy declares at the prior
    belief where a sample starts (age 0 with resources, no outcome yet with a counter): a
    sample's first action."""
    xs = np.flatnonzero((model.space.age == 0) & (model.space.count == 0))
    acts = policy.regions.actions(xs, np.full(len(xs), float(model.prior[1])))
    out: dict[str, list[int]] = {}
    for x, a in zip(xs.tolist(), acts):
        if model.kind[a] == ActionKind.DECLARE:
            out.setdefault(model.action_names[a], []).append(int(x))
    return out




def _where(xs: list[int], model) -> str:
    """Where in words: `volumes 25–100`, or per set of energies with the same volumes
    `volumes 25–100 at energy 2–8; volumes 40–100 at energy 1` (ages named when not all 0)."""
    sp = model.space
    if sp.trivial:
        return f"volumes {_spans(xs)}"
    by_rest: dict[tuple[int, int], list[int]] = {}
    for x in xs:
        by_rest.setdefault((int(sp.energy[x]), int(sp.age[x])), []).append(int(sp.volume[x]))
    groups: dict[tuple[str, int], list[int]] = {}  # (volume spans, age) -> energies
    for (e, g), vols in sorted(by_rest.items()):
        groups.setdefault((_spans(vols), g), []).append(e)
    parts = []
    for (spans, g), energies in groups.items():
        at = [f"energy {_spans(energies)}"] if sp.has_energy else []
        if sp.has_age and any(k[1] for k in groups):
            at.append(f"age {g}")
        parts.append(f"volumes {spans}" + (f" at {', '.join(at)}" if at else ""))
    return "; ".join(parts) or "none"


def map_caption(model) -> dict | None:
    """What the action map's panels are (a product state space) and where the other states
    are: the `lifedet inspect` command with the flags of its components. None for a
    volume-only model."""
    sp = model.space
    if sp.trivial:
        return None
    flags = " ".join(f for f, on in (("--energy E", sp.has_energy), ("--age G", sp.has_age),
                                     ("--outcomes C", sp.has_count)) if on)
    start = ", ".join(w for w, on in (("age 0", sp.has_age and sp.has_energy),
                                      ("no outcome yet", sp.has_count and (sp.has_energy or sp.has_age)))
                      if on)
    if sp.has_energy:
        what = "one panel per energy level where a new sample starts" + (f" ({start})" if start else "")
    elif sp.has_age:
        what = "one panel per sample age" + (f" ({start})" if start else "")
    else:
        what = ("one panel per count of instrument outcomes since the sample started (the outcome "
                "rule allows declarations from the last panel on)")
    return {"what": what, "inspect": f"lifedet inspect {flags}"}


def _states_text(model) -> str:
    sp = model.space
    if sp.trivial:
        return f"{model.n_volumes} volume levels"
    comps = " × ".join(f"{n} {c} levels" for c, n in (("energy", sp.n_energy), ("age", sp.n_age),
                                                      ("outcome counter", sp.n_count)) if n > 1)
    return f"{model.n_volumes} observed states ({sp.n_volume} volume levels × {comps})"


def failures(inp: Inputs, figures) -> list[dict]:
    out = []
    for r in inp.report.rows:
        v = r.verdict
        if v.status != Status.VIOLATED:
            continue
        steps = [] if v.trace is None else [
            {"i": i, "volume": s.volume, "state": dict(s.state), "belief": f"{s.belief:.6g}", "exact": s.belief_exact,
             "action": s.action_name, "outcome": s.outcome_label, "p": _fmt(s.probability)}
            for i, s in enumerate(v.trace.steps)]
        fig = ""  # a product state's path crosses the map's panels: its table says it all
        if v.trace is not None and inp.model.n_hidden == 2 and inp.model.space.trivial:
            fig = figures.action_map_svg(inp.policy, inp.model,
                                         traces=[(r.prop.id, [(s.volume, s.belief) for s in v.trace.steps])],
                                         title=f"counterexample of {r.prop.id} on the action map")
        out.append({"id": r.prop.id, "severity": r.prop.severity.name.lower(), "warning": r.warning,
                    "reason": v.reason, "explain": _explain(r, inp), "steps": steps,
                    "loop_start": None if v.trace is None else v.trace.loop_start,
                    "probability": None if v.trace is None else _fmt(v.trace.probability),
                    "log10": None if v.trace is None else f"{v.trace.log10_probability:.2f}",
                    "long": len(steps) > 12, "figure": fig})
    return out


def findings(inp: Inputs) -> list[str]:
    """What the policy does and what was proved, in words."""
    out = []
    decl = prior_declarations(inp.policy, inp.model)
    for name, vols in decl.items():
        out.append(f"At the prior belief (a fresh sample) the policy declares “{name}” at "
                   f"{_where(vols, inp.model)}.")
    for r in inp.report.rows:
        v = r.verdict
        if "max_probability" in r.prop.params and v.status == Status.PROVED:
            p = "impossible (proved P = 0)" if v.upper == 0 else f"proved P ≤ {_fmt(v.upper)}"
            out.append(f"{r.prop.id}: {p} within {r.prop.params.get('horizon', 200)} steps from the "
                       f"start (budget {r.prop.params['max_probability']:g}).")
    return out


# ---------------------------------------------------------------------------------------------
# provenance and comparison


def _git_commit() -> str | None:
    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return None
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True,
                               timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return (r.stdout.strip() + (" (with uncommitted changes)" if dirty else "")) if r.returncode == 0 else None


def _versions() -> list[tuple[str, str]]:
    out = [("python", platform.python_version())]
    for pkg in ("lifedet", "numpy", "scipy", "pgmpy", "networkx", "z3-solver", "jinja2", "matplotlib", "tomlkit"):
        try:
            out.append((pkg, metadata.version(pkg)))
        except metadata.PackageNotFoundError:
            out.append((pkg, "not installed"))
    return out


def provenance(inp: Inputs) -> dict:
    solver = {k: v for k, v in inp.policy.solver.items() if k not in ("timing", "root_lower", "root_upper")}
    rl, ru = inp.policy.solver.get("root_lower"), inp.policy.solver.get("root_upper")
    return {"policy": Path(inp.policy_path).name, "policy_sha256": inp.case.sha256,
            "specs": [{"file": str(f.path.name), "sha256": f.sha256} for f in inp.specs.files],
            "model_fingerprint": inp.report.meta.get("model_fingerprint"),
            "policy_fingerprint": inp.report.meta.get("policy_fingerprint"),
            "mission": inp.mission.name, "mission_source": inp.report.meta.get("mission_source"),
            "mission_text": inp.mission.text, "solver": solver,
            "start_bounds": None if not rl else f"[{rl[0]:.8f}, {ru[0]:.8f}]",
            "command": inp.command}


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(d, list) and d and all(isinstance(x, dict) for x in d):
        out = {}
        for i, v in enumerate(d):
            out.update(_flat(v, f"{prefix}[{i}]"))
        return out
    return {prefix: d}


def baseline_section(inp: Inputs, figures) -> dict | None:
    b = inp.baseline
    if b is None:
        return None
    old = {r.prop.id: r for r in b.report.rows}
    changed = []
    for r in inp.report.rows:
        o = old.get(r.prop.id)
        now = f"{r.verdict.status.name} {'' if r.verdict.lower is None else f'[{_fmt(r.verdict.lower)}, {_fmt(r.verdict.upper)}]'}"
        was = "(not checked)" if o is None else \
            f"{o.verdict.status.name} {'' if o.verdict.lower is None else f'[{_fmt(o.verdict.lower)}, {_fmt(o.verdict.upper)}]'}"
        if o is None or o.verdict.status != r.verdict.status or o.verdict.lower != r.verdict.lower \
                or o.verdict.upper != r.verdict.upper:
            changed.append({"id": r.prop.id, "was": was.strip(), "now": now.strip(),
                            "status_changed": o is None or o.verdict.status != r.verdict.status})
    fa, fb = _flat(tomllib.loads(b.mission.text)), _flat(tomllib.loads(inp.mission.text))
    keys = [{"key": k, "was": repr(fa.get(k, "(absent)")), "now": repr(fb.get(k, "(absent)"))}
            for k in sorted(set(fa) | set(fb)) if fa.get(k) != fb.get(k)]
    diff = ""
    if b.policy.n_volumes == inp.policy.n_volumes and inp.model.n_hidden == 2:
        diff = figures.action_diff_svg(b.policy, inp.policy, inp.model,
                                       title="where the baseline's and this policy's actions differ")
    return {"path": Path(b.path).name, "sha256": b.case.sha256, "changed": changed, "mission_keys": keys,
            "fingerprint_was": b.model.fingerprint, "fingerprint_now": inp.model.fingerprint,
            "same_model": b.model.fingerprint == inp.model.fingerprint, "diff": diff}


def _start_value(case) -> str:
    """The value at the start (volume 0, the prior) as the solver bracketed it, or the policy's
    own evaluation there (a lower bound) when the file has no solver bounds."""
    sv = case.policy.solver or {}
    lo, hi = sv.get("root_lower"), sv.get("root_upper")
    if isinstance(lo, list) and isinstance(hi, list) and lo and hi:
        return bounds_text(float(lo[0]), float(hi[0]))
    return "–"


def rules_cost_section(inp: Inputs, figures) -> dict | None:
    """What the flight rules cost: this policy beside the baseline (typically the unconstrained
    optimum of the same reward) and the ConOps — value at the start, throughput, error rates,
    verdicts. Shown when the two policies were planned under different rule tables."""
    b = inp.baseline
    if b is None:
        return None
    mine, theirs = inp.mission.rules, b.mission.rules
    if mine == theirs:
        return None
    sim = inp.simulation or {}

    def verdicts(rep: Report) -> dict:
        c = {st.name.lower(): sum(r.verdict.status == st for r in rep.rows) for st in Status}
        return {**c, "blocking": [r.prop.id for r in rep.rows if r.blocking]}

    def rates(m: dict | None) -> dict:
        if not m:
            return {"sim": False}
        def rate(k):
            r = m[k]
            return {"value": "undefined" if r["value"] is None else f"{100 * r['value']:.3g} %",
                    "ci": f"[{100 * r['ci95'][0]:.3g}, {100 * r['ci95'][1]:.3g}] %"}
        return {"sim": True, "fnr": rate("fnr"), "fpr": rate("fpr"),
                "dpe": f"{m['declarations_per_episode']:.3f}",
                "vpd": "–" if m["volume_per_declaration"] is None else f"{m['volume_per_declaration']:.2f}",
                "spd": "–" if m["steps_per_declaration"] is None else f"{m['steps_per_declaration']:.2f}"}

    rows = [{"name": f"this policy ({Path(inp.policy_path).name})", "rules": "the rules above" if mine else "none",
             "lam": inp.case.lam, "value": _start_value(inp.case), "verdicts": verdicts(inp.report),
             **rates(sim.get("policy"))},
            {"name": f"baseline ({Path(b.path).name})",
             "rules": "none" if not theirs else "its own: " + "; ".join(theirs.describe()),
             "lam": b.case.lam, "value": _start_value(b.case), "verdicts": verdicts(b.report),
             **rates(b.simulation)}]
    if sim.get("conops"):
        rows.append({"name": sim.get("conops_label", "ConOps"), "rules": "its thresholds", "lam": None,
                     "value": "–", "verdicts": None, **rates(sim["conops"])})
    cost = []
    p, q = sim.get("policy"), b.simulation
    if p and q and q["declarations_per_episode"] > 0:
        d = p["declarations_per_episode"] / q["declarations_per_episode"] - 1
        cost.append(f"declarations per episode {100 * d:+.1f} % against the baseline")
    sp, sq = (c.policy.solver or {} for c in (inp.case, b.case))
    if isinstance(sp.get("root_lower"), list) and isinstance(sq.get("root_upper"), list) \
            and inp.case.lam == b.case.lam and sp["root_lower"] and sq["root_upper"]:
        lo = float(sp["root_lower"][0]) - float(sq["root_upper"][0])
        hi = float(sp["root_upper"][0]) - float(sq["root_lower"][0])
        what = "unchanged within the solver's brackets: the change is in" if lo <= 0.0 <= hi else "changes by"
        cost.append(f"value at the operational start (volume 0, the prior): {what} {bounds_text(lo, hi)} "
                    f"(reward units; the same reward, λ = {inp.case.lam:g})")
    if isinstance(sp.get("root_lower"), list) and isinstance(sq.get("root_upper"), list) \
            and inp.case.lam == b.case.lam and len(sp["root_lower"]) == len(sq["root_upper"]) > 1:
        # every volume is a sample start in the "resets" scope: where do the rules cost most?
        pl, pu = np.asarray(sp["root_lower"], float), np.asarray(sp["root_upper"], float)
        bl, bu = np.asarray(sq["root_lower"], float), np.asarray(sq["root_upper"], float)
        loss_lo, loss_hi = bl - pu, bu - pl
        x = int(np.argmax(loss_lo + loss_hi))
        cost.append(f"largest loss of value at a sample start (any volume, the prior): "
                    f"{bounds_text(float(loss_lo[x]), float(loss_hi[x]))} at volume {x}, where the baseline's "
                    f"value is {bounds_text(float(bl[x]), float(bu[x]))} and this policy's "
                    f"{bounds_text(float(pl[x]), float(pu[x]))}")
    same_sim = bool(p and q) and all(p.get(k) == q.get(k) for k in ("fnr", "fpr", "declarations_per_episode",
                                                                      "volume_per_declaration"))
    fixed = [r.prop.id for r in b.report.rows if r.blocking and not any(
        s.prop.id == r.prop.id and s.blocking for s in inp.report.rows)]
    two = inp.model.n_hidden == 2
    return {"rows": rows, "cost": cost, "fixed": fixed, "simulated": bool(p and q), "same_sim": same_sim,
            "rules": mine.describe(), "baseline_rules": theirs.describe(),
            "baseline_map": figures.action_map_svg(b.policy, b.model, title="the baseline's action at every volume and belief")
            if two and b.model.n_hidden == 2 else ""}


def study_section(inp: Inputs) -> dict | None:
    """The robustness study's section: plain data prepared by the study itself
    (`lifedet.experiments.study.report_section`; verify does not import the studies)."""
    return None if inp.study is None else dict(inp.study)


def simulation_section(inp: Inputs) -> dict | None:
    s = inp.simulation
    if not s:
        return None

    def row(name: str, m: dict) -> dict:
        def rate(k):
            r = m[k]
            v = "undefined" if r["value"] is None else f"{100 * r['value']:.3g} %"
            return {"value": v, "ci": f"[{100 * r['ci95'][0]:.3g}, {100 * r['ci95'][1]:.3g}] %",
                    "count": f"{r['k']}/{r['n']}"}
        return {"name": name, "fnr": rate("fnr"), "fpr": rate("fpr"),
                "dpe": f"{m['declarations_per_episode']:.2f}",
                "spd": "–" if m["steps_per_declaration"] is None else f"{m['steps_per_declaration']:.2f}",
                "vpd": "–" if m["volume_per_declaration"] is None else f"{m['volume_per_declaration']:.2f}",
                "zero": m["zero_likelihood"],
                "lost": "–" if m.get("samples_lost") is None else m["samples_lost"],
                "starved": "–" if m.get("starved_steps") is None else m["starved_steps"]}

    rows = [row(s.get("policy_label", "this policy"), s["policy"])] \
        + ([row(s.get("conops_label", "ConOps"), s["conops"])] if s.get("conops") else [])
    return {"settings": s.get("settings", {}), "rows": rows,
            "resources": any(r["lost"] != "–" or r["starved"] != "–" for r in rows)}


# ---------------------------------------------------------------------------------------------
# rendering


def second_opinion_section(so: dict | None) -> dict | None:
    """Storm's numbers beside ours for the tool-confidence section (`verify.storm`)."""
    if not so:
        return None
    from lifedet.jsonsafe import number

    def iv(a, b) -> str:  # ten digits: the engines agree far beyond the verdicts' four
        return f"[{number(a):.10g}, {number(b):.10g}]"

    return {"engine": so["engine"], "agree": so["agree"], "seconds": so.get("seconds"),
            "rows": [{"id": r["id"], "quantity": r["quantity"], "ours": iv(r["ours"]["lower"], r["ours"]["upper"]),
                      "storm": iv(r["storm"]["min"], r["storm"]["max"]), "method": r["storm"]["method"],
                      "states": r["model"]["states"], "agree": r["agree"], "problems": r["problems"]}
                     for r in so["rows"]]}


def build(inp: Inputs) -> dict:
    """Everything the template shows, as plain data."""
    from lifedet import figures

    m, pol = inp.model, inp.policy
    sp = m.space
    two = m.n_hidden == 2
    if inp.alpha_volume is not None:
        alpha_x = inp.alpha_volume
    else:  # 60 % of the chamber, a new sample at the initial energy
        alpha_x = int(sp.encode(int(round(0.6 * m.capacity)), m.energy_start, 0))
    cells = list(inp.report.meta.get("cells_per_volume", []))
    if cells and not sp.trivial:  # one bar per volume level: the states of a volume summed
        cells = np.bincount(sp.volume, weights=np.asarray(cells, dtype=float)).astype(int).tolist()
    figs = {
        "action_map": figures.action_map_svg(pol, m, title="the policy's action at every volume and belief")
        if two else "",
        "alpha": figures.alpha_vectors_svg(pol, alpha_x, title=f"alpha vectors at {m.space.words(alpha_x)}")
        if two else "",
        "network": figures.network_svg(inp.mission) if inp.mission.kind == "bayesnet" else "",
        "llr": figures.likelihood_ratio_svg(m) if two else "",
        "cells": figures.abstraction_svg(cells, title="abstraction cells per volume level"
                                         + ("" if sp.trivial else " (its energy and age states summed)"))
        if cells else "",
    }
    stats = []
    for r in inp.report.rows:
        ev = r.verdict.evidence
        if "cells" in ev:
            stats.append({"id": r.prop.id, "cells": ev.get("cells"), "reachable": ev.get("reachable_cells"),
                          "hyperedges": ev.get("hyperedges"), "edges": ev.get("edges"),
                          "refinements": ev.get("refinements")})
    sc = None if inp.selfcheck is None else {
        "passed": inp.selfcheck.passed,
        "not_applicable": len(inp.selfcheck.cases) - len(inp.selfcheck.applicable),
        "cases": [{"name": c.name, "expected": c.expected, "observed": c.observed, "caught": c.caught,
                   "applicable": c.applicable}
                  for c in inp.selfcheck.cases]}
    meta = inp.report.meta
    return {"second_opinion": second_opinion_section(meta.get("second_opinion")),
            "title": f"Validation report — {inp.mission.name}, {Path(inp.policy_path).name}",
            "banner": banner(inp), "properties": property_rows(inp), "failures": failures(inp, figures),
            "findings": findings(inp), "figures": figs, "alpha_volume": m.space.words(alpha_x), "stats": stats,
            "resolution": meta.get("resolution", {}), "simulation": simulation_section(inp),
            "selfcheck": sc, "baseline": baseline_section(inp, figures),
            "rules_cost": rules_cost_section(inp, figures), "provenance": provenance(inp),
            "study": study_section(inp), "interrupted": interrupted_note(pol.solver),
            "executor": inp.executor, "lam": inp.case.lam,
            "strict": inp.report.strict, "model": {"volumes": m.n_volumes, "states": _states_text(m), "map_caption": map_caption(m),
                                                   "actions": list(m.action_names),
                                                   "hidden": list(m.hidden_states), "discount": m.discount}}


def render(inp: Inputs, now: dt.datetime | None = None) -> str:
    import jinja2
    from markupsafe import Markup

    data = build(inp)
    for k, v in data["figures"].items():
        data["figures"][k] = Markup(v)
    for f in data["failures"]:
        f["figure"] = Markup(f["figure"])
    if data["baseline"]:
        data["baseline"]["diff"] = Markup(data["baseline"]["diff"])
    if data["rules_cost"]:
        data["rules_cost"]["baseline_map"] = Markup(data["rules_cost"]["baseline_map"])
    if data["study"]:
        for k in ("figure_rates", "figure_failures"):
            data["study"][k] = Markup(data["study"][k])
    now = now or dt.datetime.now(dt.UTC)
    timing = inp.report.meta.get("timing", {})
    per = ", ".join(f"{r.prop.id} {r.seconds:.2f} s" for r in inp.report.rows)
    extra = "; ".join(f"{k} {v:.2f} s" for k, v in inp.extra_timings.items())
    commit = _git_commit()
    versions = ", ".join(f"{n} {v}" for n, v in _versions())
    run_line = (f"Generated {now.strftime('%Y-%m-%d %H:%M:%S %Z')} on {platform.node() or 'this machine'}"
                f" with {versions} · verification {timing.get('total_s', 0):.2f} s ({per})"
                + (f"; {extra}" if extra else "") + f" · lifedet checkout {commit or '(not a git checkout)'}")
    env = jinja2.Environment(loader=jinja2.PackageLoader("verify", "templates"), autoescape=True,
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    html = env.get_template("report.html.j2").render(**data, run_line=run_line, run_line_class=RUN_LINE)
    return html


def strip_run_line(html: str) -> str:
    """The page without its one varying line (for reproducibility and staleness checks)."""
    return "\n".join(line for line in html.split("\n") if RUN_LINE not in line)


def command_line() -> str:
    return " ".join(["lifedet"] + sys.argv[1:]) if sys.argv and sys.argv[0].endswith("lifedet") else \
        " ".join(sys.argv)
