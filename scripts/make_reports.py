"""Regenerate the committed validation reports of the default mission (`reports/`).

    python scripts/make_reports.py [--resolve] [--study] [--check]

For λ = 0.72 and λ = 0.935: the policy in `reports/policies/` (solved with SARSOP to root gap
1e-6, seed 0, when missing or with --resolve), its validation report with simulation
(`reports/orbilander-lambda-<λ>.html`); the λ = 0.935 report is compared with the λ = 0.72
policy as its baseline, to show what re-certification after a mission change reviews. The
λ = 0.72 report also shows the robustness study in `reports/study/orbilander-lambda-0.72/`
(200 draws of the shipped uncertainty model; `--study` runs it again, ~20 min here).
The mission with on-board resources has its own: `reports/orbilander-power-lambda-0.72.html`,
the λ = 0.72 policy of `orbilander-power` (root gap 1e-6) against `specs/orbilander-power/`.
`tests/test_reports.py` fails when these files are stale (they differ apart from the run line);
`--check` does the same comparison here and writes nothing (exit 1 when one is stale).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from lifedet.policy import open_policy
from verify.specs import open_specs

ROOT = Path(__file__).resolve().parents[1]
REPORTS = ROOT / "reports"
LAMBDAS = (0.72, 0.935)
STUDY_DRAWS = 200
POWER = "orbilander-power"
POWER_SPECS = ROOT / "specs" / "orbilander-power"


def study_path(lam: float) -> Path | None:
    """The committed robustness study shown in the report of `lam` (λ = 0.72 only)."""
    return REPORTS / "study" / f"orbilander-lambda-{lam:g}" if lam == LAMBDAS[0] else None


def policy_path(lam: float) -> Path:
    return REPORTS / "policies" / f"orbilander-lambda-{lam:g}.npz"


def report_path(lam: float) -> Path:
    return REPORTS / f"orbilander-lambda-{lam:g}.html"


def command(lam: float) -> str:
    base = f" --baseline {policy_path(LAMBDAS[0]).relative_to(ROOT)}" if lam != LAMBDAS[0] else ""
    st = study_path(lam)
    study = f" --study {st.relative_to(ROOT)}" if st is not None else ""
    return f"lifedet report {policy_path(lam).relative_to(ROOT)} --simulate{base}{study}"


def power_policy_path() -> Path:
    return REPORTS / "policies" / f"{POWER}-lambda-0.72.npz"


def power_report_path() -> Path:
    return REPORTS / f"{POWER}-lambda-0.72.html"


def power_command() -> str:
    return (f"lifedet report {power_policy_path().relative_to(ROOT)} {POWER_SPECS.relative_to(ROOT)} "
            "--simulate")


def solve_power() -> None:
    from lifedet import mission as M
    from lifedet import solvers
    from lifedet.model import build_model

    mission = M.load(POWER)
    model = build_model(mission)
    sol = solvers.run(model, "sarsop", precision=1e-6, seed=0)
    sol.to_policy(model, mission).save(power_policy_path())


def render_power() -> str:
    """The power report exactly as `power_command()` writes it (paths relative to the repository)."""
    from verify.run import report_policy

    old = os.getcwd()
    os.chdir(ROOT)
    try:
        case = open_policy(power_policy_path().relative_to(ROOT))
        _, html = report_policy(case, open_specs(POWER_SPECS.relative_to(ROOT)), simulate=True,
                                command=power_command())
    finally:
        os.chdir(old)
    return html


def run_study(lam: float) -> None:
    """`lifedet study robustness` of the committed policy into `study_path(lam)`, afresh."""
    import shutil

    from lifedet.cli import main as cli

    out = study_path(lam)
    if out.exists():
        shutil.rmtree(out)
    rc = cli(["study", "robustness", str(policy_path(lam).relative_to(ROOT)), "--draws", str(STUDY_DRAWS),
              "--out", str(out.relative_to(ROOT))])
    if rc != 0:
        raise SystemExit(f"the study exited {rc}")


def solve(lam: float) -> None:
    from lifedet import mission as M
    from lifedet import solvers
    from lifedet.model import build_model

    mission = M.load().with_overrides(lam=lam)
    model = build_model(mission)
    sol = solvers.run(model, "sarsop", precision=1e-6, seed=0)
    sol.to_policy(model, mission).save(policy_path(lam))


def render(lam: float) -> str:
    """The report exactly as `command(lam)` would write it (paths relative to the repository)."""
    import os

    from lifedet.experiments.study import report_section
    from verify.run import report_policy

    old = os.getcwd()
    os.chdir(ROOT)
    try:
        base = policy_path(LAMBDAS[0]).relative_to(ROOT) if lam != LAMBDAS[0] else None
        st = study_path(lam)
        case = open_policy(policy_path(lam).relative_to(ROOT))
        study = None if st is None else report_section(st.relative_to(ROOT), case.policy)
        _, html = report_policy(case, open_specs(), simulate=True,
                                baseline=None if base is None else open_policy(base),
                                command=command(lam), study=study)
    finally:
        os.chdir(old)
    return html


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--resolve", action="store_true", help="solve the policies again")
    ap.add_argument("--study", action="store_true",
                    help=f"run the λ = {LAMBDAS[0]:g} robustness study again ({STUDY_DRAWS} draws)")
    ap.add_argument("--check", action="store_true", help="re-render every report, write nothing, "
                                                         "exit 1 if one differs (apart from the run line)")
    args = ap.parse_args()
    from lifedet.fileio import write_text
    from verify.html import strip_run_line

    if args.check:
        stale = [p.relative_to(ROOT) for p, html in [(report_path(lam), render(lam)) for lam in LAMBDAS]
                 + [(power_report_path(), render_power())]
                 if strip_run_line(html) != strip_run_line(p.read_text(encoding="utf-8"))]
        print("stale: " + ", ".join(map(str, stale)) if stale else "every report is current")
        return 1 if stale else 0

    for lam in LAMBDAS:
        if args.resolve or not policy_path(lam).exists():
            solve(lam)
            print(f"solved λ = {lam:g} -> {policy_path(lam).relative_to(ROOT)}")
    for lam in LAMBDAS:
        st = study_path(lam)
        if st is not None and (args.study or not st.exists()):
            os.chdir(ROOT)
            run_study(lam)
    if args.resolve or not power_policy_path().exists():
        solve_power()
        print(f"solved {POWER} λ = 0.72 -> {power_policy_path().relative_to(ROOT)}")
    for lam in LAMBDAS:
        write_text(report_path(lam), render(lam))
        print(f"wrote {report_path(lam).relative_to(ROOT)}")
    write_text(power_report_path(), render_power())
    print(f"wrote {power_report_path().relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
