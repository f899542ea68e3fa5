"""`lifedet export`: the mission's model as a file other POMDP solvers read (APPL's `pomdpsol`,
SARSOP.jl, pomdp-py): APPL's `.pomdpx` (a MOMDP: volume fully observable, life hidden) or
Cassandra's flat `.pomdp`. See docs/interop.md."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lifedet import jsonsafe
from lifedet.cli.common import add_mission, add_overrides, load_mission_with_overrides, output_arg
from lifedet.errors import ExitCode, InputError

NAME = "export"
ORDER = 45
FORMATS = ("pomdp", "pomdpx")


def register(sub) -> None:
    p = sub.add_parser(NAME, help="write the model for other POMDP solvers (.pomdpx MOMDP, flat .pomdp)",
                       description=__doc__)
    add_mission(p)
    add_overrides(p)
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="pomdpx: APPL's XML, volume fully observable (MOMDP); pomdp: Cassandra's "
                        "flat text format (default: from the output file's extension)")
    p.add_argument("--initial", choices=("start", "uniform"), default="start",
                   help="initial belief: start = volume 0 at the prior (the operational start, "
                        "default); uniform = every volume level at the prior (one APPL root per volume)")
    output_arg(p, "-o", "--output", required=True, metavar="FILE")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lifedet.formats import APPL_DROP, layout
    from lifedet.model import build_model

    fmt = args.format
    if fmt is None:
        suffix = Path(args.output).suffix.lower().lstrip(".")
        if suffix not in FORMATS:
            raise InputError(f"--format: not given and the output '{args.output}' ends neither in "
                             ".pomdp nor in .pomdpx")
        fmt = suffix
    t0 = time.perf_counter()
    mission = load_mission_with_overrides(args)
    model = build_model(mission)
    t_model = time.perf_counter() - t0
    lam = mission.reward.lam if mission.reward else None
    comment = (f"lifedet {_version()} export of mission '{mission.name}' ({mission.source}); "
               f"lambda {lam}; declarations {model.declaration}; initial belief '{args.initial}'\n"
               f"model fingerprint {model.fingerprint}")
    t1 = time.perf_counter()
    L = layout(model)
    summary: dict = {"output": str(args.output), "format": fmt, "mission": mission.name, "lambda": lam,
                     "model_fingerprint": model.fingerprint, "initial": args.initial,
                     "declaration": model.declaration, "actions": model.n_actions}
    if fmt == "pomdpx":
        from lifedet.formats.pomdpx import write_pomdpx

        st = write_pomdpx(model, args.output, initial=args.initial, description=comment)
        summary.update({"volumes": L.n_volumes, "life_values": L.per_volume,
                        "outcomes": L.n_outcomes + (1 if model.instruments.size else 0),
                        "entries": st.entries, "bytes": st.bytes, "small_count": st.small_count,
                        "small_mass": st.small_mass, "small_row_mass": st.small_row_mass,
                        "small_rewards": st.small_rewards})
        shape = (f"MOMDP: {L.n_volumes} volume levels (observed) x {L.per_volume} life values "
                 f"(hidden), {model.n_actions} actions")
    else:
        from lifedet.formats.pomdp import write_pomdp

        sp_ = write_pomdp(model, args.output, initial=args.initial, comment=comment)
        summary.update({"states": sp_.n_states, "observations": sp_.n_observations,
                        "entries": sp_.entries, "bytes": sp_.bytes})
        shape = (f"flat: {sp_.n_states} states, {model.n_actions} actions, "
                 f"{sp_.n_observations:,} observations")
    wall = time.perf_counter() - t1
    summary.update({"write_s": round(wall, 4), "model_s": round(t_model, 4)})
    if fmt == "pomdpx" and (summary["small_count"] or summary["small_rewards"]):
        print(f"lifedet: warning: {summary['small_count']:,} probabilities <= {APPL_DROP:g} written to "
              f"{args.output} (total {summary['small_mass']:.3e}, at most {summary['small_row_mass']:.3e} "
              "in one distribution)"
              + (f" and {summary['small_rewards']} rewards with |r| <= {APPL_DROP:g}" if summary["small_rewards"] else "")
              + ": APPL's .pomdpx parser drops them without renormalising (it warns that those "
              "rows do not sum to 1); the flat .pomdp keeps them", file=sys.stderr)
    if args.json:
        print(jsonsafe.dumps(summary, indent=2))
    else:
        print(f"wrote {args.output}: {fmt} ({shape}); {summary['entries']:,} entries, "
              f"{summary['bytes'] / 1e6:.2f} MB in {wall:.2f} s (model {t_model:.2f} s)")
    return ExitCode.OK


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("lifedet")
    except PackageNotFoundError:  # pragma: no cover - a source checkout without install
        return "(source)"
