"""`lifedet experiment`: the paper's figures and tables, reproducible with one command.

Solves and rollouts run on the same backends as a robustness study (a local pool of spawned
workers, restarted after a worker died, or a Dask cluster); Ctrl-C stops the workers and exits
130, keeping every finished job in DIR/.cache for the next run."""
from __future__ import annotations

import argparse
import os
import sys
import time

from lifedet.cli import common as C
from lifedet.cli.common import flagged, positive_float, positive_int
from lifedet.cli.simulate import add_rollout_size
from lifedet.errors import ExitCode

NAME = "experiment"
ORDER = 50


def register(sub) -> None:
    from lifedet import experiments as E

    p = sub.add_parser(
        NAME, help="reproduce the paper's Pareto figure, action maps and off-nominal table",
        description="λ sweep and ConOps grid (Pareto figure, action maps, alpha vectors) and the "
                    "off-nominal accumulation table, for the consistent default model and for "
                    "the authors' model with the authors' test network. Results are cached in "
                    "DIR/.cache, so a rerun computes only what changed.")
    p.add_argument("which", choices=E.WHICH)
    C.tag(p.add_argument("--out", metavar="DIR", default=os.path.join("reports", "experiments"),
                   help="output folder (default reports/experiments)"), C.OUTPUT_DIR)
    add_rollout_size(p)
    p.add_argument("--precision", type=positive_float, default=None, metavar="P",
                   help="SARSOP root-gap target (default: the solver default)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=positive_int, default=None, metavar="J",
                       help="worker processes (default: every core)")
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run on a Dask distributed scheduler, e.g. tcp://127.0.0.1:8786 "
                            "(needs pip install 'lifedet[cluster]')")
    C.input_arg(p, "--rules-from", metavar="SPECS", default=None,
                help="also solve the λ sweep inside the flight rules this spec set states (as "
                     "`solve --rules-from`): a second SARSOP front in the Pareto and throughput "
                     "figures, beside the unconstrained one and the ConOps")
    p.add_argument("--rules-precision", type=positive_float, default=None, metavar="P",
                   help="root-gap target of the solves inside the rules (default: the ruled default)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


FILES = ("runs.csv", "results.json", "index.html")  # beside the figures (named per pairing)


def derived_paths(args: argparse.Namespace) -> tuple[dict, dict]:
    """The files the experiment writes in --out (an input among them is refused before the run)."""
    return {f"--out ({f})": os.path.join(args.out, f) for f in FILES}, {}


def run(args: argparse.Namespace) -> int:
    from lifedet import experiments as E
    from lifedet.errors import InputError

    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise InputError(f"--out {args.out}: exists and is not a folder")
    jobs = (os.cpu_count() or 1) if args.jobs is None else args.jobs
    if args.scheduler is not None:
        from lifedet.experiments.backends import check_scheduler

        flagged("--scheduler", check_scheduler, args.scheduler)
    extra: dict = {}
    if args.precision is not None:
        extra["precision"] = args.precision
    if args.rules_precision is not None:
        extra["rules_precision"] = args.rules_precision
    if args.rules_from is not None:
        extra["rules"] = rules_table(args.rules_from)
    cfg = E.Config(episodes=args.episodes, steps=args.steps, seed=args.seed, **extra)
    t0 = time.perf_counter()
    try:
        result = E.run(args.which, cfg, args.out, jobs=jobs, quiet=args.quiet, scheduler=args.scheduler)
    except KeyboardInterrupt:  # the workers are stopped; what finished is in the cache
        print(f"lifedet: interrupted: the finished solves and rollouts are kept in "
              f"{os.path.join(args.out, '.cache')}; the same command continues from them",
              file=sys.stderr)
        return ExitCode.INTERRUPTED
    print(E.format_summary(result))
    print(f"wrote {os.path.join(args.out, 'index.html')} ({result.computed} computed, "
          f"{result.cached} cached, {time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return ExitCode.OK


def rules_table(specs_path: str) -> dict:
    """The [rules] table `--rules-from SPECS` derives, for the default mission's declarations
    (every shipped pairing plans with the same actions and classes; a pairing whose mission
    cannot take the table is refused when its model is built)."""
    from lifedet import mission as M
    from verify.specs import mission_rules, open_specs

    specs = flagged("--rules-from", open_specs, specs_path)
    mission = M.load()
    d = mission_rules(specs, mission)
    return dict(d.table)
