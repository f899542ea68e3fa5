"""Property specs: `[[property]]` tables in the TOML files of a folder, validated up front.

Each property has `id`, `kind`, the kind's parameters, and optionally `scope` (reachable |
resets | all, default reachable), `severity` (critical | major | minor, default major),
`description` and `paired_with` (the id of the time-to-declaration property that keeps a
"never a wrong declaration" property from passing trivially). Every defect — unknown kind,
unknown or missing key, wrong type, a scope the kind does not handle, a duplicate id, a
dangling reference — is a `SpecError` (exit 2) naming the file, its line, the property id and
the key.
"""
from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn

from lifedet.errors import InputError
from lifedet.tomlsource import LineIndex
from lifedet.vocab import Severity
from verify.subject import Scope

COMMON = ("id", "kind", "scope", "severity", "description", "paired_with")
# The largest `horizon` (event kinds) and `steps` (declares_within): the bounded interval
# iteration costs one operator application per step, at λ = 0.935 about 13 ms per step summed
# over the refinement rounds a property may use (1.7, 1.6, 3.9 and 6.2 ms at 128k to 892k cells,
# `python benchmarks/horizon.py`; 25 ms with the machine's two cores shared by five jobs, also
# with the checked kernels of 39b3cba), so 10,000 steps (50 of the paper's 200-step campaigns)
# bound one property's iteration to two to four minutes on a 2-core machine (it usually stops
# much earlier, at a fixpoint: 20,000 steps took 8.7 s in all at λ 0.935). A longer horizon asks in
# effect for "until the first declaration": use horizon = "sample" (an unbounded iteration
# with a convergence test, whose cost does not grow with a step count).
MAX_HORIZON = 10_000




class SpecError(InputError):
    def __init__(self, file: str, pid: str | None, key: str, expected: str, line: int | None = None):
        self.file, self.pid, self.key, self.line = file, pid, key, line
        where = f"{file}:{line}" if line else file
        who = f"property '{pid}'" if pid else "property"
        super().__init__(f"{where}: {who}: key '{key}': {expected}")


@dataclass(frozen=True)
class Property:
    id: str
    kind: str
    scope: Scope
    severity: Severity
    description: str
    params: Mapping[str, Any] = field(default_factory=dict)
    source: str = "<spec>"
    line: int | None = None
    paired_with: str | None = None


def default_specs_dir() -> Path:
    """The shipped pre-launch property set for the Orbilander (package data)."""
    return Path(str(resources.files("verify") / "default_specs"))


@dataclass(frozen=True)
class SpecFile:
    path: Path
    sha256: str


@dataclass(frozen=True)
class SpecSet:
    """A spec folder or file read once: its path, every file with the sha256 of the bytes the
    properties came from (the report's provenance), and the validated properties."""

    path: Path
    files: tuple[SpecFile, ...]
    properties: tuple[Property, ...]

    def __iter__(self):
        return iter(self.properties)

    def __len__(self) -> int:
        return len(self.properties)


def open_specs(path: str | Path | None = None) -> SpecSet:
    """All properties of a folder of spec files (sorted by file name), or of one file; each
    file read once through the guarded reader (`None`: the shipped set)."""
    import hashlib

    from lifedet.fileio import decode_text, read_input_bytes

    p = default_specs_dir() if path is None else Path(path)
    if p.is_dir():
        names = sorted(p.glob("*.toml"))
        if not names:
            raise InputError(f"{p}: no spec files (*.toml) in this folder")
    elif os.path.lexists(p):  # a file, or what stands there: the guarded reader says which
        names = [p]
    else:
        raise InputError(f"{p}: spec folder or file not found")
    props: list[Property] = []
    files: list[SpecFile] = []
    seen: dict[str, Property] = {}
    for f in names:
        # a regular file of at most 16 MiB (not /dev/zero, a FIFO or a directory); InputError naming it
        data = read_input_bytes(f, "spec file")
        files.append(SpecFile(f, hashlib.sha256(data).hexdigest()))
        for q in parse_file(f, decode_text(data, str(f))):
            if q.id in seen:
                raise SpecError(q.source, q.id, "id", f"duplicate id (already defined in "
                                f"{seen[q.id].source}:{seen[q.id].line})", q.line)
            seen[q.id] = q
            props.append(q)
    if not props:  # a gate that checks nothing must not pass
        what = "folder" if p.is_dir() else "file"
        raise InputError(f"{p}: the spec {what} defines no [[property]] (expected at least one; "
                         "a check of nothing would pass every policy)")
    _check_references(props, seen)
    return SpecSet(path=p, files=tuple(files), properties=tuple(props))


def load_specs(path: str | Path | None = None) -> list[Property]:
    """The properties of `open_specs(path)`."""
    return list(open_specs(path).properties)


