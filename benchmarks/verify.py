"""Benchmark of `lifedet verify` on the default mission's λ = 0.72 SARSOP policy with the
default spec set: cells, edges, memory and time per property, and the wall time of the whole
command including model construction.

Targets (issue 4): ≤ 30 s wall including model construction, ≥ 1,000 abstract cells per
volume level (refined near breakpoints), < 2 GB of memory.

    python benchmarks/verify.py [--lambda 0.72] [--policy FILE]
"""
from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

# this file is called verify.py: keep its folder off the path so `import verify` finds the package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lambda", dest="lam", type=float, default=0.72)
    ap.add_argument("--policy", default=None, help="verify this policy instead of solving one")
    args = ap.parse_args()

    from lifedet import mission as M
    from lifedet import solvers
    from lifedet.model import build_model
    from lifedet.policy import AlphaVectorPolicy, rebuild_model
    from verify import properties as P
    from verify.specs import load_specs
    from verify.subject import Subject

    tmp = Path(tempfile.mkdtemp(prefix="lifedet-bench-verify-"))
    if args.policy is None:
        t = time.perf_counter()
        mission = M.load().with_overrides(lam=args.lam)
        model = build_model(mission)
        sol = solvers.run(model, "sarsop", precision=1e-6, timeout=120)
        pol_path = tmp / f"policy-{args.lam}.npz"
        sol.to_policy(model, mission.text, args.lam).save(pol_path)
        print(f"solved λ = {args.lam}: {len(sol.alpha)} vectors, root gap {sol.root_gap:.2e}, "
              f"{time.perf_counter() - t:.2f} s (model + solve)")
    else:
        pol_path = Path(args.policy)

    # 1. the command, end to end, as CI runs it (a fresh process: imports, model, everything)
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "lifedet.cli", "verify", str(pol_path), "--json-out",
                        str(tmp / "verify.json")], capture_output=True, text=True)
    wall = time.perf_counter() - t
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"lifedet verify {pol_path.name}: exit {r.returncode}, wall {wall:.2f} s, "
          f"peak memory {child:.0f} MiB")

    # 2. per property, in process: a timing pass, then a memory pass (tracemalloc slows numpy
    # down, so it only runs in the second pass), each with fresh caches
    t0 = time.perf_counter()
    policy = AlphaVectorPolicy.load(pol_path)
    mission, model = rebuild_model(policy)
    t_model = time.perf_counter() - t0
    props = load_specs()
    byid = {q.id: q for q in props}
    s = Subject(model, policy, mission, thresholds=P.thresholds_of(props))
    t = time.perf_counter()
    part = s.partition()
    t_part = time.perf_counter() - t
    per_vol = np.diff(part.start)
    print(f"model {t_model:.2f} s (in process, may be cached); regions {s.timings['regions_s']:.3f} s; "
          f"partition {t_part:.3f} s: {part.n_cells} cells, per volume min {per_vol.min()} "
          f"median {int(np.median(per_vol))} max {per_vol.max()} "
          f"(grid {s.budget.resolution.spacing} in log-odds, refined near breakpoints)")
    rows, total = [], 0.0
    for p in props:
        t = time.perf_counter()
        v = P.KINDS[p.kind].check(s, p, byid)
        dt = time.perf_counter() - t
        total += dt
        rows.append((p, v, dt))
    s2 = Subject(model, policy, mission, thresholds=P.thresholds_of(props))
    tracemalloc.start()
    peaks = []
    for p in props:
        tracemalloc.reset_peak()
        P.KINDS[p.kind].check(s2, p, byid)
        peaks.append(tracemalloc.get_traced_memory()[1] / 2**20)
    tracemalloc.stop()
    head = f"{'property':<32} {'scope':<9} {'status':<12} {'time s':>7} {'cells':>8} {'reach':>7} " \
           f"{'hyperedges':>10} {'edges':>9} {'peak MiB':>8}"
    print(head)
    print("-" * len(head))
    for (p, v, dt), peak in zip(rows, peaks):
        ev = v.evidence
        print(f"{p.id:<32} {p.scope.value:<9} {v.status.name:<12} {dt:>7.2f} {ev.get('cells', '-'):>8} "
              f"{ev.get('reachable_cells', '-'):>7} {ev.get('hyperedges', '-'):>10} {ev.get('edges', '-'):>9} "
              f"{peak:>8.1f}")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"properties {total:.2f} s (abstraction builds {s.timings.get('abstraction_s', 0):.2f} s "
          f"included; 'peak MiB' = traced numpy/Python allocations during the property, caches of "
          f"earlier properties excluded); this process peak RSS {rss:.0f} MiB")
    ok = wall <= 30 and per_vol.min() >= 1000 and max(rss, child) < 2048
    print(f"targets: wall ≤ 30 s {'met' if wall <= 30 else 'MISSED'}; ≥ 1,000 cells per volume "
          f"{'met' if per_vol.min() >= 1000 else 'MISSED'}; < 2 GB {'met' if max(rss, child) < 2048 else 'MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
