"""`lifedet solve`: compute an offline policy and write it as `policy.npz`.

Ctrl-C stops the solver between iterations: the best policy so far is written, its solver
metadata says `stop_reason: "interrupted"`, stderr says so and the command exits 130 (a second
Ctrl-C aborts at once, writing nothing)."""
from __future__ import annotations

import argparse
import sys
import time

from lifedet import jsonsafe
from lifedet.cli.common import (
    add_mission,
    add_overrides,
    input_arg,
    load_mission_with_overrides,
    nonnegative_int,
    npz_path,
    output_arg,
    positive_float,
)
from lifedet.errors import ExitCode, InputError

NAME = "solve"
ORDER = 20


def register(sub) -> None:
    from lifedet import solvers

    p = sub.add_parser(NAME, help="compute an offline policy (SARSOP or the grid reference)")
    add_mission(p)
    add_overrides(p)
    input_arg(p, "--pomdp", metavar="FILE", default=None,
                   help="solve this Cassandra .pomdp file instead of a mission (two hidden states, "
                        "optionally absorbing ones; the policy embeds it as a tabular mission); "
                        "excludes --mission, --lambda and --accumulation-rate")
    p.add_argument("--solver", choices=tuple(solvers.SOLVERS), default=solvers.DEFAULT_SOLVER,
                   help="; ".join(f"{k}: {v}" for k, v in solvers.SOLVERS.items()))
    p.add_argument("--precision", type=positive_float, default=None,
                   help="stop when the root gap (max over volumes at the prior) is below this "
                        f"(default {solvers.DEFAULT_PRECISION:g}; inside flight rules "
                        f"{solvers.RULED_PRECISION:g})")
    p.add_argument("--timeout", type=positive_float, default=solvers.DEFAULT_TIMEOUT,
                   help=f"wall-clock limit in seconds (default {solvers.DEFAULT_TIMEOUT:g})")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="seed for the solver's tie-breaking")
    input_arg(p, "--rules-from", metavar="SPECS", default=None,
              help="plan inside the flight rules the spec folder or file states (declaration_confidence "
                   "-> a minimum posterior per declaration, evidence_before_declaration -> outcomes "
                   "before a declaration), written into the policy's mission as its [rules] table; "
                   "the properties that cannot be rules are listed (the verifier checks them)")
    input_arg(p, "--specs", metavar="SPECS", default=None,
              help="search λ for a policy that passes these specs: every candidate solved (inside "
                   "the rules, if any) and verified; writes the passing candidate nearest the "
                   "mission's λ, or the closest one and exit 1 when none passes")
    p.add_argument("--strict", action="store_true",
                   help="with --specs: an INCONCLUSIVE verdict fails a candidate too")
    output_arg(p, "-o", "--output", required=True, type=npz_path, metavar="POLICY.npz")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress table on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lifedet import solvers
    from lifedet.model import build_model
    from lifedet.progress import SolveTable
    from lifedet.vocab import StopReason

    t0 = time.perf_counter()
    if getattr(args, "pomdp", None) is not None:
        if args.mission is not None or args.lam is not None or args.accumulation_rate is not None:
            raise InputError("--pomdp: cannot be combined with --mission, --lambda or --accumulation-rate")
        from lifedet.formats.pomdp import load_mission as load_pomdp_mission

        mission, _ = load_pomdp_mission(args.pomdp)  # an equivalent tabular mission
    else:
        mission = load_mission_with_overrides(args)
    if args.rules_from is not None:
        mission = rules_from(args.rules_from, mission, quiet=args.quiet)
    if args.specs is not None:
        return search_specs(args, mission)
    model = build_model(mission)
    t_model = time.perf_counter() - t0
    if model.space.has_count and not args.quiet:
        sp = model.space
        print(f"rules: min_outcomes_before_declaration = {mission.rules.min_outcomes} adds the outcome counter "
              f"to the observed state: {model.n_volumes} states ({model.n_volumes // sp.n_count} × "
              f"{sp.n_count} counter levels)", file=sys.stderr)
    table = SolveTable(quiet=args.quiet)
    sol = solvers.run(model, args.solver, precision=args.precision, timeout=args.timeout,
                      seed=args.seed, progress=table)
    lam = mission.reward.lam if mission.reward else None
    policy = sol.to_policy(model, mission)
    policy.save(args.output)
    summary = {
        "policy": str(args.output), "solver": sol.solver, "mission": mission.name,
        "lambda": lam, "model_fingerprint": model.fingerprint, "stop_reason": sol.stop_reason,
        "root_gap": sol.root_gap, "mean_gap": sol.mean_gap,
        "start": {"lower": float(sol.root_lower[sol.start]), "upper": float(sol.root_upper[sol.start])},
        "root_lower": sol.root_lower.tolist(), "root_upper": sol.root_upper.tolist(),
        "alpha_count": int(len(sol.alpha)), "iterations": sol.iterations,
        "wall_s": round(sol.wall_s, 4), "model_s": round(t_model, 4),
    }
    if args.json:
        print(jsonsafe.dumps(summary, indent=2))
    else:
        print(f"{sol.solver}: {sol.stop_reason} after {sol.wall_s:.2f} s "
              f"(model {t_model:.2f} s); root gap {sol.root_gap:.3e} (mean {sol.mean_gap:.3e}); "
              f"value at the start in [{sol.root_lower[sol.start]:.8f}, {sol.root_upper[sol.start]:.8f}]; "
              f"{len(sol.alpha)} alpha vectors -> {args.output}")
    if sol.stop_reason == StopReason.INTERRUPTED:  # Ctrl-C: the bounds are valid, the policy unconverged
        print(f"lifedet: interrupted: wrote the best policy so far to {args.output}, marked "
              f"stop_reason \"interrupted\" (root gap {sol.root_gap:.3e}, asked for "
              f"{sol.options['precision']:g}); `lifedet inspect`, `verify` and `report` show it as interrupted",
              file=sys.stderr)
        return ExitCode.INTERRUPTED
    return ExitCode.OK


