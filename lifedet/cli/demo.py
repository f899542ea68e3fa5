"""`lifedet demo`: the main job on the default mission — solve, verify, report.

Solves the mission twice: without rules (the optimum of the paper's reward, the baseline) and
inside the flight rules the shipped specs state (`lifedet solve --rules-from`), verifies both,
and reports on the rule-compliant policy with the unconstrained one as its baseline (what the
rules fix and what they cost). Writes the policies, the verdicts (JSON, JUnit) and the
simulation beside each other in `reports/demo/`, and the validation report `reports/demo.html`;
prints the report's path and a short summary. `--no-rules` solves and reports the unconstrained
policy alone. Ctrl-C during the solve keeps the policy so far (marked interrupted) and
exits 130. Exits 0 whenever the report was written (findings are reported, not hidden);
`--gate` exits with the code `lifedet report` gives (1 on a blocking violation, 3 if the tool
self-check failed).
"""
from __future__ import annotations

import argparse
import sys

from lifedet.cli.common import OUTPUT_DIR, add_mission, positive_float, tag
from lifedet.errors import ExitCode, InputError

NAME = "demo"
ORDER = 70


def register(sub) -> None:
    from lifedet import solvers

    p = sub.add_parser(NAME, help="solve the default mission, verify the policy, write the report")
    add_mission(p)
    tag(p.add_argument("--out", metavar="DIR", default="reports/demo",
                       help="folder of the outputs; the report is DIR.html (default reports/demo)"),
        OUTPUT_DIR)
    p.add_argument("--precision", type=positive_float, default=solvers.DEFAULT_PRECISION,
                   help=f"SARSOP root-gap target (default {solvers.DEFAULT_PRECISION:g})")
    p.add_argument("--rules-precision", type=positive_float, default=solvers.RULED_PRECISION,
                   help="root-gap target of the solve inside the rules "
                        f"(default {solvers.RULED_PRECISION:g})")
    p.add_argument("--no-rules", action="store_true",
                   help="solve and report the unconstrained policy only (no flight rules, no baseline)")
    p.add_argument("--gate", action="store_true",
                   help="exit with the report's code (1 on a critical or major violation)")
    p.set_defaults(func=run)


FILES = ("policy.npz", "verdicts.json", "junit.xml", "simulation.json", "unconstrained.npz",
         "unconstrained-verdicts.json")


def report_page(out: str) -> str:
    """The report beside the folder: DIR.html."""
    from pathlib import Path

    p = Path(out)
    if not p.name:  # "." or "/": name the page after the folder it stands for
        p = p.resolve()
    return str(p.with_name(p.name + ".html"))


def derived_paths(args: argparse.Namespace) -> tuple[dict, dict]:
    """The files the demo writes: DIR/<each of FILES> and DIR.html."""
    import os

    outs = {f"--out ({f})": os.path.join(args.out, f) for f in FILES}
    outs["--out (the report)"] = report_page(args.out)
    return outs, {}


