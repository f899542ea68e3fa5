"""`verify_policy`: the library entry point of verification (what `lifedet verify` calls).

Loads a policy and a spec set, rebuilds the model the policy was solved for (from the mission
embedded in the policy, or another one with the fingerprint checked), checks every property and
returns a `verify.report.Report`. Input problems raise `lifedet.errors.InputError`; nothing here
prints or exits.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from lifedet.errors import InputError
from verify.report import Report


class BaselineError(InputError):
    """An input error met on the baseline policy of a report (its file, its model, the specs
    checked on it): the command names the baseline's flag, not the spec file."""


def verify_policy(policy_path: str | Path, specs: str | Path | None = None, *,
                  mission_path: str | None = None, allow_mismatch: bool = False,
                  strict: bool = False, second_opinion: str | None = None) -> Report:
    """Load a policy and specs, rebuild the model, check every property: a `Report`.
    `second_opinion="storm"` has Storm re-compute every proved interval (`verify.storm`;
    its rows in `meta["second_opinion"]`, a disagreement makes the exit code 3)."""
    from lifedet.policy import AlphaVectorPolicy, rebuild_model
    from verify import properties as P
    from verify import report as R
    from verify.specs import default_specs_dir, load_specs
    from verify.subject import Subject

    if second_opinion not in (None, "storm"):
        raise ValueError(f"unknown second opinion {second_opinion!r} (expected 'storm')")
    if second_opinion == "storm":
        from verify.storm import load_stormpy

        load_stormpy()  # missing: an input problem, reported before the run
    t0 = time.perf_counter()
    policy = AlphaVectorPolicy.load(policy_path)
    specs_path = default_specs_dir() if specs is None else specs
    props = load_specs(specs_path)
    mission, model = rebuild_model(policy, str(policy_path), mission_path, allow_mismatch)
    t_model = time.perf_counter() - t0
    subject = Subject(model, policy, mission, thresholds=P.thresholds_of(props))
    results = P.run(subject, props)
    t_run = time.perf_counter()
    opinion = None
    if second_opinion == "storm":
        from verify import storm

        opinion = storm.second_opinion(subject, results)
    rows = tuple(R.Row(p, v, dt) for p, v, dt in results)
    meta = {
        "policy": str(policy_path), "specs": str(specs_path),
        "mission": mission.name, "mission_source": mission_path or "embedded in the policy",
        "model_fingerprint": model.fingerprint, "policy_fingerprint": policy.model_fingerprint,
        "fingerprint_match": model.fingerprint == policy.model_fingerprint,
        "lambda": policy.solver.get("lambda"),
        "solver": {k: policy.solver.get(k) for k in ("name", "version", "root_gap", "alpha_count",
                                                     "stop_reason", "options")},
        "float_region_mismatches": list(subject.regions.mismatches) if subject.two_class else [],
        "resolution": vars(subject.budget.resolution).copy(),
        "cells_per_volume": np.diff(subject.partition().start).tolist() if subject.two_class else [],
        "timing": {"model_s": round(t_model, 3), "total_s": round(time.perf_counter() - t0, 3),
                   **{k: round(v, 3) for k, v in subject.timings.items()}},
    }
    if opinion is not None:
        meta["timing"]["second_opinion_s"] = round(time.perf_counter() - t_run, 3)
        meta["second_opinion"] = opinion
    return R.Report(rows, meta, strict=strict)


