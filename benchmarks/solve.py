"""Solver benchmark: wall time to a root gap, alpha counts, peak memory, scaling in capacity.

    python benchmarks/solve.py [--quick]

Every number is measured in this run. The baseline is a plain numpy value iteration on the same
4001-point log-odds grid (one np.interp per outcome group and grid point, no FFT), timed for
one sweep in this run; the table prints each solver's time as a ratio to that sweep. Targets
(issue 5): SARSOP gap 1e-3 within 0.5 s and 1e-6 within 5 s using < 0.2 GB; the grid solver
1e-6 within 10 s; solve time no worse than linear in the number of volume levels.
"""
from __future__ import annotations

import argparse
import re
import time
import tracemalloc

import numpy as np
from scipy.special import expit

from lifedet import mission as M
from lifedet import solvers
from lifedet.model import ActionKind, build_model, group_outcomes


def plain_sweep_seconds(model, points: int = 4001, h: float = 1 / 64) -> float:
    """One Jacobi sweep of textbook grid value iteration (the baseline)."""
    lp = np.log(model.prior[1] / model.prior[0])
    l = lp + (np.arange(points) - points // 2) * h
    b = expit(l)
    V = np.zeros((model.n_volumes, points))
    groups = {int(a): group_outcomes(model.obs[a]) for a in model.instruments}
    t0 = time.perf_counter()
    new = np.full_like(V, -np.inf)
    for x in range(model.n_volumes):
        for a in range(model.n_actions):
            if not model.feasible[a, x]:
                continue
            R = model.reward[a, x, 0] * (1 - b) + model.reward[a, x, 1] * b
            if model.kind[a] == ActionKind.INSTRUMENT and model.informative[a, x]:
                g = groups[a]
                p = (1 - b)[:, None] * g.lik[None, :, 0] + b[:, None] * g.lik[None, :, 1]
                post = np.clip(l[:, None] + g.llr[None, :], l[0], l[-1])
                cont = np.interp(post, l, V[model.next_volume[a, x]])
                q = R + model.discount * (p * cont).sum(axis=1)
            elif model.kind[a] == ActionKind.ACCUMULATE:
                q = R + model.discount * model.acc_kernel.dot(x, V[:, points // 2])
            else:
                q = R
            new[x] = np.maximum(new[x], q)
    return time.perf_counter() - t0


def timed(model, solver: str, precision: float) -> dict:
    t0 = time.perf_counter()
    sol = solvers.run(model, solver, precision=precision, timeout=120)
    wall = time.perf_counter() - t0
    tracemalloc.start()
    solvers.run(model, solver, precision=precision, timeout=120)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"wall": wall, "gap": sol.root_gap, "alphas": len(sol.alpha), "peak_mb": peak / 2**20,
            "stop": sol.stop_reason}


def with_capacity(mission: M.Mission, capacity: int) -> M.Mission:
    """The same mission at a finer volume resolution: capacity and every instrument's use
    scaled together (the accumulation rate is a fraction of capacity already)."""
    k = capacity // mission.capacity
    text = mission.text.replace(f"capacity = {mission.capacity}", f"capacity = {capacity}", 1)
    for inst in mission.instruments:
        text = re.sub(rf'(name = "{re.escape(inst.name)}"\n(?:.*\n)*?use = ){inst.use}\b',
                      rf"\g<1>{inst.use * k}", text, count=1)
    return M.loads(text, source=f"<capacity {capacity}>")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="skip the grid solver and the 1e-6 runs")
    args = ap.parse_args()
    base = M.load()
    t0 = time.perf_counter()
    model72 = build_model(base)
    t_model = time.perf_counter() - t0
    print(f"model construction (pgmpy, once): {t_model:.2f} s")
    baseline = plain_sweep_seconds(model72)
    print(f"baseline: one sweep of plain numpy grid value iteration (4001 points): {baseline:.2f} s\n")

    print(f"{'lambda':>7} {'solver':>7} {'target gap':>10} {'wall s':>8} {'x baseline sweep':>17} "
          f"{'gap':>10} {'alphas':>7} {'peak MB':>8} {'target':>12}")
    targets = {("sarsop", 1e-3): 0.5, ("sarsop", 1e-6): 5.0, ("grid", 1e-6): 10.0}
    for lam in (0.72, 0.935):
        model = build_model(base.with_overrides(lam=lam), likelihoods=model72.likelihoods)
        cases = [("sarsop", 1e-3), ("sarsop", 1e-4)]
        if not args.quick:
            cases += [("sarsop", 1e-6), ("grid", 1e-3), ("grid", 1e-4), ("grid", 1e-6)]
        for solver, prec in cases:
            r = timed(model, solver, prec)
            tgt = targets.get((solver, prec))
            verdict = "" if tgt is None else (f"<= {tgt:g} s " + ("ok" if r["wall"] <= tgt else "MISSED"))
            print(f"{lam:7.3f} {solver:>7} {prec:10.0e} {r['wall']:8.3f} {r['wall'] / baseline:17.3f} "
                  f"{r['gap']:10.2e} {r['alphas']:7d} {r['peak_mb']:8.1f} {verdict:>12}")

    print("\nscaling in the number of volume levels (SARSOP, lambda 0.72, gap 1e-6; capacity and uses scaled)")
    print(f"{'capacity':>9} {'levels':>7} {'wall s':>8} {'ms per level':>13} {'backups':>8} "
          f"{'backups per level':>18} {'time ratio / level ratio':>25}")
    ref = None
    for cap in (100, 200, 400):
        model = build_model(with_capacity(base, cap), likelihoods=model72.likelihoods)
        t0 = time.perf_counter()
        sol = solvers.run(model, "sarsop", precision=1e-6, timeout=120)
        wall = time.perf_counter() - t0
        ref = (wall, model.n_volumes) if ref is None else ref
        ratio = (wall / ref[0]) / (model.n_volumes / ref[1])
        print(f"{cap:9d} {model.n_volumes:7d} {wall:8.3f} {1000 * wall / model.n_volumes:13.3f} "
              f"{sol.iterations['backups']:8d} {sol.iterations['backups'] / model.n_volumes:18.2f} "
              f"{ratio:25.2f}")


if __name__ == "__main__":
    main()
