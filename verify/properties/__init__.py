"""Property kinds: the registry (`KINDS`) and the run over a spec set.

One file per property family, each checker named `check_<kind>` and returning a `Verdict` with
its evidence:

* `feasible` — `feasible_actions`;
* `liveness` — `declares_eventually`, `declares_within`;
* `confidence` — `declaration_confidence`; `evidence` — `evidence_before_declaration`;
* `threshold` — `threshold_structure`; `misclassification` — `misclassification_bound`;
* `robustness` — `robust_to`;
* `resources` — `energy_floor`, `sample_loss` (missions with `[resources]`).

Region kinds in scope `all` are decided on the exact regions (`verify.regions`), with z3 as the
second opinion (`region_check`). Every other check runs on the sound abstraction
(`verify.abstraction`): a property that holds there is PROVED; an abstract counterexample is
replayed on concrete beliefs and becomes VIOLATED with its exact trace, or the cells on its path
are split and the check repeated (`search`), up to the budget, then INCONCLUSIVE. Quantitative
kinds get sound bounds by interval value iteration (`common.quantitative`).
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from verify.properties.common import Kind, Param
from verify.properties.confidence import (
    ahead_declaration_confidence,
    check_declaration_confidence,
    thresholds_declaration_confidence,
)
from verify.properties.evidence import check_evidence_before_declaration
from verify.properties.feasible import ahead_feasible_actions, check_feasible_actions
from verify.properties.liveness import check_declares_eventually, check_declares_within, check_mean_steps_to_declaration
from verify.properties.misclassification import check_misclassification_bound
from verify.properties.resources import check_energy_floor, check_sample_loss
from verify.properties.robustness import check_robust_to, references_robust_to, validate_robust_to
from verify.properties.threshold import ahead_threshold_structure, check_threshold_structure
from verify.subject import Scope, Subject
from verify.verdict import Verdict

_ANY = (Scope.REACHABLE, Scope.RESETS, Scope.ALL)
_LOOP = (Scope.REACHABLE, Scope.RESETS)

# the risk parameters every event kind accepts (verify.properties.risk)
_RISK = (Param("max_probability", "budget", required=False,
               doc="δ in [0, 1): PROVED when P(bad event within the horizon) ≤ δ is proved"),
         Param("horizon", "horizon", required=False,
               doc='steps N ≥ 1 from each start point (default 200) or "sample"'))

KINDS: dict[str, Kind] = {k.name: k for k in (
    Kind("feasible_actions", _RISK, _ANY, check_feasible_actions,
         "never an instrument whose volume use exceeds the chamber volume", event=True,
         ahead=ahead_feasible_actions),
    Kind("declares_eventually", (), _ANY, check_declares_eventually,
         "with probability 1 a declaration follows (every bottom SCC of the closed loop declares)",
         liveness=True),
    Kind("declares_within", (Param("steps", "steps", doc="N from 1 to the maximum horizon"),
                             Param("probability", "probability", doc="p in [0, 1]")),
         _ANY, check_declares_within, "P(a declaration within N steps) ≥ p from every start point",
         liveness=True),
    Kind("mean_steps_to_declaration", (Param("max_steps", "positive", doc="T > 0"),
                                       Param("max_volume", "positive", required=False, doc="U > 0")),
         _LOOP, check_mean_steps_to_declaration,
         "E[steps to the next declaration] ≤ T (and E[volume used until then] ≤ U) from every start point",
         liveness=True),
    Kind("declaration_confidence", (Param("min_posterior", "table[probability]",
                                          doc="hidden class -> minimum posterior of the declared class"),) + _RISK,
         _ANY, check_declaration_confidence,
         "declare class y only when P(y) ≥ min_posterior[y]", declaration_safety=True, event=True,
         ahead=ahead_declaration_confidence, thresholds=thresholds_declaration_confidence),
    Kind("evidence_before_declaration", (Param("min_outcomes", "count", doc="k ≥ 1"),) + _RISK, _LOOP,
         check_evidence_before_declaration, "at least k instrument outcomes since the sample started before a declaration",
         declaration_safety=True, event=True),
    Kind("threshold_structure", _RISK, _ANY, check_threshold_structure,
         "per volume the biotic region is one upper interval and the abiotic region one lower interval",
         declaration_safety=True, event=True, ahead=ahead_threshold_structure),
    Kind("misclassification_bound", (Param("epsilon", "probability"),), _ANY, check_misclassification_bound,
         "P(the first declaration after a sample starts is wrong) ≤ ε from every start point",
         declaration_safety=True),
    Kind("energy_floor", _RISK, _ANY, check_energy_floor,
         "the battery never falls below its reserve ([resources.energy])", event=True),
    Kind("sample_loss", _RISK, _ANY, check_sample_loss,
         "no sample is lost to age ([resources.sample_age]); with max_probability: P(a loss "
         "within the horizon) ≤ δ", event=True),
    Kind("robust_to", (Param("properties", "list[str]"),
                       Param("accumulation_rate", "number", required=False),
                       Param("degradation", "number", required=False),
                       Param("mission", "str", required=False)),
         _ANY, check_robust_to, "re-check listed properties under a changed environment",
         validate=validate_robust_to, references=references_robust_to),
)}


def thresholds_of(props) -> tuple[float, ...]:
    """Belief values (P(class 1)) the partition must cut at, for declaration_confidence."""
    out: list[float] = []
    for p in props:
        hook = KINDS[p.kind].thresholds
        if hook is not None:
            out += hook(p)
    return tuple(v for v in out if 0 < v < 1)


def run(s: Subject, props, on_done: Callable | None = None) -> list[tuple[Any, Verdict, float]]:
    """Check every property; (property, verdict, seconds) in spec order."""
    byid = {p.id: p for p in props}
    for p in props:  # z3 second opinions start now, in a background thread, beside the rest
        ahead = KINDS[p.kind].ahead
        if ahead is not None:
            ahead(s, p)
    out = []
    for p in props:
        t = time.perf_counter()
        v = KINDS[p.kind].check(s, p, byid)
        s.drop_refined()
        dt = time.perf_counter() - t
        out.append((p, v, dt))
        if on_done is not None:
            on_done(p, v, dt)
    return out
