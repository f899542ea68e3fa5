"""`lifedet study robustness POLICY [SPECS]`: the fixed policy over many perturbed models.

Draws N models from the mission's `[uncertainty]` table (seeded: draw i depends only on the
seed and i), verifies and simulates the fixed policy on each (and re-solves with --resolve),
and writes one row per draw as it arrives, a summary and figures to --out. Runs on the local
cores (--jobs) or a Dask cluster (--scheduler). Exit 0 when the study is complete (a study
measures; `lifedet verify` is the gate), 2 on unusable input, 130 when interrupted (the rows
so far are kept; --resume completes the study).

Every row carries a digest of its content and of the study's identity: on --resume (and in
`lifedet report --study`) a row that fails it — edited by hand, cut short, from another study —
is left out with a warning and computed again. --draws is at most 10,000 (MAX_DRAWS).
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
import warnings
from collections.abc import Iterator

from lifedet.cli import common as C
from lifedet.cli.common import flagged, nonnegative_int, positive_float, positive_int
from lifedet.errors import ExitCode, InputError

NAME = "study"
ORDER = 55
WHICH = ("robustness",)


def register(sub) -> None:
    p = sub.add_parser(
        NAME, help="robustness of a fixed policy to expert uncertainty (many perturbed models)",
        description=__doc__.split("\n\n")[1])
    p.add_argument("which", choices=WHICH)
    C.input_arg(p, "policy", metavar="POLICY.npz", help="policy file from `lifedet solve`")
    C.input_arg(p, "specs", metavar="SPECS", nargs="?", default=None,
                   help="folder of property spec files or one file (default: the shipped set)")
    p.add_argument("--draws", type=positive_int, default=None, metavar="N",
                   help="perturbed models to draw, at most 10000 (required unless --resume)")
    p.add_argument("--seed", type=nonnegative_int, default=0, metavar="S",
                   help="seed of the draws and of every rollout (default 0)")
    p.add_argument("--resolve", action="store_true",
                   help="also re-solve SARSOP on each draw (the price of not knowing the model)")
    C.tag(p.add_argument("--out", metavar="DIR", default=os.path.join("reports", "study"),
                         help="output folder (default reports/study)"), C.OUTPUT_DIR)
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=positive_int, default=None, metavar="J",
                       help="local worker processes (default: every core)")
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run on a Dask distributed scheduler, e.g. tcp://127.0.0.1:8786, with "
                            "workers started as `dask worker ADDRESS --nthreads 1` (needs pip "
                            "install 'lifedet[cluster]')")
    p.add_argument("--resume", action="store_true",
                   help="complete the study in --out without recomputing its finished draws")
    C.tag(p.add_argument("--mission", metavar="FILE", default=None,
                         help="mission (and its [uncertainty] table) instead of the one embedded in "
                              "the policy; the model fingerprint is checked"), C.MISSION_INPUT)
    p.add_argument("--allow-mismatch", action="store_true",
                   help="with --mission: proceed although the fingerprint differs")
    p.add_argument("--episodes", type=positive_int, default=10_000, metavar="N",
                   help="rollout episodes per draw (default 10000)")
    p.add_argument("--steps", type=positive_int, default=200, metavar="T",
                   help="steps per episode (default 200)")
    p.add_argument("--precision", type=positive_float, default=1e-6, metavar="P",
                   help="--resolve: SARSOP root-gap target (default 1e-6)")
    p.add_argument("--no-verify", action="store_true", help="simulate only (no verification)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


@contextlib.contextmanager
def _row_warnings() -> Iterator[None]:
    """Rows left out of a study (`StudyRowWarning`) as `lifedet: warning: ...` lines."""
    from lifedet.experiments.study import StudyRowWarning

    with warnings.catch_warnings():
        warnings.simplefilter("always", StudyRowWarning)
        shown = warnings.showwarning

        def show(message, category, *rest, **kw):
            if issubclass(category, StudyRowWarning):
                print(f"lifedet: warning: {message}", file=sys.stderr)
            else:
                shown(message, category, *rest, **kw)

        warnings.showwarning = show
        yield


def derived_paths(args: argparse.Namespace) -> tuple[dict, dict]:
    """The files a study writes inside --out (each must not be an input either)."""
    from lifedet.experiments import study as ST

    return {f"--out ({name})": os.path.join(args.out, name) for name in ST.FILES}, {}


def run(args: argparse.Namespace) -> int:
    with _row_warnings():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from lifedet.experiments import study as ST
    from lifedet.policy import open_policy

    if not os.path.isfile(args.policy):
        raise InputError(f"{args.policy}: file not found (expected a policy .npz from `lifedet solve`)")
    if args.draws is not None:
        ST.check_draws(args.draws, "--draws")
    draws = args.draws
    if draws is None:
        man = flagged("--out", ST.StudyFolder(args.out).manifest) if args.resume else None
        if man is None:
            raise InputError("--draws: required (unless --resume finds a study in --out)")
        draws = int(man["draws"])
    if args.allow_mismatch and args.mission is None:
        raise InputError("--allow-mismatch: only applies with --mission")
    if args.scheduler is not None:
        from lifedet.experiments.backends import check_scheduler

        flagged("--scheduler", check_scheduler, args.scheduler)
    case = open_policy(args.policy, args.mission, args.allow_mismatch)
    policy, mission, model = case.policy, case.mission, case.model
    verifier = None
    if not args.no_verify:
        from verify.study import draw_verifier

        verifier = draw_verifier(args.specs)
    elif args.specs is not None:
        raise InputError("SPECS: not used with --no-verify")
    cfg = ST.StudyConfig(draws=draws, seed=args.seed, episodes=args.episodes, steps=args.steps,
                         resolve=args.resolve, precision=args.precision)
    # the mission's source already names the file (the policy's embedded mission_toml or FILE)
    inp = ST.inputs(policy, mission, model.likelihoods, verifier, cfg)
    jobs = (os.cpu_count() or 1) if args.jobs is None else args.jobs
    t0 = time.perf_counter()
    try:
        res = ST.run(inp, args.policy, args.out, jobs=jobs, scheduler=args.scheduler,
                     resume=args.resume, quiet=args.quiet)
    except KeyboardInterrupt:
        folder = ST.StudyFolder(args.out)
        man = folder.manifest()
        kept = 0 if man is None else len(folder.rows(man))
        print(f"lifedet: interrupted: {kept} of {draws} draws kept in {args.out}; the same command "
              "with --resume completes the study", file=sys.stderr)
        return ExitCode.INTERRUPTED
    print(ST.format_summary(res.summary))
    print(f"wrote {args.out} ({res.computed} draws computed, {res.resumed} resumed, "
          f"{time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return ExitCode.OK
