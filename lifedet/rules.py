"""Flight rules: hard constraints on the actions the onboard autonomy may take.

A mission's optional `[rules]` table states what a review board forbids whatever the reward
says. The planner treats the rules as constraints on the actions available at each belief (it
optimises over rule-compliant policies only, `lifedet.solvers`); the verifier proves them like
any property, from the policy's regions — it never trusts them.

    [rules]
    min_outcomes_before_declaration = 1    # k: at least k instrument outcomes since the sample started

    [rules.declare-biotic]                 # a table per declaration action, by its action name
    min_posterior = 0.95                   # declare only when P(declared class | history) >= 0.95

    [rules.declare-abiotic]
    min_posterior = 0.95

**What a rule is** (the extension point, `KINDS`): every rule restricts, per action, the
beliefs b = P(class 1) at which the action may be taken to a closed interval, separately at each
level j of the outcome counter. `Allowed` holds the resulting intervals `lo[a, j] ≤ b ≤ hi[a, j]`
(an empty interval: never); rules combine by intersection. A new rule kind is a `RuleKind` with
its keys, its parser and its `restrict(allowed, model_info)`; nothing else changes — the
solvers, the policy file and the verifier read `Allowed` only.

**The outcome counter.** `min_outcomes_before_declaration = k` (k ≥ 1) needs to know how many
informative instrument outcomes the current sample has seen, capped at k: an observed counter
j ∈ 0..k, updated deterministically (an informative outcome counts up, an uninformative use
keeps it, accumulation, declarations and lost samples — new samples — reset it to 0). It is
a component of the model's observed state (`lifedet.observed.StateSpace.n_count`), so the
model, its policies, the simulator and the C executor all carry it, and every per-state array
grows by the factor k + 1 (the build is the same vectorised code over k + 1 times the states:
linear in k). Where the confidence rules imply the rule (k = 1, no declaration allowed at the
prior) the state carries no counter (`counter_in_state`). It is the counter the verifier's
`evidence_before_declaration` tracks on its own (`verify.abstraction.counter.CounterProduct`):
the proof does not read the model's.
"""
from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# ---------------------------------------------------------------------------------------------
# the rule table


@dataclass(frozen=True)
class Rules:
    """The rule table of a mission (empty: no rules). Canonical: sorted, plain numbers."""

    min_posterior: tuple[tuple[str, float], ...] = ()  # (declaration action name, threshold)
    min_outcomes: int = 0  # outcomes before a declaration (0: no counter)

    def __bool__(self) -> bool:
        return bool(self.min_posterior) or self.min_outcomes > 0

    @property
    def counter_levels(self) -> int:
        """Levels of the observed outcome counter: 1 (no counter) or k + 1."""
        return self.min_outcomes + 1

    def threshold(self, action: str) -> float | None:
        return dict(self.min_posterior).get(action)

    def as_dict(self) -> dict[str, Any]:
        """The table as the mission file would state it (JSON-able, canonical order)."""
        out: dict[str, Any] = {}
        if self.min_outcomes:
            out["min_outcomes_before_declaration"] = self.min_outcomes
        for name, t in self.min_posterior:
            out[name] = {"min_posterior": t}
        return out

    def to_json(self) -> str:
        return json.dumps(self.as_dict(), sort_keys=True)

    def describe(self) -> list[str]:
        """One line per rule, for terminals and reports."""
        lines = [f"{name} only at posterior ≥ {t:g}" for name, t in self.min_posterior]
        if self.min_outcomes:
            lines.append(f"at least {self.min_outcomes} instrument outcome"
                         f"{'s' if self.min_outcomes > 1 else ''} before any declaration")
        return lines


def from_dict(data: dict[str, Any]) -> Rules:
    """A `Rules` from `as_dict()` output (policy files); no validation beyond types."""
    k = int(data.get("min_outcomes_before_declaration", 0))
    mp = tuple(sorted((str(n), float(v["min_posterior"])) for n, v in data.items()
                      if isinstance(v, dict) and "min_posterior" in v))
    return Rules(min_posterior=mp, min_outcomes=k)


# ---------------------------------------------------------------------------------------------
# parsing (mission files): every defect names the key and its line


Fail = Callable[[tuple, str], Any]  # (key path, expected) -> raises (tomlsource.Reader.fail)


@dataclass(frozen=True)
class RuleKind:
    """One kind of rule: the keys it owns in `[rules]`, how to read them, how it restricts
    the actions (the extension point: add a kind here, nothing else changes)."""

    name: str
    doc: str
    owns: Callable[[str, Any], bool]  # does key (with its value) belong to this kind?
    parse: Callable[[dict, dict, "Names", Fail], dict]  # -> fields of Rules it sets


@dataclass(frozen=True)
class Names:
    """What a mission knows about its actions when its rules are read."""

    declarations: dict[str, int]  # declaration action name -> class index
    classes: tuple[str, ...]


