"""`lifedet check-executor DIR POLICY`: prove a generated C executor equal to the verified policy.

First regenerates the module from POLICY and requires DIR's two files to be identical to what
the generator writes (tables and code; CRLF line ends read as LF); only then compiles that text
in a private folder with the system C compiler (`cc -std=c99 -O2 -Wall -Wextra -Werror
-pedantic`, no libm), under time and memory limits, and compares its action lookup with the
exact regions over every double (every breakpoint and its neighbours, both ends of every region,
every cell boundary of the verifier's abstraction) and its belief update with lifedet's, bit for
bit, on every outcome at every volume. Proved: tables and code equal to the verified policy and
their compiled behaviour equal to it; assumed: the compiler (see verify.executor).
Exit codes: 0 equal, 1 a difference (the first differing line of an edited file; or the volume,
belief, expected and actual action or update), 2 unusable input (no module in DIR, a module file
that is not a regular file in DIR, an #include of anything but its own header and the standard
headers it needs, bad policy, no C compiler), 3 internal error.
"""
from __future__ import annotations

import argparse
import sys

from lifedet.cli import common as C
from lifedet.cli.common import npz_path

NAME = "check-executor"
ORDER = 76


def register(sub) -> None:
    p = sub.add_parser(NAME, help="prove a generated C executor equal to the verified regions and update",
                       description=__doc__.split("\n\n")[0])
    C.input_arg(p, "directory", metavar="DIR", help="folder written by `lifedet export-executor`")
    C.input_arg(p, "policy", metavar="POLICY", type=npz_path, help="the policy.npz it was generated from")
    C.tag(p.add_argument("--mission", metavar="FILE", default=None,
                         help="rebuild the model from this mission instead of the one embedded in the policy"),
          C.MISSION_INPUT)
    C.input_arg(p, "--specs", metavar="SPECS", default=None,
                   help="spec folder or file whose belief thresholds cut the abstraction's cells, as "
                        "`lifedet verify POLICY SPECS` does (default: the shipped pre-launch set)")
    p.add_argument("--cc", default="cc", help="the C compiler (default: cc)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lifedet import jsonsafe
    from lifedet.errors import ExitCode
    from lifedet.policy import open_policy
    from verify import properties as P
    from verify.executor import check_executor
    from verify.specs import load_specs

    thresholds = P.thresholds_of(load_specs(args.specs))
    res = check_executor(args.directory, open_policy(args.policy, args.mission), thresholds=thresholds, cc=args.cc)
    if args.json:
        print(jsonsafe.dumps(res.as_dict(), indent=1))
        print(res.render(), file=sys.stderr)
    else:
        print(res.render())
    return ExitCode.OK if res.ok else ExitCode.VIOLATION
