"""Rendering verdicts: the terminal table, JSON (schema `lifedet-verify/1`) and JUnit XML.

Renderers only read a `Report`; they never decide anything. The exit code is a pure function
of the verdicts (`exit_code`). An HTML renderer belongs here too, as another function of
`Report`, with its jinja2 templates in `verify/templates/` and `autoescape=True`.

Unbounded values are findings, not errors (the expected steps of a policy that never declares
are infinite): JSON writes them as the string "inf" (`lifedet.jsonsafe`), text as "∞"
(`num`), so every output is written for the policies the verifier exists to catch.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Any

from lifedet import jsonsafe
from lifedet.errors import ExitCode
from verify.specs import Property, Severity
from verify.verdict import Status, Verdict

SCHEMA = "lifedet-verify/1"


@dataclass(frozen=True)
class Row:
    prop: Property
    verdict: Verdict
    seconds: float

    @property
    def blocking(self) -> bool:
        """A critical or major violation (what makes `lifedet verify` exit 1)."""
        return self.verdict.status == Status.VIOLATED and self.prop.severity >= Severity.MAJOR

    @property
    def warning(self) -> bool:
        return self.verdict.status == Status.VIOLATED and self.prop.severity == Severity.MINOR


@dataclass(frozen=True)
class Report:
    rows: tuple[Row, ...]
    meta: dict[str, Any] = field(default_factory=dict)
    strict: bool = False

    @property
    def exit_code(self) -> int:
        so = self.meta.get("second_opinion")
        if so is not None and not so["agree"]:  # another engine contradicts a proved interval
            return ExitCode.INTERNAL
        return exit_code(self.rows, self.strict)


def exit_code(rows, strict: bool) -> int:
    """1 if a critical or major property is violated (or, with `strict`, any property is
    inconclusive), else 0. Minor violations are warnings."""
    if any(r.blocking for r in rows):
        return ExitCode.VIOLATION
    if strict and any(r.verdict.status == Status.INCONCLUSIVE for r in rows):
        return ExitCode.VIOLATION
    return ExitCode.OK


# ---------------------------------------------------------------------------------------------
# JSON


def to_json(report: Report) -> dict[str, Any]:
    counts = {s.name.lower(): sum(1 for r in report.rows if r.verdict.status == s) for s in Status}
    return {
        "schema": SCHEMA,
        **report.meta,
        "strict": report.strict,
        "exit_code": report.exit_code,
        "summary": {**counts, "total": len(report.rows),
                    "blocking": [r.prop.id for r in report.rows if r.blocking],
                    "warnings": [r.prop.id for r in report.rows if r.warning],
                    "inconclusive_ids": [r.prop.id for r in report.rows
                                         if r.verdict.status == Status.INCONCLUSIVE]},
        "verdicts": [row_json(r) for r in report.rows],
    }


def row_json(r: Row) -> dict[str, Any]:
    v = r.verdict.as_dict()
    return {"id": r.prop.id, "kind": r.prop.kind, "scope": r.prop.scope.value,
            "severity": r.prop.severity.name.lower(), "description": r.prop.description,
            "source": f"{r.prop.source}:{r.prop.line}" if r.prop.line else r.prop.source,
            "paired_with": r.prop.paired_with, "params": dict(r.prop.params),
            "status": v["status"], "reason": v["reason"], "bounds": v["bounds"],
            "probability": _jsonable(v["probability"]), "exact": v["exact"],
            "engine": v["engine"], "time_s": round(r.seconds, 4), "trace": v["trace"],
            "evidence": _jsonable(v["evidence"])}


def _jsonable(x: Any) -> Any:
    """Plain JSON values: numpy scalars and arrays converted, keys as strings; infinities stay
    floats here and become "inf" in `dumps` (a NaN is an internal error there)."""
    import numpy as np

    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def dumps(report: Report) -> str:
    """The JSON report, strict: unbounded values as the string "inf" (README, *JSON*)."""
    return jsonsafe.dumps(to_json(report), indent=2)


def num(v: float) -> str:
    """A bound as text: "∞" for an unbounded one, scientific notation where small."""
    if math.isinf(v):
        return "∞" if v > 0 else "-∞"
    return f"{v:.4g}" if v == 0 or 1e-3 <= abs(v) < 1e4 else f"{v:.3e}"


def bounds_text(lower: float | None, upper: float | None) -> str:
    """"[lo, hi]" ("" without bounds), an unbounded side as ∞."""
    if lower is None and upper is None:
        return ""
    return f"[{'–' if lower is None else num(lower)}, {'–' if upper is None else num(upper)}]"


def unbounded(v: Verdict) -> bool:
    """Whether a verdict's bounds (or its event probability) have an infinite side."""
    vals = [v.lower, v.upper] + ([v.probability.get("lower"), v.probability.get("upper")]
                                 if v.probability else [])
    return any(isinstance(x, float) and math.isinf(x) for x in vals)


