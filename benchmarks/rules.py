"""Planning inside flight rules (issue 20): the rule-constrained SARSOP against the
unconstrained one, on the default mission with the rules the shipped specs state.

    python benchmarks/rules.py [--quick]

Every number is measured in this run. The baseline is the unconstrained SARSOP solve of the same
model to the same root gap; the table prints the rule-constrained solve's time as a ratio to it.
Target (issue 20): root gap 1e-3 within 3x the unconstrained solve. `--quick`: gap 1e-2 only.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# keep this folder off the path so that `import verify` finds the package, not verify.py here
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from lifedet import mission as M  # noqa: E402
from lifedet import solvers  # noqa: E402
from lifedet.model import build_model  # noqa: E402
from lifedet.rules import from_dict  # noqa: E402
from verify.specs import open_specs, rules_from_specs  # noqa: E402


def timed(model, precision: float):
    t0 = time.perf_counter()
    sol = solvers.run(model, precision=precision, timeout=600)
    return time.perf_counter() - t0, sol


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="root gap 1e-2 only")
    args = ap.parse_args()
    base = M.load()
    d = rules_from_specs(open_specs(), {x.name: x.declares for x in base.declarations}, base.hidden_states)
    rules = from_dict(d.table)
    print("rules from the shipped specs: " + "; ".join(rules.describe()))
    print(f"\n{'lambda':>7} {'gap':>6} {'free s':>8} {'ruled s':>8} {'ratio':>7} {'vectors':>8} "
          f"{'lower sweeps':>12} {'trials':>7} {'start lower':>12} {'start upper':>12} {'target':>12}")
    model72 = build_model(base)
    for lam in (0.72, 0.935):
        m = base.with_overrides(lam=lam)
        free = build_model(m, likelihoods=model72.likelihoods)
        ruled = build_model(m.with_rules(rules), likelihoods=model72.likelihoods)
        for prec in ((1e-2,) if args.quick else (1e-2, 1e-3)):
            tf, _ = timed(free, prec)
            tr, sol = timed(ruled, prec)
            verdict = f"<= 3x {'ok' if tr <= 3 * tf else 'MISSED'}" if prec == 1e-3 else ""
            it = sol.iterations
            print(f"{lam:7.3f} {prec:6.0e} {tf:8.3f} {tr:8.2f} {tr / tf:7.0f} {len(sol.alpha):8d} "
                  f"{it.get('lower_sweeps', 0):12d} {it['trials']:7d} {sol.root_lower[0]:12.6f} "
                  f"{sol.root_upper[0]:12.6f} {verdict:>12}", flush=True)


if __name__ == "__main__":
    main()
