"""The `lifedet` command: one sub-command per user job.

Exit codes: 0 success (for `verify`: nothing critical or major violated), 1 a property
violation, 2 unusable input (bad file, bad option, model mismatch). Input errors print one
message naming the file, field and expected form — never a traceback.
"""
from __future__ import annotations

import argparse
import json
import sys

from lifedet.errors import InputError

EXIT_OK, EXIT_VIOLATION, EXIT_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse exits 2 on bad options already; keep its message short and ours consistent."""

    def error(self, message: str):  # pragma: no cover - exercised through the CLI tests
        self.print_usage(sys.stderr)
        self.exit(EXIT_INPUT, f"lifedet: error: {message}\n")


def _add_mission(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mission", metavar="FILE", default=None,
                   help="mission TOML file or shipped name (default: the Orbilander mission)")


# ---------------------------------------------------------------------------------------------
# model


def cmd_model(args: argparse.Namespace) -> int:
    from lifedet import mission as M
    from lifedet.model import build_model

    mission = M.load(args.mission)
    if args.plot_cpds:
        from lifedet.plots import check_figure_path, plot_cpds

        check_figure_path(args.plot_cpds)
        if mission.kind != "bayesnet":
            raise InputError(f"{mission.source}: --plot-cpds needs a bayesnet mission")
        plot_cpds(mission, args.plot_cpds)
        print(f"wrote {args.plot_cpds}", file=sys.stderr)
    model = build_model(mission)
    summary = model_summary(mission, model)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_model_summary(summary))
    return EXIT_OK


def model_summary(mission, model) -> dict:
    """Everything `lifedet model` reports, as JSON-ready data."""
    import numpy as np

    from lifedet.model import ActionKind

    insts = []
    for a in model.instruments:
        lik = model.obs[a]
        nz = lik > 0
        insts.append({
            "action": int(a), "name": model.action_names[a],
            "long_name": mission.instruments[a].long_name,
            "observes": list(model.obs_nodes[a]), "use": int(model.use[a]),
            "outcomes": int(lik.shape[0]),
            "support": {**{s: int(nz[:, k].sum()) for k, s in enumerate(model.hidden_states)},
                        "union": int(nz.any(axis=1).sum())},
            "informative_volumes": int(model.informative[a].sum()),
        })
    out = {
        "mission": mission.name, "source": mission.source, "kind": mission.kind,
        "description": mission.description, "fingerprint": model.fingerprint,
        "n_volumes": model.n_volumes, "n_actions": model.n_actions, "n_hidden": model.n_hidden,
        "hidden_states": list(model.hidden_states), "prior": model.prior.tolist(),
        "discount": model.discount, "declaration": model.declaration,
        "actions": [{"index": a, "name": n, "kind": ActionKind(int(model.kind[a])).name.lower(),
                     "use": int(model.use[a])} for a, n in enumerate(model.action_names)],
        "instruments": insts,
        "choices": vars(mission.choices).copy(),
    }
    if mission.kind == "bayesnet":
        out["capacity"] = mission.capacity
        out["volume_unit"] = mission.volume_unit
        out["nodes"] = [{"name": n.name, "meaning": n.meaning, "parents": list(n.parents),
                         "cardinality": n.card, "cpd_form": n.form}
                        for n in mission.nodes.values()]
        acc = mission.accumulation
        row = model.acc_kernel[0]
        out["accumulation"] = {
            "rate": acc.rate, "sd_fraction": acc.sd_fraction, "kernel": acc.kernel,
            "mean_units": acc.rate * mission.capacity,
            "sd_units": acc.sd_fraction * acc.rate * mission.capacity,
            "increment_probabilities_from_empty": [float(v) for v in row[: int(np.max(np.nonzero(row > 1e-6)[0])) + 1]],
            "expected_increment_from_empty": float(row @ np.arange(model.n_volumes)),
        }
        rw = mission.reward
        out["reward"] = {"lambda": rw.lam, "tau": rw.tau, "running_cost": rw.running_cost,
                         "infeasible_penalty": rw.infeasible_penalty}
    return out


def format_model_summary(s: dict) -> str:
    lines = [f"mission      {s['mission']}  ({s['source']})", f"             {s['description']}",
             f"fingerprint  {s['fingerprint']}",
             f"size         {s['n_volumes']} volume levels × {s['n_hidden']} hidden classes "
             f"({', '.join(s['hidden_states'])}), {s['n_actions']} actions, discount {s['discount']}",
             "prior        " + ", ".join(f"{h} {p:g}" for h, p in zip(s["hidden_states"], s["prior"]))]
    if "nodes" in s:
        lines += ["", "nodes"]
        for n in s["nodes"]:
            par = ", ".join(n["parents"]) or "-"
            lines.append(f"  {n['name']:<4} {n['cardinality']:>3} values  parents {par:<8} {n['meaning']}")
    lines += ["", "actions"]
    insts = {i["action"]: i for i in s["instruments"]}
    hs = s["hidden_states"]
    for a in s["actions"]:
        if a["index"] in insts:
            i = insts[a["index"]]
            sup = " / ".join(str(i["support"][h]) for h in hs) + f" (union {i['support']['union']})"
            obs = ",".join(i["observes"])
            lines.append(f"  {a['index']}  {a['name']:<16} use {i['use']:>3}  observes {obs:<14} "
                         f"{i['outcomes']:>5} outcomes, support {sup}")
        else:
            lines.append(f"  {a['index']}  {a['name']:<16} {a['kind']}")
    if "accumulation" in s:
        acc = s["accumulation"]
        probs = " ".join(f"{p:.4f}" for p in acc["increment_probabilities_from_empty"])
        lines += ["", f"accumulation {acc['kernel']}: mean {acc['mean_units']:g} units, sd "
                      f"{acc['sd_units']:g} (rate {acc['rate']:g} of capacity)",
                  f"  P(increment = 0, 1, ... | empty chamber) = {probs}",
                  f"  E[increment | empty] = {acc['expected_increment_from_empty']:.4f}"]
        rw = s["reward"]
        lines.append(f"reward       lambda {rw['lambda']:g}, tau {rw['tau']:g}, running cost "
                     f"{rw['running_cost']}, infeasible {rw['infeasible_penalty']:g}")
    ch = s["choices"]
    lines.append("choices      " + ", ".join(f"{k}={v}" for k, v in ch.items()))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# solve


def load_mission_with_overrides(args: argparse.Namespace):
    """The effective mission: the file plus --lambda / --accumulation-rate written into it."""
    from lifedet import mission as M

    mission = M.load(args.mission)
    lam = getattr(args, "lam", None)
    rate = getattr(args, "accumulation_rate", None)
    if lam is not None and not 0.0 <= lam <= 1.0:
        raise InputError(f"--lambda: expected a number in [0, 1], got {lam}")
    if rate is not None and not 0.0 < rate <= 1.0:
        raise InputError(f"--accumulation-rate: expected a fraction of capacity in (0, 1], got {rate}")
    if lam is not None or rate is not None:
        mission = mission.with_overrides(lam=lam, accumulation_rate=rate)
    return mission


def cmd_solve(args: argparse.Namespace) -> int:
    import time

    from lifedet import solvers
    from lifedet.model import build_model
    from lifedet.progress import SolveTable

    if args.precision <= 0:
        raise InputError(f"--precision: expected a positive number, got {args.precision}")
    if args.timeout <= 0:
        raise InputError(f"--timeout: expected a positive number of seconds, got {args.timeout}")
    if not str(args.output).endswith(".npz"):
        raise InputError(f"-o {args.output}: policy files must end in .npz")
    t0 = time.perf_counter()
    mission = load_mission_with_overrides(args)
    model = build_model(mission)
    t_model = time.perf_counter() - t0
    table = SolveTable(quiet=args.quiet)
    sol = solvers.run(model, args.solver, precision=args.precision, timeout=args.timeout,
                      seed=args.seed, progress=table)
    lam = mission.reward.lam if mission.reward else None
    policy = sol.to_policy(model, mission.text, lam)
    policy.save(args.output)
    summary = {
        "policy": str(args.output), "solver": sol.solver, "mission": mission.name,
        "lambda": lam, "model_fingerprint": model.fingerprint, "stop_reason": sol.stop_reason,
        "root_gap": sol.root_gap, "mean_gap": sol.mean_gap,
        "start": {"lower": float(sol.root_lower[0]), "upper": float(sol.root_upper[0])},
        "root_lower": sol.root_lower.tolist(), "root_upper": sol.root_upper.tolist(),
        "alpha_count": int(len(sol.alpha)), "iterations": sol.iterations,
        "wall_s": round(sol.wall_s, 4), "model_s": round(t_model, 4),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{sol.solver}: {sol.stop_reason} after {sol.wall_s:.2f} s "
              f"(model {t_model:.2f} s); root gap {sol.root_gap:.3e} (mean {sol.mean_gap:.3e}); "
              f"value at the start in [{sol.root_lower[0]:.8f}, {sol.root_upper[0]:.8f}]; "
              f"{len(sol.alpha)} alpha vectors -> {args.output}")
    return EXIT_OK


def cmd_inspect(args: argparse.Namespace) -> int:
    """Show a policy file: solver metadata and the exact action regions per volume level."""
    from lifedet.policy import AlphaVectorPolicy

    policy = AlphaVectorPolicy.load(args.policy)
    if policy.n_hidden != 2:
        raise InputError(f"{args.policy}: regions are shown for two hidden classes only")
    vols = range(policy.n_volumes) if args.volume is None else [args.volume]
    if args.volume is not None and not 0 <= args.volume < policy.n_volumes:
        raise InputError(f"--volume: expected 0..{policy.n_volumes - 1}, got {args.volume}")
    names = policy.action_names
    regions = {x: [{"from": lo, "to": hi, "action": names[policy.action[row]],
                    "action_at_from": names[policy.action[prow]]}
                   for lo, hi, row, prow in policy.regions.volume(x)] for x in vols}
    meta = policy.solver
    if args.json:
        print(json.dumps({"policy": str(args.policy), "model_fingerprint": policy.model_fingerprint,
                          "alpha_count": int(len(policy.alpha)), "solver": meta,
                          "regions": {str(x): r for x, r in regions.items()}}, indent=1))
        return EXIT_OK
    print(f"policy       {args.policy}")
    print(f"solver       {meta.get('name')} v{meta.get('version')}, lambda {meta.get('lambda')}, "
          f"stop: {meta.get('stop_reason')}, root gap {meta.get('root_gap', float('nan')):.3e}")
    print(f"fingerprint  {policy.model_fingerprint}")
    print(f"vectors      {len(policy.alpha)} over {policy.n_volumes} volume levels")
    print("regions      volume: b = P(class 1) intervals and their actions (same-action runs merged)")
    for x, regs in regions.items():
        merged: list[list] = []
        for r in regs:
            if merged and merged[-1][2] == r["action"]:
                merged[-1][1] = r["to"]
            else:
                merged.append([r["from"], r["to"], r["action"]])
        print(f"  {x:>4}: " + "  ".join(f"[{lo:.4f}, {hi:.4f}] {a}" for lo, hi, a in merged))
    return EXIT_OK


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job on the default mission: solve, write the policy, verify it with the
    shipped pre-launch specs, print the verdict table (findings are reported, not hidden)."""
    import time
    from pathlib import Path

    from lifedet import mission as M
    from lifedet import solvers
    from lifedet.fileio import write_text
    from lifedet.model import build_model
    from verify import report as R
    from verify.cli import verify_policy

    out = Path(args.out)
    mission = M.load(args.mission)
    if mission.kind != "bayesnet":
        raise InputError(f"{mission.source}: the demo needs a bayesnet mission")
    t0 = time.perf_counter()
    model = build_model(mission)
    print(f"1. model    {mission.name}: {model.n_volumes} volume levels, {model.n_actions} actions, "
          f"fingerprint {model.fingerprint[:16]}… ({time.perf_counter() - t0:.1f} s)")
    sol = solvers.run(model, "sarsop", precision=args.precision, timeout=200.0)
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
    print(f"\n`lifedet verify {policy_path}` would exit {code} "
          f"({'a critical or major property is violated' if code else 'nothing critical or major violated'}); "
          "violations of an optimal policy are findings about the mission's reward, not errors of the demo.")
    return code if args.gate else EXIT_OK