def _parse_confidence(table: dict, out: dict, names: Names, fail: Fail) -> dict:
    mp = []
    for key, v in table.items():
        if not isinstance(v, dict):
            continue
        if key not in names.declarations:
            fail(("rules", key), f"expected a declaration action ({', '.join(sorted(names.declarations))})")
        for k in v:
            if k != "min_posterior":
                fail(("rules", key, k), "unknown key (allowed here: min_posterior)")
        if "min_posterior" not in v:
            fail(("rules", key, "min_posterior"), "missing required key, expected a number in (0, 1]")
        t = v["min_posterior"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or not 0 < t <= 1:
            fail(("rules", key, "min_posterior"), f"expected a number in (0, 1], got {t!r}")
        mp.append((key, float(t)))
    return {"min_posterior": tuple(sorted(mp))}


def _parse_evidence(table: dict, out: dict, names: Names, fail: Fail) -> dict:
    k = table.get("min_outcomes_before_declaration", 0)
    if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= MAX_OUTCOMES:
        fail(("rules", "min_outcomes_before_declaration"),
             f"expected an integer in 0..{MAX_OUTCOMES}, got {k!r}")
    return {"min_outcomes": int(k)}


MAX_OUTCOMES = 20  # the counter multiplies the policy's observed states by k + 1

KINDS: tuple[RuleKind, ...] = (
    RuleKind("declaration_confidence", "a declaration action only where the posterior of its class is at "
             "least `min_posterior`", lambda k, v: isinstance(v, dict), _parse_confidence),
    RuleKind("evidence_before_declaration", "at least `min_outcomes_before_declaration` informative "
             "instrument outcomes since the sample started before any declaration",
             lambda k, v: k == "min_outcomes_before_declaration", _parse_evidence),
)


def parse(table: Any, names: Names, fail: Fail) -> Rules:
    """The `[rules]` table of a mission (`fail(path, expected)` raises with file and line)."""
    if not isinstance(table, dict):
        fail(("rules",), f"expected a table, got {type(table).__name__}")
    for key, v in table.items():
        if not any(kind.owns(key, v) for kind in KINDS):
            allowed = ["min_outcomes_before_declaration"] + [f"{d} (a table)" for d in sorted(names.declarations)]
            fail(("rules", key), f"unknown rule (allowed here: {', '.join(allowed)})")
    fields: dict[str, Any] = {}
    for kind in KINDS:
        fields.update(kind.parse(table, fields, names, fail))
    return Rules(**fields)


# ---------------------------------------------------------------------------------------------
# what the rules allow: per action and counter level, a closed interval of beliefs


@dataclass(frozen=True)
class Allowed:
    """lo[a, j] ≤ b ≤ hi[a, j]: where action a may be taken at counter level j (b = P(class 1),
    two hidden classes). An empty interval (lo > hi) means never. Without rules every action
    is allowed everywhere at the single level 0."""

    lo: np.ndarray  # (A, J)
    hi: np.ndarray  # (A, J)
    rules: Rules = field(default_factory=Rules)

    @property
    def levels(self) -> int:
        return self.lo.shape[1]

    def at(self, a: int, j: int, b: float) -> bool:
        return bool(self.lo[a, j] <= b <= self.hi[a, j])

    def mask(self, j: int, b: np.ndarray) -> np.ndarray:
        """(A, len(b)) bool: which actions the rules allow at each belief, counter level j."""
        b = np.asarray(b, dtype=float)
        return (self.lo[:, j, None] <= b[None, :]) & (b[None, :] <= self.hi[:, j, None])


def allowed(rules: Rules, action_names: tuple[str, ...], declares: np.ndarray) -> Allowed:
    """The intervals of every action at every counter level. A class-1 declaration with
    threshold T is allowed on [T, 1]; a class-0 declaration on [0, 1 − T] (the posterior of
    class 0 is 1 − b; 1 − T rounded to the nearest double: the verifier checks the exact
    property from the policy's regions, so a rounding here can only show up as a finding).
    Declarations are never allowed below the counter's top level k."""
    A, J = len(action_names), rules.counter_levels
    lo, hi = np.zeros((A, J)), np.ones((A, J))
    for name, t in rules.min_posterior:
        a = action_names.index(name)
        y = int(declares[a])
        if y == 1:
            lo[a, :] = t
        elif y == 0:
            hi[a, :] = 1.0 - t
        else:  # pragma: no cover - parse() admits declaration actions only
            raise ValueError(f"{name} is not a declaration")
    if rules.min_outcomes:
        dec = np.flatnonzero(np.asarray(declares) >= 0)
        lo[dec, :rules.min_outcomes], hi[dec, :rules.min_outcomes] = 1.0, 0.0
    return Allowed(lo=lo, hi=hi, rules=rules)


def counter_in_state(rules: Rules, action_names: tuple[str, ...], declares: np.ndarray,
                     prior_class1: float) -> int:
    """Levels of the outcome counter the model's observed state carries (`lifedet.observed`):
    1 (none) without an outcome rule, or when the confidence rules already imply it (k = 1 and
    no declaration allowed at the prior: a new sample starts at the prior and only an
    informative outcome moves the belief, so every allowed declaration follows an outcome);
    else k + 1. Decided from the mission alone, so a mission, its model and its policies agree.
    `action_names` and `declares` may list the declarations only."""
    k = rules.min_outcomes
    if k == 0:
        return 1
    if k == 1:
        al = allowed(Rules(min_posterior=rules.min_posterior), action_names, declares)
        dec = np.flatnonzero(np.asarray(declares) >= 0)
        if not any(al.lo[a, 0] <= prior_class1 <= al.hi[a, 0] for a in dec):
            return 1
    return k + 1


def counter_next(levels: int, j: int, informative: bool, resets: bool) -> int:
    """The counter after one step: up (capped) after an informative outcome, 0 after a new
    sample (accumulation, a declaration), unchanged after an uninformative use."""
    if resets:
        return 0
    return min(j + 1, levels - 1) if informative else j