def simulate_for_report(policy_path: str | Path, mission_path: str | None = None,
                        allow_mismatch: bool = False, episodes: int = 10_000, steps: int = 200,
                        seed: int = 0) -> dict:
    """Rollouts of the policy and of the mission's ConOps (its variant, the default
    thresholds) in the paper's protocol, for the report's simulation section."""
    from lifedet import simulate as S
    from lifedet.conops import DEFAULT_T_ABIOTIC, DEFAULT_T_BIOTIC, conops
    from lifedet.policy import AlphaVectorPolicy, rebuild_model

    policy = AlphaVectorPolicy.load(policy_path)
    mission, model = rebuild_model(policy, str(policy_path), mission_path, allow_mismatch)
    env = S.environment(model, mission)
    out = {"settings": {"episodes": episodes, "steps": steps, "seed": seed, "truth": env.sampler.label},
           "policy_label": f"policy ({Path(policy_path).name})",
           "policy": S.simulate(env, S.PolicyController(policy), episodes=episodes, steps=steps,
                                seed=seed).to_dict()}
    if model.accumulate >= 0 and model.n_hidden == 2:
        c = conops(model, mission.choices.conops, DEFAULT_T_BIOTIC, DEFAULT_T_ABIOTIC)
        out["conops_label"] = c.label
        out["conops"] = S.simulate(env, c, episodes=episodes, steps=steps, seed=seed).to_dict()
    return out


def report_policy(policy_path: str | Path, specs: str | Path | None = None, *,
                  mission_path: str | None = None, allow_mismatch: bool = False, strict: bool = False,
                  simulate: bool = False, simulation: dict | None = None,
                  baseline: str | Path | None = None, command: str = "", selfcheck: bool = True,
                  verified: Report | None = None, executor: dict | None = None,
                  study=None):
    """Verify (unless `verified` is given), run the tool self-check, optionally simulate and
    compare with a baseline policy; `study` (`lifedet.experiments.study.report_section`) adds
    the robustness section; returns (`verify.html.Inputs`, rendered HTML)."""
    from lifedet.fileio import read_input_bytes
    from lifedet.policy import AlphaVectorPolicy, rebuild_model
    from verify import html as H
    from verify import selfcheck as SC
    from verify.specs import default_specs_dir

    t0 = time.perf_counter()
    rep = verified if verified is not None else verify_policy(
        policy_path, specs, mission_path=mission_path, allow_mismatch=allow_mismatch, strict=strict)
    policy = AlphaVectorPolicy.load(policy_path)
    mission, model = rebuild_model(policy, str(policy_path), mission_path, allow_mismatch=True)
    timings: dict[str, float] = {}
    sc = None
    if selfcheck:
        t = time.perf_counter()
        sc = SC.run(model, policy, mission, read_input_bytes(policy_path, "policy file"))
        timings["tool self-check"] = time.perf_counter() - t
    if simulate and simulation is None:
        t = time.perf_counter()
        simulation = simulate_for_report(policy_path, mission_path, allow_mismatch)
        timings["simulation"] = time.perf_counter() - t
    base = None
    if baseline is not None:
        t = time.perf_counter()
        bmission = None
        try:  # an error here is the baseline's (its file, or the specs on its model), not the specs'
            bpol = AlphaVectorPolicy.load(baseline)
            bmission, bmodel = rebuild_model(bpol, str(baseline))
            brep = verify_policy(baseline, specs, strict=strict)
        except InputError as e:
            other = (f" (the baseline is a policy of mission '{bmission.name}', the report's of "
                     f"'{mission.name}': compare with an earlier policy of the same mission)"
                     if bmission is not None and bmission.name != mission.name else "")
            raise BaselineError(f"{e}{other}") from None
        base = H.Baseline(str(baseline), brep, bpol, bmission, bmodel)
        timings["baseline verification"] = time.perf_counter() - t
    sp = Path(default_specs_dir() if specs is None else specs)
    files = tuple(sorted(sp.glob("*.toml"))) if sp.is_dir() else (sp,)
    inp = H.Inputs(report=rep, policy_path=str(policy_path), policy=policy, mission=mission, model=model,
                   spec_files=files, selfcheck=sc, simulation=simulation, baseline=base, command=command,
                   executor=executor, study=study, extra_timings={**timings, "report": time.perf_counter() - t0})
    return inp, H.render(inp)
