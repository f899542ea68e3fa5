"""`lifedet import-policy`: an APPL `.policy` (pomdpsol, SARSOP.jl) as a lifedet `policy.npz`, so
that `lifedet verify`, `simulate` and `inspect` work on it unchanged. See docs/interop.md."""
from __future__ import annotations

import argparse
import json
import sys
import time

from lifedet.cli import common as C
from lifedet.cli.common import add_mission, add_overrides, load_mission_with_overrides, npz_path
from lifedet.errors import ExitCode, InputError

NAME = "import-policy"
ORDER = 46
BOUND_PRECISION = 1e-6
BOUND_TIMEOUT = 60.0


def register(sub) -> None:
    p = sub.add_parser(NAME, help="read an APPL .policy (pomdpsol, SARSOP.jl) into a policy.npz",
                       description=__doc__)
    C.input_arg(p, "policy_file", metavar="FILE.policy")
    add_mission(p, "the mission the policy was solved for: the one exported (default: the "
                   "Orbilander mission); give the same --lambda / --accumulation-rate as to export")
    add_overrides(p)
    C.input_arg(p, "--pomdp", metavar="FILE", default=None,
                   help="the model is this Cassandra .pomdp file (as `lifedet solve --pomdp`), "
                        "instead of a mission")
    p.add_argument("--solver-name", default="appl-pomdpsol", metavar="NAME",
                   help="recorded as the policy's solver name (default: appl-pomdpsol)")
    C.output_arg(p, "-o", "--output", required=True, type=npz_path, metavar="POLICY.npz")
    p.add_argument("--strict", action="store_true",
                   help="refuse (exit 2) vectors that evidently belong to another model or λ "
                        "(above the model's upper bound somewhere) instead of warning")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from lifedet import solvers
    from lifedet.fileio import refuse_overwrite
    from lifedet.formats.appl_policy import ROUNDING, import_policy, model_mismatch, read_policy, values_at_prior
    from lifedet.model import build_model

    refuse_overwrite({"-o": args.output}, {"FILE.policy": args.policy_file, "--mission": args.mission,
                                           "--pomdp": args.pomdp})
    t0 = time.perf_counter()
    if args.pomdp is not None:
        if args.mission is not None or args.lam is not None or args.accumulation_rate is not None:
            raise InputError("--pomdp: cannot be combined with --mission, --lambda or --accumulation-rate")
        from lifedet.formats.pomdp import load_mission as load_pomdp_mission

        mission, pf = load_pomdp_mission(args.pomdp)
    else:
        mission = load_mission_with_overrides(args)
    model = build_model(mission)
    ap = read_policy(args.policy_file)
    if args.pomdp is not None:  # the vectors follow the file's state order
        from lifedet.formats import layout
        from lifedet.formats.appl_policy import from_file_states
        from lifedet.formats.pomdp import classify

        ap = from_file_states(ap, pf.n_states, classify(pf)["hidden"], layout(model).per_volume)
    lam = mission.reward.lam if mission.reward else None
    meta = {"name": args.solver_name, "version": "imported", "lambda": lam, "options": {},
            "iterations": {}, "stop_reason": "imported"}
    policy, info = import_policy(ap, model, mission_toml=mission.text, solver=meta)
    mismatch = model_mismatch(policy, model)
    if mismatch is not None:
        m = mismatch
        b = ", ".join(f"{v:.4g}" for v in m["belief"])
        what = "--pomdp" if args.pomdp is not None else "the mission"
        text = (f"{args.policy_file}: the vectors do not belong to this model: at {m['levels']} volume "
                f"level(s) they claim more than the model's fast informed upper bound (worst: volume "
                f"{m['volume']}, belief ({b}): {m['value']:.6g} > {m['upper_bound']:.6g} by "
                f"{m['excess']:.3g}, beyond APPL's 6-digit rounding), which no policy of this model "
                f"can: they were solved for another model or λ than {what} "
                f"'{mission.name}'" + (f" at λ = {lam:g}" if lam is not None else "")
                + " gives (export and import with the same --mission, --lambda and --accumulation-rate)")
        if args.strict:
            raise InputError(text + "; refused (--strict)")
        print(f"lifedet: warning: {text}", file=sys.stderr)
    info["model_mismatch"] = mismatch
    t_import = time.perf_counter() - t0
    # an upper bound from lifedet's own solver: how far the imported policy can be from optimal
    t1 = time.perf_counter()
    bound = solvers.run(model, "sarsop", precision=BOUND_PRECISION, timeout=BOUND_TIMEOUT)
    t_bound = time.perf_counter() - t1
    lower = values_at_prior(policy, model)
    upper = np.asarray(bound.root_upper, dtype=float)
    gap = upper - lower
    meta.update({
        "options": {"source": str(args.policy_file), "sha256": ap.sha256, **info,
                    "upper_bound": f"lifedet sarsop, root gap {bound.root_gap:.1e} "
                                   f"(precision {BOUND_PRECISION:g}, {bound.stop_reason})"},
        "root_lower": [float(v) for v in lower], "root_upper": [float(v) for v in upper],
        "root_gap": float(gap.max()), "mean_gap": float(gap.mean()), "alpha_count": int(len(policy.alpha)),
        "timing": {"import_s": round(t_import, 6), "bound_s": round(t_bound, 6)},
    })
    policy.save(args.output)
    # APPL writes 6 significant digits: a claim above the bound by less than that rounding is noise
    scale = np.array([np.abs(policy.alpha[policy.start[x]:policy.start[x + 1]]).max()
                      for x in range(model.n_volumes)])
    over = np.flatnonzero(gap < -ROUNDING * np.maximum(scale, 1e-300))
    if len(over):
        x = int(over[np.argmin(gap[over])])
        print(f"lifedet: warning: at {len(over)} volume level(s) the imported vectors claim more than "
              f"lifedet's upper bound (worst: volume {x}, {lower[x]:.6g} > {upper[x]:.6g} by "
              f"{-gap[x]:.2e}, more than 6-digit rounding): there they are not a valid lower bound on this "
              "model (a policy for another model? APPL's .pomdpx parser drops probabilities <= 1e-6; "
              "APPL ignores 'values: cost')", file=sys.stderr)
    summary = {"policy": str(args.output), "source": str(args.policy_file), "sha256": ap.sha256,
               "solver": args.solver_name, "mission": mission.name, "lambda": lam,
               "model_fingerprint": model.fingerprint, **info,
               "start": {"value": float(lower[0]), "lifedet_lower": float(bound.root_lower[0]),
                         "lifedet_upper": float(upper[0])},
               "root_gap": float(gap.max())}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"imported {info['vectors_read']} vectors ({info['form']} form, {info['sparse_vectors']} "
              f"sparse) -> {info['rows_kept']} rows over {model.n_volumes} volume level(s); value at the "
              f"start {lower[0]:.8g} (lifedet's bounds [{bound.root_lower[0]:.8g}, {upper[0]:.8g}]); "
              f"largest gap to lifedet's upper bound over the roots {gap.max():.3e} -> {args.output}")
    return ExitCode.OK
