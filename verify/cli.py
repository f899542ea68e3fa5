"""`lifedet verify POLICY [SPECS]`: prove the properties of a policy before launch.

Exit codes: 0 nothing critical or major violated, 1 a critical or major property violated (or,
with --strict, any property inconclusive), 2 unusable input (bad policy or spec file, model
fingerprint mismatch without --allow-mismatch). Heavy imports (numpy, scipy, z3) happen inside
the command so that `lifedet --help` stays fast.
"""
from __future__ import annotations

import argparse
import sys
import time


def register(sub) -> None:
    p = sub.add_parser("verify", help="prove properties of a policy against its model (CI exit codes)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("policy", metavar="POLICY", help="policy.npz written by `lifedet solve`")
    p.add_argument("specs", metavar="SPECS", nargs="?", default=None,
                   help="folder of property spec files (*.toml) or one file "
                        "(default: the shipped Orbilander pre-launch set)")
    p.add_argument("--mission", metavar="FILE", default=None,
                   help="rebuild the model from this mission instead of the one embedded in the policy")
    p.add_argument("--allow-mismatch", action="store_true",
                   help="proceed although the model's fingerprint differs from the policy's")
    p.add_argument("--json", action="store_true", help="print every verdict as JSON on stdout "
                   "(the table then goes to stderr)")
    p.add_argument("--json-out", metavar="FILE", default=None, help="write the JSON report to FILE")
    p.add_argument("--junit", metavar="FILE", default=None, help="write JUnit XML to FILE "
                   "(one testcase per property)")
    p.add_argument("--strict", action="store_true", help="exit 1 on inconclusive verdicts too")
    p.set_defaults(func=cmd_verify)


def cmd_verify(args: argparse.Namespace) -> int:
    from lifedet.fileio import write_text
    from verify import report as R

    rep = verify_policy(args.policy, args.specs, mission_path=args.mission,
                        allow_mismatch=args.allow_mismatch, strict=args.strict)
    text = R.render_table(rep)
    if args.json_out:
        write_text(args.json_out, R.dumps(rep) + "\n")
    if args.junit:
        write_text(args.junit, R.to_junit(rep))
    if args.json:
        print(R.dumps(rep))
        print(text, file=sys.stderr)
    else:
        print(text)
    return rep.exit_code


def verify_policy(policy_path, specs=None, *, mission_path=None, allow_mismatch=False,
                  strict=False):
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
