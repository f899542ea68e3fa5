"""`lifedet inspect`: a policy file's solver metadata and its exact action regions."""
from __future__ import annotations

import argparse

import numpy as np

from lifedet import jsonsafe
from lifedet.cli.common import input_arg, nonnegative_int
from lifedet.errors import ExitCode, InputError

NAME = "inspect"
ORDER = 30


def register(sub) -> None:
    p = sub.add_parser(NAME, help="show a policy file's metadata and exact action regions")
    input_arg(p, "policy", metavar="POLICY.npz")
    p.add_argument("--volume", type=nonnegative_int, default=None, help="only this volume level")
    p.add_argument("--energy", type=nonnegative_int, default=None,
                   help="only this battery level (missions with [resources.energy])")
    p.add_argument("--age", type=nonnegative_int, default=None,
                   help="only this sample age (missions with [resources.sample_age])")
    p.add_argument("--outcomes", type=nonnegative_int, default=None,
                   help="only this level of the outcome counter (missions whose [rules] need one)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lifedet.policy import open_policy

    case = open_policy(args.policy, allow_mismatch=True)  # a policy of another model is shown too
    policy = case.policy
    if policy.n_hidden != 2:
        raise InputError(f"{args.policy}: regions are shown for two hidden classes only")
    sp = case.model.space
    keep = np.ones(policy.n_volumes, dtype=bool)
    for flag, value, levels, comp in (("--volume", args.volume, sp.n_volume, sp.volume),
                                      ("--energy", args.energy, sp.n_energy if sp.has_energy else 0, sp.energy),
                                      ("--age", args.age, sp.n_age if sp.has_age else 0, sp.age),
                                      ("--outcomes", args.outcomes, sp.n_count if sp.has_count else 0, sp.count)):
        if value is None:
            continue
        if levels == 0:
            raise InputError(f"{flag}: the mission of {args.policy} has no such component of its state")
        if not 0 <= value < levels:
            raise InputError(f"{flag}: expected 0..{levels - 1}, got {value}")
        keep &= comp == value
    vols = [int(x) for x in np.flatnonzero(keep)]
    names = policy.action_names
    regions = {x: [{"from": lo, "to": hi, "action": names[policy.action[row]],
                    "action_at_from": names[policy.action[prow]]}
                   for lo, hi, row, prow in policy.regions.volume(x)] for x in vols}
    from verify.report import interrupted_note

    meta = policy.solver
    note = interrupted_note(meta)
    if args.json:
        print(jsonsafe.dumps({"policy": str(args.policy), "model_fingerprint": policy.model_fingerprint,
                              "alpha_count": int(len(policy.alpha)), "solver": meta,
                              "interrupted": note is not None,
                              "regions": {str(x): r for x, r in regions.items()}}
                             | ({} if sp.trivial else {"states": {str(x): sp.decode(x) for x in vols}}),
                             indent=1))
        return ExitCode.OK
    gap = meta.get("root_gap")
    print(f"policy       {args.policy}")
    print(f"solver       {meta.get('name')} v{meta.get('version')}, lambda {case.lam}, "
          f"stop: {meta.get('stop_reason')}, root gap "
          + (f"{gap:.3e}" if isinstance(gap, (int, float)) else "(not recorded)"))
    if note is not None:
        print(f"INTERRUPTED  {note}")
    print(f"fingerprint  {policy.model_fingerprint}"
          + ("" if case.fingerprint_match else f" (the embedded mission now gives {case.model.fingerprint[:16]}…)"))
    if sp.trivial:
        print(f"vectors      {len(policy.alpha)} over {policy.n_volumes} volume levels")
        print("regions      volume: b = P(class 1) intervals and their actions (same-action runs merged)")
    else:
        print(f"vectors      {len(policy.alpha)} over {policy.n_volumes} observed states "
              f"({sp.n_volume} volumes × " + " × ".join(
                  f"{n} {c} levels" for c, n in (("energy", sp.n_energy), ("age", sp.n_age)) if n > 1) + ")")
        print("regions      state: b = P(class 1) intervals and their actions (same-action runs merged)")
    width = max((len(sp.label(x)) for x in vols), default=4)
    for x, regs in regions.items():
        merged: list[list] = []
        for r in regs:
            if merged and merged[-1][2] == r["action"]:
                merged[-1][1] = r["to"]
            else:
                merged.append([r["from"], r["to"], r["action"]])
        print(f"  {sp.label(x):>{width}}: " + "  ".join(f"[{lo:.4f}, {hi:.4f}] {a}" for lo, hi, a in merged))
    return ExitCode.OK

