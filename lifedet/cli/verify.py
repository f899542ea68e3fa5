"""`lifedet verify POLICY [SPECS]`: prove the properties of a policy before launch.

Exit codes: 0 nothing critical or major violated, 1 a critical or major property violated (or,
with --strict, any property inconclusive), 2 unusable input (bad policy or spec file, model
fingerprint mismatch without --allow-mismatch, --second-opinion storm without stormpy), 3 an
internal error (or, with --html, the tool's self-check on seeded defects failed; or, with
--second-opinion storm, Storm contradicts a proved interval).
"""
from __future__ import annotations

import argparse
import sys

from lifedet.cli.common import MISSION_INPUT, input_arg, output_arg, tag

NAME = "verify"
ORDER = 60


def register(sub) -> None:
    p = sub.add_parser(NAME, help="prove properties of a policy against its model (CI exit codes)",
                       description=__doc__.split("\n\n")[0])
    input_arg(p, "policy", metavar="POLICY", help="policy.npz written by `lifedet solve`")
    input_arg(p, "specs", metavar="SPECS", nargs="?", default=None,
                   help="folder of property spec files (*.toml) or one file "
                        "(default: the shipped Orbilander pre-launch set)")
    tag(p.add_argument("--mission", metavar="FILE", default=None,
                       help="rebuild the model from this mission instead of the one embedded in the policy"),
        MISSION_INPUT)
    p.add_argument("--allow-mismatch", action="store_true",
                   help="proceed although the model's fingerprint differs from the policy's")
    p.add_argument("--json", action="store_true", help="print every verdict as JSON on stdout "
                   "(the table then goes to stderr)")
    output_arg(p, "--json-out", metavar="FILE", default=None, help="write the JSON report to FILE")
    output_arg(p, "--junit", metavar="FILE", default=None, help="write JUnit XML to FILE "
                   "(one testcase per property)")
    p.add_argument("--strict", action="store_true", help="exit 1 on inconclusive verdicts too")
    p.add_argument("--second-opinion", choices=["storm"], default=None,
                   help="re-compute every proved interval with the model checker Storm on the same "
                        "abstraction (needs the extra: pip install 'lifedet[storm]'); exit 3 if it disagrees")
    output_arg(p, "--html", metavar="FILE", default=None,
                   help="also write the validation report of this run (with the tool self-check; "
                        "exit 3 if that check fails)")
    p.set_defaults(func=run)


def derived_paths(args: argparse.Namespace) -> tuple[dict, dict]:
    """The shipped spec set is an input too when SPECS is not given."""
    if args.specs is not None:
        return {}, {}
    from verify.specs import default_specs_dir

    return {}, {"SPECS (the shipped set)": str(default_specs_dir())}


def run(args: argparse.Namespace) -> int:
    from lifedet.errors import ExitCode, InputError
    from lifedet.fileio import write_text
    from lifedet.memory import return_large_frees
    from verify import report as R
    from verify.run import verify_policy

    return_large_frees()  # the verifier's arrays go back to the system when dropped
    if args.second_opinion == "storm":
        from verify.storm import StormMissing, load_stormpy

        try:
            load_stormpy()
        except StormMissing as e:
            raise InputError(f"--second-opinion storm: {e}") from None

    from lifedet.policy import open_policy
    from verify.specs import open_specs

    specs = open_specs(args.specs)
    case = open_policy(args.policy, args.mission, args.allow_mismatch)
    from lifedet.progress import property_progress

    rep = verify_policy(case, specs, strict=args.strict, second_opinion=args.second_opinion,
                        progress=property_progress(len(specs.properties)))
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
    code = rep.exit_code
    if args.html:
        from verify import html as H
        from verify.run import report_policy

        inp, page = report_policy(case, specs, strict=args.strict, command=H.command_line(), verified=rep)
        write_text(args.html, page)
        print(f"report: {args.html} ({H.banner(inp)['word']})", file=sys.stderr)
        code = H.exit_code(inp)
    opinion = rep.meta.get("second_opinion")
    if opinion is not None and not opinion["agree"]:
        print("lifedet: internal error: second opinion disagrees: Storm contradicts the proved "
              f"interval of {', '.join(opinion['disagreements'])} (details in the JSON: second_opinion.rows)",
              file=sys.stderr)
        return ExitCode.INTERNAL
    return code