def interrupted_note(solver: dict) -> str | None:
    """One sentence when the policy's solve was stopped by Ctrl-C (its metadata says
    `stop_reason: "interrupted"`), else None: inspect, verify and the report show it."""
    if solver.get("stop_reason") != "interrupted":
        return None
    gap, want = solver.get("root_gap"), (solver.get("options") or {}).get("precision")
    g = f"root gap {gap:.3e}" if isinstance(gap, (int, float)) else "root gap not recorded"
    w = f" where {want:g} was asked" if isinstance(want, (int, float)) else ""
    return (f"the solve was interrupted (Ctrl-C) before it converged: {g}{w}; the bounds are "
            "valid, the policy is the best found so far")


# ---------------------------------------------------------------------------------------------
# terminal table


def _clean(s: str) -> str:
    """Printable text only (descriptions come from spec files)."""
    return "".join(c if c.isprintable() else " " for c in str(s))


def render_table(report: Report) -> str:
    head = ("status", "severity", "id", "kind", "scope", "bounds", "limit", "time", "reason")
    rows = []
    for r in report.rows:
        v = r.verdict
        st = v.status.name + (" (warning)" if r.warning else "")
        bd = bounds_text(v.lower, v.upper)
        rows.append((st, r.prop.severity.name.lower(), r.prop.id, r.prop.kind, r.prop.scope.value,
                     bd, limit_text(r), f"{r.seconds:.2f}s", v.reason))
    rows = [tuple(_clean(c) for c in row) for row in rows]
    w = [max(len(head[i]), *(len(row[i]) for row in rows)) if rows else len(head[i]) for i in range(8)]
    fmt = "  ".join(f"{{:<{n}}}" for n in w) + "  {}"
    lines = [fmt.format(*head), fmt.format(*("-" * n for n in w), "-" * 6)]
    lines += [fmt.format(*row) for row in rows]
    c = {s: sum(1 for r in report.rows if r.verdict.status == s) for s in Status}
    m = report.meta
    lines.append("")
    lines.append(f"{len(report.rows)} properties: {c[Status.PROVED]} proved, {c[Status.VIOLATED]} violated, "
                 f"{c[Status.INCONCLUSIVE]} inconclusive; exit {report.exit_code}"
                 + (f" (policy {_clean(m.get('policy', ''))}, λ = {m.get('lambda')})" if m else ""))
    note = interrupted_note(m.get("solver") or {})
    if note:
        lines.append(f"note: {note}")
    if any(unbounded(r.verdict) for r in report.rows):
        lines.append("note: ∞ is an unbounded value (e.g. the expected steps of a policy that may "
                     "never declare); JSON writes it as \"inf\"")
    if m.get("second_opinion"):
        lines += [""] + second_opinion_lines(m["second_opinion"])
    for r in report.rows:
        if r.verdict.status == Status.VIOLATED and r.verdict.trace is not None:
            lines.append("")
            lines.append(f"trace for {_clean(r.prop.id)} ({r.prop.scope.value}):")
            lines += ["  " + _clean(t) for t in format_trace(r.verdict.trace)]
    return "\n".join(lines)


def second_opinion_lines(so: dict) -> list[str]:
    """Storm's interval beside ours, one line per quantity (`verify.storm.second_opinion`)."""
    from lifedet.jsonsafe import number

    def iv(a, b) -> str:
        return f"[{_sci(number(a))}, {_sci(number(b))}]"

    out = [f"second opinion ({so['engine']}): "
           + ("every proved interval contains Storm's value" if so["agree"] else
              f"DISAGREES on {', '.join(_clean(i) for i in so['disagreements'])}")]
    for r in so["rows"]:
        out.append(f"  {'agree   ' if r['agree'] else 'DISAGREE'}  {_clean(r['id']):<52} ours "
                   f"{iv(r['ours']['lower'], r['ours']['upper']):<24} Storm {iv(r['storm']['min'], r['storm']['max'])}")
        out += [f"            {_clean(p)}" for p in r["problems"]]
    return out


def _sci(v: float | None) -> str:
    """Bounds in scientific notation where they are small (a 1e-31 bound must read as one)."""
    if v is None:
        return "-"
    return f"{v:.4g}" if v == 0 or 1e-3 <= abs(v) < 1e4 else f"{v:.3e}"


