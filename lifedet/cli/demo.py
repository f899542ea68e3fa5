"""`lifedet demo`: the main job on the default mission — solve, verify, print the verdicts."""
from __future__ import annotations

import argparse

from lifedet.cli.common import add_mission, positive_float
from lifedet.errors import ExitCode, InputError

NAME = "demo"
ORDER = 70


def register(sub) -> None:
    from lifedet import solvers

    p = sub.add_parser(NAME, help="solve the default mission, verify the policy, print verdicts")
    add_mission(p)
    p.add_argument("--out", metavar="DIR", default="lifedet-demo",
                   help="where policy.npz, verdicts.json and junit.xml go (default: lifedet-demo)")
    p.add_argument("--precision", type=positive_float, default=solvers.DEFAULT_PRECISION,
                   help=f"SARSOP root-gap target (default {solvers.DEFAULT_PRECISION:g})")
    p.add_argument("--gate", action="store_true",
                   help="exit with the verifier's code (1 on a critical or major violation)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Solve, write the policy, verify it with the shipped pre-launch specs, print the verdict
    table (findings are reported, not hidden)."""
    import time
    from pathlib import Path

    from lifedet import mission as M
    from lifedet import solvers
    from lifedet.fileio import write_text
    from lifedet.model import build_model
    from verify import report as R
    from verify.run import verify_policy

    out = Path(args.out)
    mission = M.load(args.mission)
    if mission.kind != "bayesnet":
        raise InputError(f"{mission.source}: the demo needs a bayesnet mission")
    t0 = time.perf_counter()
    model = build_model(mission)
    print(f"1. model    {mission.name}: {model.n_volumes} volume levels, {model.n_actions} actions, "
          f"fingerprint {model.fingerprint[:16]}… ({time.perf_counter() - t0:.1f} s)")
    sol = solvers.run(model, solvers.DEFAULT_SOLVER, precision=args.precision)
    policy_path = out / "policy.npz"
    sol.to_policy(model, mission.text, mission.reward.lam).save(policy_path)
    print(f"2. solve    SARSOP, lambda {mission.reward.lam:g}: root gap {sol.root_gap:.2e} after "
          f"{sol.wall_s:.2f} s, {len(sol.alpha)} alpha vectors; value at the start in "
          f"[{sol.root_lower[0]:.6f}, {sol.root_upper[0]:.6f}] -> {policy_path}")
    rep = verify_policy(policy_path)
    write_text(out / "verdicts.json", R.dumps(rep) + "\n")
    write_text(out / "junit.xml", R.to_junit(rep))
    print(f"3. verify   default pre-launch specs -> {out / 'verdicts.json'}, {out / 'junit.xml'}\n")
    print(R.render_table(rep))
    code = rep.exit_code
    print(f"\n`lifedet verify {policy_path}` would exit {int(code)} "
          f"({'a critical or major property is violated' if code else 'nothing critical or major violated'}); "
          "violations of an optimal policy are findings about the mission's reward, not errors of the demo.")
    return code if args.gate else ExitCode.OK
