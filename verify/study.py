"""Verification of one fixed policy against many models: the verifier's half of
`lifedet study robustness`.

A study draws perturbed models (`lifedet.uncertainty`) and, for each, re-checks the spec set
with the *same* policy and the perturbed model in the verifier's place — the mechanism of
`robust_to` (`verify.properties.robustness`: `Subject(model, policy, mission)` with the
changed model). The study itself lives in `lifedet.experiments.study`, which must not import
the verifier (docs/architecture.md: only the CLI does); the CLI builds a `DrawVerifier` here and
hands it to the study as a plain callable. It is a frozen dataclass of the parsed specs, so it
pickles by value into every worker process or Dask worker, and a worker never needs the spec
folder itself (only a `robust_to` property that names a mission file reads a file there).
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from lifedet.mission import Mission
from lifedet.model import Model
from lifedet.policy import AlphaVectorPolicy
from verify.specs import Property, default_specs_dir, load_specs


@dataclass(frozen=True)
class PropertyVerdict:
    """One property's verdict on one model: what a study row keeps of a `Verdict`. `lower` /
    `upper` are the proved bounds of the property's quantity, or of P(bad event) for the event
    kinds (None when the kind has neither)."""

    id: str
    kind: str
    scope: str
    severity: str  # critical | major | minor
    status: str  # PROVED | VIOLATED | INCONCLUSIVE
    lower: float | None
    upper: float | None


@dataclass(frozen=True)
class DrawVerifier:
    """Checks every property of `props` for a policy against a model (a callable)."""

    props: tuple[Property, ...]
    specs: str  # where they came from (for messages)

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(p.id for p in self.props)

    def identity(self) -> str:
        """sha256 of what is checked (ids, kinds, scopes, severities, parameters): a resumed
        study must check the same properties."""
        data = [[p.id, p.kind, p.scope.value, p.severity.name, dict(p.params), p.paired_with]
                for p in self.props]
        return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()

    def __call__(self, model: Model, mission: Mission, policy: AlphaVectorPolicy) -> tuple[PropertyVerdict, ...]:
        from verify import properties as P
        from verify.subject import Subject

        policy.check_model(model, f"{self.specs}: model {model.name}")
        subject = Subject(model, policy, mission, thresholds=P.thresholds_of(self.props))
        out = []
        for prop, v, _ in P.run(subject, self.props):
            lo, hi = v.lower, v.upper
            if lo is None and hi is None and v.probability is not None:
                lo, hi = v.probability.get("lower"), v.probability.get("upper")
            out.append(PropertyVerdict(id=prop.id, kind=prop.kind, scope=prop.scope.value,
                                       severity=prop.severity.name.lower(), status=v.status.name,
                                       lower=None if lo is None else float(lo),
                                       upper=None if hi is None else float(hi)))
        return tuple(out)


def draw_verifier(specs: str | Path | None = None) -> DrawVerifier:
    """A verifier of the spec folder or file `specs` (default: the shipped pre-launch set);
    a bad spec is an `InputError` here, before any draw runs."""
    path = default_specs_dir() if specs is None else Path(specs)
    # the shipped set by its package name: the record of a study does not depend on the checkout
    return DrawVerifier(props=tuple(load_specs(path)), specs="verify/default_specs" if specs is None else str(path))
