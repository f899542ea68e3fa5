"""`lifedet simulate` and `lifedet experiment`: argument parsing and output only.

Heavy imports (numpy, scipy, pgmpy, matplotlib) stay inside the command functions so that
`lifedet --help` stays fast. Unusable input raises `InputError` (exit 2) naming the file or flag.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from lifedet.errors import InputError


def register(sub) -> None:
    """Add the `simulate` and `experiment` sub-commands to the `lifedet` parser."""
    p = sub.add_parser(
        "simulate", help="roll out a policy or the ConOps against a test network (FNR/FPR)",
        description="Roll out POLICY.npz (or the ConOps with --conops) for N episodes of T steps "
                    "in the paper's protocol and report pooled FNR/FPR with 95 % Wilson "
                    "intervals beside the paper's metric as the authors' code computes it.")
    p.add_argument("policy", nargs="?", metavar="POLICY.npz", help="policy file from `lifedet solve`")
    p.add_argument("--conops", action="store_true", help="simulate the threshold ConOps instead of a policy")
    p.add_argument("--t-biotic", type=float, default=None, metavar="X",
                   help="ConOps: declare biotic when P(biotic) >= X (default 0.999)")
    p.add_argument("--t-abiotic", type=float, default=None, metavar="Y",
                   help="ConOps: declare abiotic when P(biotic) <= Y (default 0.001)")
    p.add_argument("--conops-variant", choices=("algorithm1", "authors"), default=None,
                   help="ConOps variant (default: the mission's choices.conops)")
    p.add_argument("--mission", metavar="FILE", default=None,
                   help="planning mission (ConOps; with a policy: rebuild its model from FILE "
                        "instead of the embedded mission, fingerprint checked)")
    p.add_argument("--allow-mismatch", action="store_true",
                   help="with --mission and a policy: proceed despite a fingerprint mismatch")
    p.add_argument("--episodes", type=int, default=10_000, metavar="N", help="episodes (default 10000)")
    p.add_argument("--steps", type=int, default=200, metavar="T", help="steps per episode (default 200)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    p.add_argument("--accumulation-rate", type=float, default=None, metavar="R",
                   help="true mean accumulation per step as a fraction of capacity (the policy "
                        "is kept as solved; default: the planning model's rate)")
    p.add_argument("--truth", metavar="MISSION", default=None,
                   help="mission whose network generates the outcomes (default: the planning "
                        "mission's own CPDs), e.g. orbilander-authors-testnet")
    p.add_argument("--continuous", action="store_true",
                   help="draw Beta/Gaussian CPDs continuously and bin them into equal-width bins")
    p.add_argument("--json", action="store_true", help="print one JSON object with every metric")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser(
        "experiment", help="reproduce the paper's Pareto figure, action maps and off-nominal table",
        description="λ sweep and ConOps grid (Pareto figure, action maps, alpha vectors) and the "
                    "off-nominal accumulation table, for the consistent default model and for "
                    "the authors' model with the authors' test network. Results are cached in "
                    "DIR/.cache, so a rerun computes only what changed.")
    p.add_argument("which", choices=("pareto", "offnominal", "all"))
    p.add_argument("--out", metavar="DIR", default=os.path.join("reports", "experiments"),
                   help="output folder (default reports/experiments)")
    p.add_argument("--episodes", type=int, default=10_000, metavar="N")
    p.add_argument("--steps", type=int, default=200, metavar="T")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of every rollout (default 0)")
    p.add_argument("--precision", type=float, default=None, metavar="P",
                   help="SARSOP root-gap target (default 1e-6)")
    p.add_argument("--jobs", type=int, default=None, metavar="J", help="worker processes (default: every core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_experiment)


# ---------------------------------------------------------------------------------------------
# simulate


def _check_common(args: argparse.Namespace) -> None:
    if args.episodes < 1:
        raise InputError(f"--episodes: expected a positive integer, got {args.episodes}")
    if args.steps < 1:
        raise InputError(f"--steps: expected a positive integer, got {args.steps}")
    if args.seed < 0:
        raise InputError(f"--seed: expected a non-negative integer, got {args.seed}")
    r = getattr(args, "accumulation_rate", None)
    if r is not None and not 0.0 < r <= 1.0:
        raise InputError(f"--accumulation-rate: expected a fraction of capacity in (0, 1], got {r}")


def cmd_simulate(args: argparse.Namespace) -> int:
    from lifedet import mission as M
    from lifedet import simulate as S

    _check_common(args)
    if args.conops == (args.policy is not None):
        raise InputError("simulate: expected either POLICY.npz or --conops (not both)")
    if not args.conops:
        for flag, v in (("--t-biotic", args.t_biotic), ("--t-abiotic", args.t_abiotic),
                        ("--conops-variant", args.conops_variant)):
            if v is not None:
                raise InputError(f"{flag}: only applies with --conops")
    t0 = time.perf_counter()
    if args.conops:
        from lifedet.conops import DEFAULT_T_ABIOTIC, DEFAULT_T_BIOTIC, conops
        from lifedet.model import build_model

        if args.allow_mismatch:
            raise InputError("--allow-mismatch: only applies to a policy")
        mission = _load_flag(M, "--mission", args.mission)
        model = build_model(mission)
        variant = args.conops_variant or mission.choices.conops
        tb = DEFAULT_T_BIOTIC if args.t_biotic is None else args.t_biotic
        ta = DEFAULT_T_ABIOTIC if args.t_abiotic is None else args.t_abiotic
        controller = conops(model, variant, tb, ta)
        head = {"controller": "conops", "conops_variant": variant, "t_biotic": tb, "t_abiotic": ta}
    else:
        from lifedet.policy import AlphaVectorPolicy, rebuild_model

        path = args.policy
        if not os.path.isfile(path):
            raise InputError(f"{path}: file not found (expected a policy .npz from `lifedet solve`)")
        policy = AlphaVectorPolicy.load(path)
        mission, model = rebuild_model(policy, path, args.mission, args.allow_mismatch)
        controller = S.PolicyController(policy, label=path)
        head = {"controller": "policy", "policy": path,
                "lambda": policy.solver.get("lambda"), "solver": policy.solver.get("name")}
    truth = _load_flag(M, "--truth", args.truth) if args.truth is not None else None
    env = S.environment(model, mission, truth=truth, continuous=args.continuous,
                        accumulation_rate=args.accumulation_rate)
    t1 = time.perf_counter()
    res = S.simulate(env, controller, episodes=args.episodes, steps=args.steps, seed=args.seed)
    t2 = time.perf_counter()
    out = {**head, "mission": mission.name, "model_fingerprint": model.fingerprint,
           "truth": env.sampler.label, "continuous": bool(args.continuous),
           "accumulation_rate": (args.accumulation_rate if args.accumulation_rate is not None
                                 else mission.accumulation.rate if mission.accumulation else None),
           "wall_s": round(t2 - t1, 4), "setup_s": round(t1 - t0, 4), **res.to_dict()}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(format_simulation(out, controller.label))
    return 0


def _load_flag(M, flag: str, path):
    try:
        return M.load(path)
    except InputError as e:
        raise InputError(f"{flag}: {e}") from None


def _pct(v) -> str:
    if v is None:
        return "undefined"
    return f"{100 * v:.3g} %" if 0 < v < 0.01 else f"{100 * v:.2f} %"


def format_simulation(o: dict, label: str) -> str:
    c = o["confusion"]
    lines = [
        f"controller   {label}" + (f"  (λ {o['lambda']})" if o.get("lambda") is not None else ""),
        f"planning     {o['mission']}  fingerprint {o['model_fingerprint'][:16]}…",
        f"truth        {o['truth']}; accumulation rate {o['accumulation_rate']}",
        f"rollouts     {o['episodes']} episodes × {o['steps']} steps, seed {o['seed']}, {o['wall_s']:.2f} s",
        f"declarations {o['declarations']} ({o['declarations_per_episode']:.3f} per episode; "
        f"{_fmt(o['steps_per_declaration'])} steps and {_fmt(o['volume_per_declaration'])} volume "
        "units per declaration)",
        f"  truth biotic:  declared biotic {c['tp']}, declared abiotic {c['fn']}",
        f"  truth abiotic: declared biotic {c['fp']}, declared abiotic {c['tn']}",
    ]
    for name in ("fnr", "fpr"):
        r = o[name]
        lines.append(f"{name.upper()} pooled   {_pct(r['value'])}  95 % CI [{_pct(r['ci95'][0])}, "
                     f"{_pct(r['ci95'][1])}]  ({r['k']} / {r['n']})")
    for name in ("paper_fnr", "paper_fpr"):
        r = o[name]
        lines.append(f"{name[6:].upper()} paper    {_pct(r['value'])}  (mean over {r['episodes']} "
                     f"episodes, {r['undefined']} undefined skipped)")
    r = o["paper_fpr_package"]
    lines.append(f"FPR package  {_pct(r['value'])}  (the authors' final-package counter: "
                 f"accumulations on abiotic samples also count as false positives)")
    lines += [
        f"discarded    samples thrown away by accumulation: biotic {o['discarded_biotic']}, "
        f"abiotic {o['discarded_abiotic']}",
        f"zero-lik.    {o['zero_likelihood']} outcomes of probability 0 under the belief (belief "
        f"kept); {o['impossible_under_truth']} impossible under the true class; of "
        f"{o['informative_uses']} informative uses",
        f"reward       {o['mean_reward']:.4f} per episode (undiscounted)",
        "actions      " + ", ".join(f"{k} {v}" for k, v in o["action_counts"].items()),
    ]
    return "\n".join(lines)


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.3f}"


# ---------------------------------------------------------------------------------------------
# experiment


def cmd_experiment(args: argparse.Namespace) -> int:
    from lifedet import experiments as E

    _check_common(args)
    jobs = (os.cpu_count() or 1) if args.jobs is None else args.jobs
    if jobs < 1:
        raise InputError(f"--jobs: expected a positive integer, got {args.jobs}")
    cfg = E.Config(episodes=args.episodes, steps=args.steps, seed=args.seed,
                   **({"precision": args.precision} if args.precision is not None else {}))
    if cfg.precision <= 0:
        raise InputError(f"--precision: expected a positive number, got {cfg.precision}")
    t0 = time.perf_counter()
    result = E.run(args.which, cfg, args.out, jobs=jobs, quiet=args.quiet)
    print(E.format_summary(result))
    print(f"wrote {os.path.join(args.out, 'index.html')} ({result.computed} computed, "
          f"{result.cached} cached, {time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return 0