def limit_text(r: Row) -> str:
    """What the bounds are compared with: the budget δ of an event property (`≤ 0` for a
    qualitative one: any path violates), ε, p or T of a quantitative one."""
    p = r.prop.params
    if "max_probability" in p:
        return f"≤ {p['max_probability']:g}"
    if r.verdict.probability is not None:
        return "≤ 0 (any path)"
    for key, sign in (("epsilon", "≤"), ("probability", "≥"), ("max_steps", "≤")):
        if key in p:
            return f"{sign} {p[key]:g}"
    return ""


def format_trace(tr) -> list[str]:
    out = []
    width = max((len(s.state_label) for s in tr.steps), default=5)
    for i, s in enumerate(tr.steps):
        loop = "↻ " if tr.loop_start is not None and i == tr.loop_start else "  "
        out.append(f"{loop}{i:>3}  {s.state_label:<{width}} P(biotic)={s.belief:<12.6g} {s.action_name:<16} "
                   f"{s.outcome_label}  (p={s.probability:.3g})")
    if tr.loop_start is not None:
        out.append(f"     steps {tr.loop_start}.. repeat forever")
    return out


# ---------------------------------------------------------------------------------------------
# JUnit XML


def to_junit(report: Report) -> str:
    """One <testcase> per property. A testcase fails (<failure>) exactly when it makes the
    command exit 1: a critical or major violation, or an inconclusive verdict with --strict
    (reported as <error>). Minor violations pass with a warning in <system-out>; other
    inconclusive verdicts are <skipped>."""
    rows = report.rows
    fails = sum(1 for r in rows if r.blocking)
    errs = sum(1 for r in rows if report.strict and r.verdict.status == Status.INCONCLUSIVE)
    skips = sum(1 for r in rows if not report.strict and r.verdict.status == Status.INCONCLUSIVE)
    total = sum(r.seconds for r in rows)
    suites = ET.Element("testsuites", name="lifedet verify", tests=str(len(rows)),
                        failures=str(fails), errors=str(errs), skipped=str(skips), time=f"{total:.3f}")
    suite = ET.SubElement(suites, "testsuite", name="lifedet verify " + str(report.meta.get("policy", "")),
                          tests=str(len(rows)), failures=str(fails), errors=str(errs),
                          skipped=str(skips), time=f"{total:.3f}")
    props = ET.SubElement(suite, "properties")
    for k in ("policy", "mission", "model_fingerprint", "lambda"):
        if k in report.meta:
            ET.SubElement(props, "property", name=k, value=_clean(str(report.meta[k])))
    solver = report.meta.get("solver") or {}
    if solver.get("stop_reason") is not None:
        ET.SubElement(props, "property", name="stop_reason", value=_clean(str(solver["stop_reason"])))
    note = interrupted_note(solver)
    if note:
        ET.SubElement(props, "property", name="note", value=_clean(note))
    for r in rows:
        v = r.verdict
        tc = ET.SubElement(suite, "testcase", classname=f"lifedet.verify.{r.prop.kind}",
                           name=_clean(f"{r.prop.id} [{r.prop.scope.value}]"), time=f"{r.seconds:.3f}")
        detail = _detail(r)
        if r.blocking:
            f = ET.SubElement(tc, "failure", message=_clean(v.reason), type=f"VIOLATED/{r.prop.severity.name.lower()}")
            f.text = detail
        elif v.status == Status.INCONCLUSIVE:
            if report.strict:
                e = ET.SubElement(tc, "error", message=_clean(v.reason), type="INCONCLUSIVE")
                e.text = detail
            else:
                ET.SubElement(tc, "skipped", message="INCONCLUSIVE: " + _clean(v.reason))
        out = ET.SubElement(tc, "system-out")
        out.text = ("WARNING: minor property violated\n" if r.warning else "") + detail
    ET.indent(suites)
    return ET.tostring(suites, encoding="unicode", xml_declaration=True) + "\n"


def _detail(r: Row) -> str:
    v = r.verdict
    lines = [f"status: {v.status.name}", f"severity: {r.prop.severity.name.lower()}",
             f"reason: {v.reason}"]
    if v.lower is not None:
        lines.append(f"bounds: [{_exact(v.lower)}, {_exact(v.upper)}] (lower <= truth <= upper)")
    if v.trace is not None:
        lines.append("trace:")
        lines += format_trace(v.trace)
    return "\n".join(_clean(l) for l in lines)


def _exact(v: float | None) -> str:
    """A bound in full precision for JUnit ("unbounded" for an infinite one)."""
    if v is None:
        return "none"
    return ("unbounded (∞)" if v > 0 else "unbounded (-∞)") if math.isinf(v) else repr(v)
