"""`lifedet export-executor POLICY -o DIR`: the policy's onboard executor as a C99 module.

Writes DIR/PREFIXexecutor.h and DIR/PREFIXexecutor.c (atomically): the action regions with
exact thresholds in log-odds, the belief update's log-likelihood-ratio tables, the mission's
zero-likelihood rule, and the policy's provenance. Check it with `lifedet check-executor`.
Exit codes: 0 written, 2 unusable input (bad policy, mission or prefix; fingerprint mismatch;
an output folder that cannot be written — a file, read-only, under a file — or an output file
that is an input), 3 internal error.
"""
from __future__ import annotations

import argparse

from lifedet.cli import common as C
from lifedet.cli.common import npz_path

NAME = "export-executor"
ORDER = 75


def register(sub) -> None:
    p = sub.add_parser(NAME, help="generate the policy's onboard executor as a C99 module (.h + .c)",
                       description=__doc__.split("\n\n")[0])
    C.input_arg(p, "policy", metavar="POLICY", type=npz_path, help="policy.npz written by `lifedet solve`")
    C.tag(p.add_argument("--mission", metavar="FILE", default=None,
                         help="rebuild the model from this mission instead of the one embedded in the policy"),
          C.MISSION_INPUT)
    C.tag(p.add_argument("-o", "--out", metavar="DIR", required=True, help="folder to write the module into"), C.OUTPUT_DIR)
    p.add_argument("--prefix", default="lifedet_",
                   help="prefix of the file names and of every C identifier (default: lifedet_)")
    p.set_defaults(func=run)


def derived_paths(args: argparse.Namespace) -> tuple[dict, dict]:
    """The two files the module is written to: DIR/<prefix>executor.h and .c."""
    import os

    return {f"-o/--out ({args.prefix}executor.{ext})": os.path.join(args.out, f"{args.prefix}executor.{ext}")
            for ext in ("h", "c")}, {}


def run(args: argparse.Namespace) -> int:
    from lifedet.errors import ExitCode
    from lifedet.executor import check_prefix, export_executor
    from lifedet.policy import open_policy

    check_prefix(args.prefix)
    files = export_executor(open_policy(args.policy, args.mission), args.out, prefix=args.prefix)
    print(f"wrote {files.header} and {files.source} (sha256 {files.sha256}); check with: "
          f"lifedet check-executor {files.directory} {args.policy}")
    return ExitCode.OK
