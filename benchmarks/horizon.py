"""Cost of one step of the bounded interval iteration (`verify.abstraction.iteration.bounded`),
the work a `horizon = N` (event kinds) or `steps = N` (declares_within) costs N times: the
measurement behind `verify.specs.MAX_HORIZON`.

On the λ = 0.935 policy (the hardest shipped one), for the closed loop of scope `reachable`
at each grid refinement round a checker may use, the time of one operator application (lower
and upper bound together) on the abstraction's non-absorbing active cells, median of `--reps`.
A property may run its iteration once per refinement round (`Budget.refinements` + 1 rounds),
so the worst case for a horizon N is N × the sum over rounds.

    python benchmarks/horizon.py [--policy reports/policies/orbilander-lambda-0.935.npz] [--reps 50]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default=str(ROOT / "reports" / "policies" / "orbilander-lambda-0.935.npz"))
    ap.add_argument("--reps", type=int, default=50)
    args = ap.parse_args()

    from lifedet.model import ActionKind
    from lifedet.policy import AlphaVectorPolicy, rebuild_model
    from verify.abstraction import iteration as IV
    from verify.specs import MAX_HORIZON
    from verify.subject import Scope, Subject

    policy = AlphaVectorPolicy.load(args.policy)
    mission, model = rebuild_model(policy, args.policy)
    s = Subject(model, policy, mission)
    total = 0.0
    print(f"{'round':>5} {'cells':>8} {'stepped':>8} {'ms/step':>8}")
    for rnd in range(s.budget.refinements + 1):
        part, ab, active, _ = s.closed_loop(Scope.REACHABLE, rnd)
        dec = active & (model.kind[part.action] == ActionKind.DECLARE)
        cells = np.flatnonzero(active & ~dec)
        blk = IV._operator(ab, cells)
        L = np.where(dec, 1.0, 0.0)
        U = np.ones(part.n_cells)
        times = []
        for _ in range(args.reps):
            t = time.perf_counter()
            blk.apply(L, U)
            times.append(time.perf_counter() - t)
        ms = 1e3 * statistics.median(times)
        total += ms
        print(f"{rnd:>5} {part.n_cells:>8} {len(cells):>8} {ms:>8.3f}")
    print(f"sum over the {s.budget.refinements + 1} rounds: {total:.2f} ms per step; "
          f"MAX_HORIZON = {MAX_HORIZON} steps -> at most {total * MAX_HORIZON / 1e3:.0f} s of "
          "iteration for one property")


if __name__ == "__main__":
    main()