def _add_overrides(p: argparse.ArgumentParser) -> None:
    p.add_argument("--lambda", dest="lam", type=float, default=None, metavar="L",
                   help="weight of a wrong declaration vs running cost, in [0, 1] (default: mission)")
    p.add_argument("--accumulation-rate", type=float, default=None, metavar="R",
                   help="mean accumulation per step as a fraction of capacity (default: mission)")


# ---------------------------------------------------------------------------------------------
# wiring


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="lifedet", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("model", help="describe the model compiled from a mission file")
    _add_mission(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--plot-cpds", metavar="FILE", help="draw every CPD to FILE (.svg or .png)")
    p.set_defaults(func=cmd_model)

    p = sub.add_parser("solve", help="compute an offline policy (SARSOP or the grid reference)")
    _add_mission(p)
    _add_overrides(p)
    p.add_argument("--solver", choices=("sarsop", "grid"), default="sarsop")
    p.add_argument("--precision", type=float, default=1e-6,
                   help="stop when the root gap (max over volumes at the prior) is below this")
    p.add_argument("--timeout", type=float, default=200.0, help="wall-clock limit in seconds")
    p.add_argument("--seed", type=int, default=0, help="seed for the solver's tie-breaking")
    p.add_argument("-o", "--output", required=True, metavar="POLICY.npz")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress table on stderr")
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("inspect", help="show a policy file's metadata and exact action regions")
    p.add_argument("policy", metavar="POLICY.npz")
    p.add_argument("--volume", type=int, default=None, help="only this volume level")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=cmd_inspect)

    # other sub-commands live beside the code they drive; each module adds its own parsers
    # (one line per module below)
    from lifedet.simcli import register as _register_sim; _register_sim(sub)
    from verify.cli import register as _register_verify; _register_verify(sub)
    p = sub.add_parser("demo", help="solve the default mission, verify the policy, print verdicts")
    _add_mission(p)
    p.add_argument("--out", metavar="DIR", default="lifedet-demo",
                   help="where policy.npz, verdicts.json and junit.xml go (default: lifedet-demo)")
    p.add_argument("--precision", type=float, default=1e-6, help="SARSOP root-gap target")
    p.add_argument("--gate", action="store_true",
                   help="exit with the verifier's code (1 on a critical or major violation)")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except InputError as e:
        print(f"lifedet: error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("lifedet: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `lifedet model | head`
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
