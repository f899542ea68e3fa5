"""`verify_policy`: the library entry point of verification (what `lifedet verify` calls).

Verification is a function of opened data: a `lifedet.policy.PolicyCase` (the policy, the
mission and model it is checked against, its digest: `open_policy` reads the file once) and a
`verify.specs.SpecSet` (`open_specs`). It checks every property and returns a
`verify.report.Report`; the report side (`report_policy`) adds the self-check, rollouts and a
baseline, each from its own opened case. Input problems raise `lifedet.errors.InputError`;
nothing here reads a policy file, prints or exits.
"""
from __future__ import annotations

import time

import numpy as np

from lifedet.errors import InputError
from verify.report import Report


class BaselineError(InputError):
    """An input error met on the baseline policy of a report (its file, its model, the specs
    checked on it): the command names the baseline's flag, not the spec file."""


def with_states(v, model):
    """`v` with its trace's steps decoded into volume, energy and age (`Step.state`) when the
    model's observed state is a product (`lifedet.observed`); unchanged otherwise."""
    import dataclasses

    sp = model.space
    if v.trace is None or sp.trivial:
        return v
    steps = tuple(dataclasses.replace(s, state=tuple(sp.decode(s.volume).items()))
                  for s in v.trace.steps)
    return dataclasses.replace(v, trace=dataclasses.replace(v.trace, steps=steps))


def verify_policy(case, specs, *, strict: bool = False, second_opinion: str | None = None,
                  progress=None) -> Report:
    """Check every property of `specs` (a `SpecSet`) on the opened policy `case` (a
    `PolicyCase`): a `Report`. `second_opinion="storm"` has Storm re-compute every proved
    interval (`verify.storm`; its rows in `meta["second_opinion"]`, a disagreement makes the
    exit code 3). `progress(prop, verdict, seconds)` is called as each property is decided."""
    from verify import properties as P
    from verify import report as R
    from verify.subject import Subject

    if second_opinion not in (None, "storm"):
        raise ValueError(f"unknown second opinion {second_opinion!r} (expected 'storm')")
    if second_opinion == "storm":
        from verify.storm import load_stormpy

        load_stormpy()  # missing: an input problem, reported before the run
    t0 = time.perf_counter()
    policy, mission, model = case.policy, case.mission, case.model
    props = list(specs.properties)
    subject = Subject(model, policy, mission, thresholds=P.thresholds_of(props))
    results = [(p, with_states(v, model), dt) for p, v, dt in P.run(subject, props, on_done=progress)]
    t_run = time.perf_counter()
    opinion = None
    if second_opinion == "storm":
        from verify import storm

        opinion = storm.second_opinion(subject, results)
    rows = tuple(R.Row(p, v, dt) for p, v, dt in results)
    meta = {
        "policy": case.source, "specs": str(specs.path),
        "mission": mission.name, "mission_source": case.mission_source,
        "model_fingerprint": model.fingerprint, "policy_fingerprint": policy.model_fingerprint,
        "fingerprint_match": case.fingerprint_match,
        "lambda": case.lam,
        "solver": {k: policy.solver.get(k) for k in ("name", "version", "root_gap", "alpha_count",
                                                     "stop_reason", "options")},
        "float_region_mismatches": list(subject.regions.mismatches) if subject.two_class else [],
        "resolution": vars(subject.budget.resolution).copy(),
        "cells_per_volume": np.diff(subject.partition().start).tolist() if subject.two_class else [],
        "timing": {"model_s": round(case.open_s, 3), "total_s": round(time.perf_counter() - t0, 3),
                   **{k: round(v, 3) for k, v in subject.timings.items()}},
    }
    if opinion is not None:
        meta["timing"]["second_opinion_s"] = round(time.perf_counter() - t_run, 3)
        meta["second_opinion"] = opinion
    return R.Report(rows, meta, strict=strict)


