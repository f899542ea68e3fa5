"""`verify_policy`: the library entry point of verification (what `lifedet verify` calls).

Loads a policy and a spec set, rebuilds the model the policy was solved for (from the mission
embedded in the policy, or another one with the fingerprint checked), checks every property and
returns a `verify.report.Report`. Input problems raise `lifedet.errors.InputError`; nothing here
prints or exits.
"""
from __future__ import annotations

import time
from pathlib import Path

from verify.report import Report


def verify_policy(policy_path: str | Path, specs: str | Path | None = None, *,
                  mission_path: str | None = None, allow_mismatch: bool = False,
                  strict: bool = False) -> Report:
    """Load a policy and specs, rebuild the model, check every property: a `Report`."""
    from lifedet.policy import AlphaVectorPolicy, rebuild_model
    from verify import properties as P
    from verify import report as R
    from verify.specs import default_specs_dir, load_specs
    from verify.subject import Subject

    t0 = time.perf_counter()
    policy = AlphaVectorPolicy.load(policy_path)
    specs_path = default_specs_dir() if specs is None else specs
    props = load_specs(specs_path)
    mission, model = rebuild_model(policy, str(policy_path), mission_path, allow_mismatch)
    t_model = time.perf_counter() - t0
    subject = Subject(model, policy, mission, thresholds=P.thresholds_of(props))
    results = P.run(subject, props)
    rows = tuple(R.Row(p, v, dt) for p, v, dt in results)
    meta = {
        "policy": str(policy_path), "specs": str(specs_path),
        "mission": mission.name, "mission_source": mission_path or "embedded in the policy",
        "model_fingerprint": model.fingerprint, "policy_fingerprint": policy.model_fingerprint,
        "fingerprint_match": model.fingerprint == policy.model_fingerprint,
        "lambda": policy.solver.get("lambda"),
        "solver": {k: policy.solver.get(k) for k in ("name", "version", "root_gap", "alpha_count")},
        "float_region_mismatches": list(subject.regions.mismatches) if subject.two_class else [],
        "resolution": vars(subject.budget.resolution).copy(),
        "timing": {"model_s": round(t_model, 3), "total_s": round(time.perf_counter() - t0, 3),
                   **{k: round(v, 3) for k, v in subject.timings.items()}},
    }
    return R.Report(rows, meta, strict=strict)