def run(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    from lifedet import jsonsafe, solvers
    from lifedet import mission as M
    from lifedet.fileio import write_text
    from lifedet.model import build_model
    from lifedet.policy import in_memory
    from lifedet.progress import property_progress
    from lifedet.rules import Rules, from_dict
    from lifedet.vocab import StopReason
    from verify import html as H
    from verify import report as R
    from verify.run import report_policy, simulate_for_report, verify_policy
    from verify.specs import mission_rules, open_specs

    t0 = time.perf_counter()
    out = Path(args.out)
    page = Path(report_page(args.out))
    mission = M.load(args.mission)
    if mission.kind != "bayesnet":
        raise InputError(f"{mission.source}: the demo needs a bayesnet mission")
    specs = open_specs()
    free = mission.with_rules(Rules()) if mission.rules else mission
    if args.no_rules:
        ruled = None
    elif mission.rules:  # the mission states its own rules: plan inside those
        ruled = mission
    else:
        d = mission_rules(specs, mission)
        ruled = mission.with_rules(from_dict(d.table), origin="derived by `lifedet demo` from the shipped specs")
    lines = []

    def stage(text: str) -> None:  # the demo takes minutes: say what it is doing
        print(f"lifedet demo: {text}…", file=sys.stderr, flush=True)

    def solve(m, precision: float, path: Path, what: str):
        stage(f"solving {what} (SARSOP to root gap {precision:g})")
        model = build_model(m)
        sol = solvers.run(model, solvers.DEFAULT_SOLVER, precision=precision)
        policy = sol.to_policy(model, m)
        policy.save(path)  # for the user: the demo itself never reads it back
        if sol.stop_reason == StopReason.INTERRUPTED:
            return None, sol
        lines.append(f"solve   {what}, SARSOP λ = {m.reward.lam:g}: root gap {sol.root_gap:.1e} in "
                     f"{sol.wall_s:.1f} s, value at the start in [{sol.root_lower[sol.start]:.6f}, "
                     f"{sol.root_upper[sol.start]:.6f}] -> {path}")
        return in_memory(policy, m, model, str(path)), sol

    def interrupted(path: Path) -> int:  # Ctrl-C: stop here, the policy is kept (and marked)
        print(f"lifedet: interrupted: wrote the best policy so far to {path}, marked "
              "stop_reason \"interrupted\"; nothing verified or reported", file=sys.stderr)
        return ExitCode.INTERRUPTED

    base_path = out / ("policy.npz" if ruled is None else "unconstrained.npz")
    base, sol = solve(free, args.precision, base_path, "without rules")
    if base is None:
        return interrupted(base_path)
    model = base.model
    case = base
    if ruled is not None:
        case, sol = solve(ruled, args.rules_precision, out / "policy.npz",
                          "inside the rules (" + "; ".join(ruled.rules.describe()) + ")")
        if case is None:
            return interrupted(out / "policy.npz")
    stage(f"verifying {case.source} against the {len(specs.properties)} shipped properties")
    rep = verify_policy(case, specs, progress=property_progress(len(specs.properties)))
    write_text(out / "verdicts.json", R.dumps(rep) + "\n")
    write_text(out / "junit.xml", R.to_junit(rep))
    stage("simulating the policy and the ConOps (10,000 episodes × 200 steps)")
    sim = simulate_for_report(case)
    write_text(out / "simulation.json", jsonsafe.dumps(sim, indent=1) + "\n")
    baseline = None
    if ruled is not None:
        stage(f"verifying the unconstrained baseline {base.source}")
        brep = verify_policy(base, specs, progress=property_progress(len(specs.properties)))
        write_text(out / "unconstrained-verdicts.json", R.dumps(brep) + "\n")
        blocking = [r.prop.id for r in brep.rows if r.blocking]
        lines.append(f"verify  without rules: {len(brep.rows)} properties, {len(blocking)} blocking "
                     f"({', '.join(blocking) or 'none'}) -> {out / 'unconstrained-verdicts.json'}")
        baseline = brep
    stage("writing the report (tool self-check, the baseline's rollouts)")
    inp, html = report_policy(case, specs, simulation=sim, verified=rep,
                              baseline=None if ruled is None else base, baseline_verified=baseline,
                              command=H.command_line())
    write_text(page, html)
    b = H.banner(inp)
    c = {s: sum(r.verdict.status.name == s for r in rep.rows) for s in ("PROVED", "VIOLATED", "INCONCLUSIVE")}
    sc = inp.selfcheck
    print(f"model   {mission.name}: {model.n_volumes} volume levels, {model.n_actions} actions, "
          f"fingerprint {model.fingerprint[:16]}…")
    print("\n".join(lines))
    print(f"verify  {'inside the rules: ' if ruled is not None else ''}{len(rep.rows)} properties: "
          f"{c['PROVED']} proved, {c['VIOLATED']} violated "
          f"({len(b['blocking'])} blocking: {', '.join(b['blocking']) or 'none'}), {c['INCONCLUSIVE']} inconclusive")
    print(f"tool    self-check: {sc.caught}/{len(sc.applicable)} seeded defects caught"
          + (f" ({len(sc.cases) - len(sc.applicable)} not applicable to this model)"
             if len(sc.applicable) < len(sc.cases) else "")
          if sc is not None else "tool    self-check not run")
    print(f"report  {page} — {b['word']} (CI would exit {b['exit_code']}); {time.perf_counter() - t0:.0f} s in all")
    return b["exit_code"] if args.gate else ExitCode.OK