def rules_from(specs_path: str, mission, quiet: bool = False):
    """The mission with the [rules] table `--rules-from SPECS` derives (`verify.specs.
    mission_rules`), and a note on stderr of what became a rule and what is only checked."""
    from lifedet.cli.common import flagged
    from lifedet.rules import from_dict
    from verify.specs import mission_rules, open_specs

    specs = flagged("--rules-from", open_specs, specs_path)
    d = mission_rules(specs, mission)
    rules = from_dict(d.table)
    out = mission.with_rules(rules, origin=f"derived by `lifedet solve --rules-from {specs_path}`")
    if not quiet:
        print(f"rules from {specs_path}: " + ("; ".join(rules.describe()) or "none"), file=sys.stderr)
        if d.not_enforced:
            print("not rules (the verifier checks them): " + "; ".join(f"{i} ({why})" for i, why in d.not_enforced),
                  file=sys.stderr)
    return out


def search_specs(args: argparse.Namespace, mission) -> int:
    """`--specs`: the λ search of `lifedet.cli.specsearch`; writes the chosen candidate's policy."""
    from lifedet.cli import specsearch
    from lifedet.cli.common import flagged
    from verify.specs import open_specs

    if mission.reward is None:
        raise InputError("--specs: searches the reward weight λ; this mission has no [reward] (a tabular model)")
    specs = flagged("--specs", open_specs, args.specs)
    if not args.quiet:
        print(f"searching λ from {mission.reward.lam:g} for a policy that passes {len(specs.properties)} "
              f"properties of {args.specs} (each candidate solved and verified)", file=sys.stderr, flush=True)
    evaluate = specsearch.evaluator(mission, specs, solver=args.solver, precision=args.precision,
                                    timeout=args.timeout, seed=args.seed, strict=args.strict)
    try:
        res = specsearch.search(evaluate, mission.reward.lam, stream=None if args.quiet else sys.stderr)
    except specsearch.Interrupted as e:  # Ctrl-C: keep what the search has, say which it is
        if e.best is not None:
            e.best.case.policy.save(args.output)
            what = (f"the best verified candidate so far, λ = {e.best.lam:g} "
                    f"({'passes' if e.best.passes else 'fails: ' + ', '.join(e.best.blocking)})")
        else:
            e.policy.save(args.output)
            what = f"the interrupted solve of λ = {e.lam:g}, marked stop_reason \"interrupted\" (not verified)"
        print(f"lifedet: interrupted while solving λ = {e.lam:g}: wrote {what} to {args.output}", file=sys.stderr)
        return ExitCode.INTERRUPTED
    best = res.best
    best.case.policy.save(args.output)
    sol = best.solution
    summary = {
        "policy": str(args.output), "solver": sol.solver, "mission": mission.name, "specs": str(args.specs),
        "found": res.found, "lambda": best.lam, "mission_lambda": mission.reward.lam, "why": res.why,
        "blocking": list(best.blocking), "candidates": [c.row() for c in res.tried],
        "model_fingerprint": best.case.model.fingerprint, "stop_reason": sol.stop_reason,
        "root_gap": sol.root_gap, "start": {"lower": float(sol.root_lower[sol.start]), "upper": float(sol.root_upper[sol.start])},
        "alpha_count": int(len(sol.alpha)),
    }
    if args.json:
        print(jsonsafe.dumps(summary, indent=2))
    else:
        head = (f"λ = {best.lam:g} passes every property" if res.found else
                f"no candidate passes; the closest, λ = {best.lam:g}, fails {', '.join(best.blocking) or 'under --strict'}")
        print(f"{head} ({len(res.tried)} candidate{'s' if len(res.tried) != 1 else ''}; {res.why}); value at the start in "
              f"[{sol.root_lower[sol.start]:.8f}, {sol.root_upper[sol.start]:.8f}]; {len(sol.alpha)} alpha vectors -> {args.output}")
        for r in best.report.rows:
            if r.blocking:
                print(f"  {r.prop.id}: {r.verdict.reason}")
    return ExitCode.OK if res.found else ExitCode.VIOLATION