def simulate_for_report(case, episodes: int = 10_000, steps: int = 200, seed: int = 0,
                        with_conops: bool = True) -> dict:
    """Rollouts of the policy and of the mission's ConOps (its variant, the default
    thresholds) in the paper's protocol, for the report's simulation section."""
    from lifedet import simulate as S
    from lifedet.conops import DEFAULT_T_ABIOTIC, DEFAULT_T_BIOTIC, conops

    mission, model = case.mission, case.model
    env = S.environment(model, mission)
    out = {"settings": {"episodes": episodes, "steps": steps, "seed": seed, "truth": env.sampler.label},
           "policy_label": f"policy ({case.name})",
           "policy": S.simulate(env, S.PolicyController(case.policy), episodes=episodes, steps=steps,
                                seed=seed).to_dict()}
    if with_conops and model.accumulate >= 0 and model.n_hidden == 2:
        c = conops(model, mission.choices.conops, DEFAULT_T_BIOTIC, DEFAULT_T_ABIOTIC)
        out["conops_label"] = c.label
        out["conops"] = S.simulate(env, c, episodes=episodes, steps=steps, seed=seed).to_dict()
    return out


def report_policy(case, specs, *, strict: bool = False, simulate: bool = False,
                  simulation: dict | None = None, baseline=None, command: str = "",
                  selfcheck: bool = True, verified: Report | None = None, executor: dict | None = None,
                  study=None, baseline_verified: Report | None = None, second_opinion: str | None = None,
                  progress=None):
    """Verify `case` against `specs` (unless `verified` is given), run the tool self-check,
    optionally simulate and compare with a `baseline` case (verified against the same specs,
    unless `baseline_verified` is its report; simulated too when the two plan under different
    rules, for the cost of the rules);
    `study` (`lifedet.experiments.study.report_section`) adds the robustness section;
    `second_opinion="storm"`: Storm re-computes the policy's proved intervals (`verify_policy`);
    `progress` as in `verify_policy`; returns (`verify.html.Inputs`, rendered HTML)."""
    from verify import html as H
    from verify import selfcheck as SC

    t0 = time.perf_counter()
    rep = verified if verified is not None else verify_policy(case, specs, strict=strict,
                                                              second_opinion=second_opinion, progress=progress)
    timings: dict[str, float] = {}
    sc = None
    if selfcheck:
        t = time.perf_counter()
        sc = SC.run(case)
        timings["tool self-check"] = time.perf_counter() - t
    if simulate and simulation is None:
        t = time.perf_counter()
        simulation = simulate_for_report(case)
        timings["simulation"] = time.perf_counter() - t
    base = None
    if baseline is not None:
        t = time.perf_counter()
        try:  # an error here is the baseline's (the specs on its model), not the specs'
            brep = baseline_verified if baseline_verified is not None else \
                verify_policy(baseline, specs, strict=strict)
        except InputError as e:
            other = (f" (the baseline is a policy of mission '{baseline.mission.name}', the report's of "
                     f"'{case.mission.name}': compare with an earlier policy of the same mission)"
                     if baseline.mission.name != case.mission.name else "")
            raise BaselineError(f"{e}{other}") from None
        timings["baseline verification"] = time.perf_counter() - t
        bsim = None
        if simulation is not None and baseline.mission.rules != case.mission.rules:
            # the cost of the rules needs the baseline's rollouts, in the protocol of the policy's
            t = time.perf_counter()
            st = simulation.get("settings", {})
            bsim = simulate_for_report(baseline, with_conops=False, **{k: st[k] for k in ("episodes", "steps", "seed")
                                                   if isinstance(st.get(k), int)})["policy"]
            timings["baseline simulation"] = time.perf_counter() - t
        base = H.Baseline(baseline, brep, bsim)
    inp = H.Inputs(report=rep, case=case, specs=specs, selfcheck=sc, simulation=simulation, baseline=base,
                   command=command, executor=executor, study=study,
                   extra_timings={**timings, "report": time.perf_counter() - t0})
    return inp, H.render(inp)