def parse_file(path: Path, text: str) -> list[Property]:
    """The properties of one spec file's text (`path` names it in messages)."""
    src = str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{src}: not valid TOML: {e}") from None
    lines = LineIndex(text)  # one scan: every property's line in time linear in the file
    for k in data:
        if k != "property":
            raise SpecError(src, None, k, "unknown top-level key (expected [[property]] tables)",
                            lines.line((k,)))
    entries = data.get("property", [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise SpecError(src, None, "property", "expected [[property]] tables", lines.line(("property",)))
    return [_read(src, lines, i, e, path.parent) for i, e in enumerate(entries)]


def _read(src: str, lines: LineIndex, i: int, e: dict, folder: Path) -> Property:
    from verify.properties import KINDS

    def fail(key: str, expected: str, pid: str | None = None) -> NoReturn:
        raise SpecError(src, pid, key, expected, lines.line(("property", i, key)) or
                        lines.line(("property", i)))

    pid = e.get("id")
    if not isinstance(pid, str) or not pid.strip():
        fail("id", "missing required key, expected a non-empty string" if "id" not in e else
             f"expected a non-empty string, got {_tname(pid)}")
    kind = e.get("kind")
    if kind is None:
        fail("kind", "missing required key, expected one of " + ", ".join(KINDS), pid)
    if not isinstance(kind, str) or kind not in KINDS:
        fail("kind", f"unknown kind {kind!r} (expected one of {', '.join(KINDS)})", pid)
    k = KINDS[kind]
    allowed = set(COMMON) | {p.name for p in k.params}
    for key in e:
        if key not in allowed:
            fail(key, f"unknown key for kind {kind} (allowed: {', '.join(sorted(allowed))})", pid)
    scope = e.get("scope", "reachable")
    if not isinstance(scope, str) or scope not in {s.value for s in Scope}:
        fail("scope", f"expected one of reachable, resets, all, got {scope!r}", pid)
    if Scope(scope) not in k.scopes:
        fail("scope", f"kind {kind} handles scopes {', '.join(s.value for s in k.scopes)}, not {scope}", pid)
    sev = e.get("severity", "major")
    if not isinstance(sev, str) or sev.upper() not in Severity.__members__:
        fail("severity", f"expected one of critical, major, minor, got {sev!r}", pid)
    desc = e.get("description", "")
    if not isinstance(desc, str):
        fail("description", f"expected a string, got {_tname(desc)}", pid)
    pair = e.get("paired_with")
    if pair is not None and not isinstance(pair, str):
        fail("paired_with", f"expected a property id (a string), got {_tname(pair)}", pid)
    params: dict[str, Any] = {}
    for prm in k.params:
        if prm.name not in e:
            if prm.required:
                fail(prm.name, f"missing required key for kind {kind}, expected {_expect(prm.type)}", pid)
            continue
        params[prm.name] = _typed(e[prm.name], prm.type, lambda exp: fail(prm.name, exp, pid))
    if k.event and Scope(scope) == Scope.ALL:
        for key in ("max_probability", "horizon"):
            if key in params:
                fail(key, "a probability needs start points: use scope reachable or resets (in "
                          "scope all every belief is a start, so any bad belief has probability 1)", pid)
    if k.validate is not None:  # the kind's own checks of its parameters
        k.validate(params, folder, lambda key, expected: fail(key, expected, pid))
    return Property(id=pid, kind=kind, scope=Scope(scope), severity=Severity[sev.upper()],
                    description=desc, params=params, source=src,
                    line=lines.line(("property", i)), paired_with=pair)


def _check_references(props: list[Property], byid: dict[str, Property]) -> None:
    from verify.properties import KINDS

    for q in props:
        if q.paired_with is not None:
            other = byid.get(q.paired_with)
            if other is None:
                raise SpecError(q.source, q.id, "paired_with", f"unknown property id '{q.paired_with}'", q.line)
            if not KINDS[other.kind].liveness:
                raise SpecError(q.source, q.id, "paired_with", f"'{q.paired_with}' is a {other.kind} "
                                "property, expected a time-to-declaration kind (declares_within, "
                                "declares_eventually)", q.line)
        refs = KINDS[q.kind].references
        if refs is not None:
            def fail(key: str, expected: str, q: Property = q) -> None:
                raise SpecError(q.source, q.id, key, expected, q.line)
            refs(q, byid, fail)


def _typed(v: Any, t: str, fail) -> Any:
    if t == "int":
        if not isinstance(v, int) or isinstance(v, bool):
            fail(f"expected an integer, got {_tname(v)}")
        return v
    if t == "count":
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            fail(f"expected an integer ≥ 1, got {v!r}")
        return v
    if t == "steps":
        if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= MAX_HORIZON:
            fail(f"expected an integer from 1 to {MAX_HORIZON:,} (the maximum: each step costs one pass "
                 f"of the interval iteration), got {v!r}")
        return v
    if t in ("number", "probability"):
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            fail(f"expected {_expect(t)}, got {_tname(v)}")
        if t == "probability" and not 0.0 <= v <= 1.0:
            fail(f"expected a probability in [0, 1], got {v}")
        return float(v)
    if t == "budget":
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= v < 1.0:
            fail(f"expected a probability budget δ with 0 ≤ δ < 1, got {v!r}")
        return float(v)
    if t == "positive":
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not (math.isfinite(v) and v > 0):
            fail(f"expected a positive number, got {v!r}")
        return float(v)
    if t == "horizon":
        if v == "sample":
            return v
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            fail(f'expected a number of steps ≥ 1 or "sample", got {v!r}')
        if v > MAX_HORIZON:
            fail(f"{v} steps is above the maximum horizon {MAX_HORIZON:,} (each step costs one "
                 'pass of the interval iteration); for "until the first declaration" use '
                 'horizon = "sample"')
        return v
    if t == "str":
        if not isinstance(v, str):
            fail(f"expected a string, got {_tname(v)}")
        return v
    if t == "list[str]":
        if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
            fail(f"expected a non-empty array of property ids, got {_tname(v)}")
        return list(v)
    if t == "table[probability]":
        if not isinstance(v, dict):
            fail(f"expected a table of class = probability, got {_tname(v)}")
        if not v:
            fail("expected at least one hidden class")
        for kk, vv in v.items():
            if not isinstance(vv, (int, float)) or isinstance(vv, bool) or not 0 <= vv <= 1:
                fail(f"expected a probability in [0, 1] for class '{kk}', got {vv!r}")
        return {kk: float(vv) for kk, vv in v.items()}
    raise AssertionError(t)


def _expect(t: str) -> str:
    return {"int": "an integer", "count": "an integer ≥ 1", "steps": f"an integer from 1 to {MAX_HORIZON:,}",
            "number": "a number", "probability": "a probability in [0, 1]",
            "str": "a string", "list[str]": "an array of property ids",
            "budget": "a probability budget δ with 0 ≤ δ < 1", "positive": "a positive number",
            "horizon": f'a number of steps from 1 to {MAX_HORIZON:,} or "sample"',
            "table[probability]": "a table of class = probability"}[t]


def _tname(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    return {int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(v), type(v).__name__)


# ---------------------------------------------------------------------------------------------
# flight rules from a spec set (`lifedet solve --rules-from SPECS`)


@dataclass(frozen=True)
class RuleDerivation:
    """The rule table a spec set's state–action properties state, and the properties that a
    rule cannot enforce (each with the reason): those the verifier checks, the planner does not
    plan inside."""

    table: dict[str, Any]  # the [rules] table, as in a mission file
    enforced: tuple[str, ...]  # ids of the properties turned into rules
    not_enforced: tuple[tuple[str, str], ...]  # (id, why)


def mission_rules(specs, mission) -> RuleDerivation:
    """`rules_from_specs` for a mission's declaration actions and hidden classes."""
    return rules_from_specs(specs, {x.name: x.declares for x in mission.declarations}, mission.hidden_states)


def rules_from_specs(specs, declarations: dict[str, int], classes: tuple[str, ...]) -> RuleDerivation:
    """`declaration_confidence` → a minimum posterior per declaration action (the largest any
    property asks of that class), `evidence_before_declaration` → `min_outcomes_before_declaration`
    (the largest k). A rule holds at every belief, so it enforces the property in every scope and
    at budget 0 (the budgeted twins too). Everything else is quantitative or about the closed
    loop (a probability, a time to declaration, robustness), which no constraint on the actions
    at a belief can state: checked, not enforced."""
    need: dict[int, float] = {}
    k = 0
    enforced, skipped = [], []
    for p in specs:
        if p.kind == "declaration_confidence":
            for cls, t in p.params["min_posterior"].items():
                if cls not in classes:
                    skipped.append((p.id, f"class '{cls}' is not a hidden class of this mission ({', '.join(classes)})"))
                    continue
                y = classes.index(cls)
                need[y] = max(need.get(y, 0.0), float(t))
            enforced.append(p.id)
        elif p.kind == "evidence_before_declaration":
            k = max(k, int(p.params["min_outcomes"]))
            enforced.append(p.id)
        else:
            skipped.append((p.id, _WHY_NOT.get(p.kind, "not a constraint on the actions at a belief")))
    table: dict[str, Any] = {}
    if k:
        table["min_outcomes_before_declaration"] = k
    for name, y in sorted(declarations.items()):
        if y in need and need[y] > 0:
            table[name] = {"min_posterior": need[y]}
    return RuleDerivation(table=table, enforced=tuple(enforced), not_enforced=tuple(skipped))


_WHY_NOT = {
    "misclassification_bound": "a bound on a probability over the closed loop (checked; `solve --specs` searches λ for it)",
    "declares_within": "a probability of declaring in time (a property of the whole closed loop)",
    "declares_eventually": "liveness of the closed loop (the planner never forbids non-declaring actions)",
    "mean_steps_to_declaration": "an expected time (a property of the whole closed loop)",
    "threshold_structure": "a shape of the regions (rule-compliant optima are usually threshold policies: checked)",
    "feasible_actions": "already planned: the solvers never choose an instrument the chamber cannot feed",
    "robust_to": "a property under another environment",
}
