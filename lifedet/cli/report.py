"""`lifedet report POLICY [SPECS]`: the pre-launch validation report, one self-contained HTML
page (verification, tool self-check, optionally simulation and a baseline comparison).

Exit codes as `lifedet verify` (0 pass, 1 a blocking violation, 2 unusable input), and 3 when
the tool's own check on seeded defects failed (the tool, not the policy, is then at fault).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from lifedet.cli.common import MISSION_INPUT, input_arg, output_arg, tag

NAME = "report"
ORDER = 65


def register(sub) -> None:
    p = sub.add_parser(NAME, help="write the pre-launch validation report (one HTML page)",
                       description=__doc__.split("\n\n")[0])
    input_arg(p, "policy", metavar="POLICY", help="policy.npz to report on")
    input_arg(p, "specs", metavar="SPECS", nargs="?", default=None,
                   help="folder of property spec files or one file (default: the shipped set)")
    output_arg(p, "-o", "--output", metavar="FILE", default=None,
                   help="the HTML file (default reports/<policy stem>.html; the folder is created)")
    p.add_argument("--simulate", action="store_true",
                   help="also roll out the policy and the mission's ConOps (10,000 × 200, seed 0)")
    input_arg(p, "--simulation", metavar="FILE.json", default=None,
                   help="show a saved `lifedet simulate --json` result instead of simulating")
    input_arg(p, "--baseline", metavar="OLD.npz", default=None,
                   help="compare with the previously signed policy: changed verdicts, mission keys, "
                        "where the actions differ")
    tag(p.add_argument("--mission", metavar="FILE", default=None,
                       help="rebuild the model from this mission instead of the one embedded in the policy"),
        MISSION_INPUT)
    p.add_argument("--allow-mismatch", action="store_true",
                   help="proceed although the model's fingerprint differs from the policy's")
    p.add_argument("--strict", action="store_true", help="inconclusive verdicts block (exit 1)")
    input_arg(p, "--executor", metavar="DIR", default=None,
                   help="add the section 'Onboard executor': the generated C module in DIR "
                        "(`lifedet export-executor`), compiled and checked equal to the regions")
    input_arg(p, "--study", metavar="DIR", default=None,
                   help="add the section 'Robustness to expert uncertainty' from a "
                        "`lifedet study robustness --out DIR` folder")
    p.add_argument("--second-opinion", choices=("storm",), default=None,
                   help="storm: Storm re-computes every proved interval on the same abstraction, "
                        "shown in the tool-confidence section (a disagreement: TOOL CHECK FAILED, "
                        "exit 3; needs pip install 'lifedet[storm]')")
    p.add_argument("--no-selfcheck", action="store_true",
                   help="skip the tool-confidence check on seeded defects (the page says so)")
    p.set_defaults(func=run)


def default_output(policy: str) -> Path:
    return Path("reports") / f"{Path(policy).stem}.html"


def derived_paths(args: argparse.Namespace) -> tuple[dict, dict]:
    """The default output (reports/<policy stem>.html) and the shipped spec set when not given."""
    outs = {} if args.output else {"-o/--output (default)": str(default_output(args.policy))}
    if args.specs is not None:
        return outs, {}
    from verify.specs import default_specs_dir

    return outs, {"SPECS (the shipped set)": str(default_specs_dir())}


def load_simulation(path: str) -> dict:
    """A saved `lifedet simulate --json` as the report's simulation section."""
    from lifedet.errors import InputError
    from lifedet.fileio import read_input_json

    try:  # a regular file of at most 16 MiB (not /dev/zero, a FIFO or a directory)
        data = read_input_json(path, "`lifedet simulate --json` file")
    except InputError as e:
        raise InputError(f"--simulation {e}") from None
    if not isinstance(data, dict) or "fnr" not in data or "fpr" not in data:
        raise InputError(f"--simulation {path}: expected the JSON of `lifedet simulate --json`")
    label = data.get("policy") or data.get("controller", "simulated controller")
    return {"settings": {k: data.get(k) for k in ("episodes", "steps", "seed", "truth")},
            "policy_label": str(label), "policy": data}


def run(args: argparse.Namespace) -> int:
    from lifedet.errors import InputError
    from lifedet.fileio import write_text
    from lifedet.memory import return_large_frees
    from verify import html as H
    from verify.run import BaselineError, report_policy

    return_large_frees()  # the verifier's arrays go back to the system when dropped
    if not os.path.lexists(args.policy):  # anything else (a FIFO, a folder): the reader says what
        raise InputError(f"{args.policy}: file not found (expected a policy .npz)")
    if args.simulate and args.simulation:
        raise InputError("--simulate and --simulation: give one of them")
    if args.second_opinion == "storm":
        from verify.storm import StormMissing, load_stormpy

        try:
            load_stormpy()
        except StormMissing as e:
            raise InputError(f"--second-opinion storm: {e}") from None
    sim = load_simulation(args.simulation) if args.simulation else None
    out = Path(args.output) if args.output else default_output(args.policy)
    from lifedet.cli.common import flagged
    from lifedet.policy import open_policy
    from verify.specs import open_specs

    specs = open_specs(args.specs)
    case = open_policy(args.policy, args.mission, args.allow_mismatch)
    baseline = None
    if args.baseline:
        try:
            baseline = open_policy(args.baseline)
        except InputError as e:  # the baseline's file or model: name its flag
            raise InputError(f"--baseline {args.baseline}: {e}") from None
    executor = None
    if args.executor:
        from verify.executor import check_executor

        executor = check_executor(args.executor, case).report_rows()
    study = None
    if args.study:
        from lifedet.experiments.study import report_section

        study = flagged("--study", report_section, args.study, case.policy)
    from lifedet.progress import property_progress

    try:
        inp, html = report_policy(case, specs, strict=args.strict, simulate=args.simulate, simulation=sim,
                                  baseline=baseline, command=H.command_line(),
                                  selfcheck=not args.no_selfcheck, executor=executor, study=study,
                                  second_opinion=args.second_opinion,
                                  progress=property_progress(len(specs.properties)))
    except BaselineError as e:  # the baseline is at fault, not the spec file its message names
        raise InputError(f"--baseline {args.baseline}: {e}") from None
    write_text(out, html)
    b = H.banner(inp)
    print(f"{b['word']}: {out} (exit {b['exit_code']})", file=sys.stderr)
    return b["exit_code"]
