"""`lifedet simulate`: roll out a policy or the ConOps and report FNR/FPR."""
from __future__ import annotations

import argparse
import os
import sys
import time

from lifedet import jsonsafe
from lifedet.cli.common import (
    MISSION_INPUT,
    add_mission,
    capacity_fraction,
    flagged,
    input_arg,
    nonnegative_int,
    positive_int,
    probability,
    tag,
)
from lifedet.errors import ExitCode, InputError

NAME = "simulate"
ORDER = 40


def register(sub) -> None:
    from lifedet.conops import DEFAULT_T_ABIOTIC, DEFAULT_T_BIOTIC, VARIANTS

    p = sub.add_parser(
        NAME, help="roll out a policy or the ConOps against a test network (FNR/FPR)",
        description="Roll out POLICY.npz (or the ConOps with --conops) for N episodes of T steps "
                    "in the paper's protocol and report pooled FNR/FPR with 95 % Wilson "
                    "intervals beside the paper's metric as the authors' code computes it.")
    input_arg(p, "policy", nargs="?", metavar="POLICY.npz", help="policy file from `lifedet solve`")
    p.add_argument("--conops", action="store_true", help="simulate the threshold ConOps instead of a policy")
    p.add_argument("--t-biotic", type=probability, default=None, metavar="X",
                   help=f"ConOps: declare biotic when P(biotic) >= X (default {DEFAULT_T_BIOTIC:g})")
    p.add_argument("--t-abiotic", type=probability, default=None, metavar="Y",
                   help=f"ConOps: declare abiotic when P(biotic) <= Y (default {DEFAULT_T_ABIOTIC:g})")
    p.add_argument("--conops-variant", choices=VARIANTS, default=None,
                   help="ConOps variant (default: the mission's choices.conops)")
    add_mission(p, "planning mission (ConOps; with a policy: rebuild its model from FILE instead "
                   "of the embedded mission, fingerprint checked)")
    p.add_argument("--allow-mismatch", action="store_true",
                   help="with --mission and a policy: proceed despite a fingerprint mismatch")
    add_rollout_size(p)
    p.add_argument("--accumulation-rate", type=capacity_fraction, default=None, metavar="R",
                   help="true mean accumulation per step as a fraction of capacity (the policy "
                        "is kept as solved; default: the planning model's rate)")
    tag(p.add_argument("--truth", metavar="MISSION", default=None,
                       help="mission whose network generates the outcomes (default: the planning "
                            "mission's own CPDs), e.g. orbilander-authors-testnet"), MISSION_INPUT)
    p.add_argument("--continuous", action="store_true",
                   help="draw Beta/Gaussian CPDs continuously and bin them into equal-width bins")
    p.add_argument("--json", action="store_true", help="print one JSON object with every metric")
    p.set_defaults(func=run)


TESTNET_SUFFIX = "-testnet"


def truth_owner(name: str) -> str | None:
    """The planning mission a truth network belongs to, or None for a free-standing one: a
    shipped evaluation network is named after its planning mission plus "-testnet"
    (`orbilander-authors-testnet` is the authors' test network for `orbilander-authors`,
    scripts/make_authors_testnet.py), so any other mission simulated against it compares two
    models' networks, not the controller alone."""
    if name.endswith(TESTNET_SUFFIX) and len(name) > len(TESTNET_SUFFIX):
        return name[:-len(TESTNET_SUFFIX)]
    return None


def add_rollout_size(p: argparse.ArgumentParser) -> None:
    """--episodes, --steps, --seed (the paper's 10,000 × 200 by default)."""
    p.add_argument("--episodes", type=positive_int, default=10_000, metavar="N",
                   help="episodes (default 10000)")
    p.add_argument("--steps", type=positive_int, default=200, metavar="T",
                   help="steps per episode (default 200)")
    p.add_argument("--seed", type=nonnegative_int, default=0, metavar="S", help="random seed (default 0)")


def run(args: argparse.Namespace) -> int:
    from lifedet import mission as M
    from lifedet import simulate as S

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
        tb = DEFAULT_T_BIOTIC if args.t_biotic is None else args.t_biotic
        ta = DEFAULT_T_ABIOTIC if args.t_abiotic is None else args.t_abiotic
        if not ta < tb:
            raise InputError(f"--t-abiotic ({ta:g}) must be below --t-biotic ({tb:g})")
        mission = flagged("--mission", M.load, args.mission)
        model = build_model(mission)
        variant = args.conops_variant or mission.choices.conops
        controller = conops(model, variant, tb, ta)
        head = {"controller": "conops", "conops_variant": variant, "t_biotic": tb, "t_abiotic": ta}
    else:
        from lifedet.policy import open_policy

        path = args.policy
        if not os.path.lexists(path):  # anything else (a FIFO, a folder): the reader says what it is
            raise InputError(f"{path}: file not found (expected a policy .npz from `lifedet solve`)")
        case = open_policy(path, args.mission, args.allow_mismatch)
        mission, model = case.mission, case.model
        controller = S.PolicyController(case.policy, label=path)
        head = {"controller": "policy", "policy": path, "lambda": case.lam,
                "solver": case.policy.solver.get("name")}
    truth = flagged("--truth", M.load, args.truth) if args.truth is not None else None
    if truth is not None:
        owner = truth_owner(truth.name)
        if owner is not None and owner != mission.name:
            whose = "the ConOps plans with" if args.conops else "the policy was solved for"
            print(f"lifedet: warning: --truth {args.truth}: '{truth.name}' is the evaluation network "
                  f"of mission '{owner}' (by its name), not of '{mission.name}', the mission {whose}: "
                  "the rates below measure the difference between the two missions' networks as "
                  "well as the controller", file=sys.stderr)
    if args.accumulation_rate is not None and mission.accumulation is None:
        raise InputError("--accumulation-rate: needs a bayesnet mission with accumulation")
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
        print(jsonsafe.dumps(out, indent=2))
    else:
        print(format_simulation(out, controller.label))
    return ExitCode.OK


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
    if o.get("samples_lost") is not None:
        lines.append(f"lost to age  {o['samples_lost']} samples "
                     f"({o['samples_lost'] / o['episodes']:.3f} per episode)")
    if o.get("starved_steps") is not None:
        lines.append(f"starved      {o['starved_steps']} steps whose action lacked energy")
    return "\n".join(lines)


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.3f}"
