"""Benchmark of `lifedet verify` with the default spec set on the default mission's λ = 0.72 and
λ = 0.935 SARSOP policies: the whole command (a fresh process, warm model cache), with the
compiled interval kernel and with the numpy path (`LIFEDET_NO_NATIVE=1`) — the ratio of the
two, measured in the same run — then time and peak memory per property in process.

Targets (issue 12, warm cache, this 2-core machine): λ = 0.72 ≤ 4 s; λ = 0.935 ≤ 10 s and
≤ 400 MB peak.

    python benchmarks/verify.py [--lambdas 0.72 0.935] [--skip-numpy] [--per-property] [--repeat 3]

The whole command is timed --repeat times (median decides the target, best and worst shown);
the numpy path once, for the ratio.
"""
from __future__ import annotations

import argparse
import os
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

TARGETS = {0.72: (4.0, None), 0.935: (10.0, 400.0)}


def _command(policy: Path, env_extra: dict) -> tuple[float, float, int]:
    """(wall s, peak RSS MiB, exit code) of `lifedet verify POLICY` in a fresh process."""
    env = {**os.environ, **env_extra}
    code = ("import resource, sys, time; t = time.perf_counter(); from lifedet.cli import main; "
            f"rc = main(['verify', {str(policy)!r}, '--json-out', {str(policy) + '.json'!r}]); "
            "print('WALL', time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, rc)")
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("WALL")]
    if not line:
        raise RuntimeError(r.stderr[-2000:])
    _, _inner, rss, rc = line[-1].split()
    return wall, int(rss) / 1024, int(rc)


def per_property(policy: Path) -> None:
    from lifedet.policy import AlphaVectorPolicy, rebuild_model
    from verify import properties as P
    from verify.specs import load_specs
    from verify.subject import Subject

    pol = AlphaVectorPolicy.load(policy)
    mission, model = rebuild_model(pol)
    props = load_specs()
    byid = {q.id: q for q in props}
    s = Subject(model, pol, mission, thresholds=P.thresholds_of(props))
    rows = []
    for p in props:
        t = time.perf_counter()
        v = P.KINDS[p.kind].check(s, p, byid)
        s.drop_refined()
        rows.append((p, v, time.perf_counter() - t))
    s2 = Subject(model, pol, mission, thresholds=P.thresholds_of(props))
    tracemalloc.start()
    peaks = []
    for p in props:
        tracemalloc.reset_peak()
        P.KINDS[p.kind].check(s2, p, byid)
        s2.drop_refined()
        peaks.append(tracemalloc.get_traced_memory()[1] / 2**20)
    tracemalloc.stop()
    print(f"  {'property':<36} {'scope':<9} {'status':<12} {'time s':>7} {'cells':>8} {'reach':>7} "
          f"{'hyperedges':>10} {'peak MiB':>8}")
    for (p, v, dt), peak in zip(rows, peaks):
        ev = v.evidence
        print(f"  {p.id:<36} {p.scope.value:<9} {v.status.name:<12} {dt:>7.2f} {ev.get('cells', '-'):>8} "
              f"{ev.get('reachable_cells', '-'):>7} {ev.get('hyperedges', '-'):>10} {peak:>8.1f}")
    print(f"  properties {sum(r[2] for r in rows):.2f} s in all (in process, model built once)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lambdas", type=float, nargs="+", default=[0.72, 0.935])
    ap.add_argument("--skip-numpy", action="store_true", help="do not time the numpy path")
    ap.add_argument("--per-property", action="store_true", help="also time each property in process")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per measurement; the "
                    "median decides the target (default 3: this machine's noise is ±20 %%)")
    args = ap.parse_args()
    from lifedet import mission as M
    from lifedet import solvers
    from lifedet.model import build_model

    tmp = Path(tempfile.mkdtemp(prefix="lifedet-bench-verify-"))
    ok = True
    print(f"load average {os.getloadavg()[0]:.2f} (other work on the machine slows every number)")
    for lam in args.lambdas:
        mission = M.load().with_overrides(lam=lam)
        model = build_model(mission)
        sol = solvers.run(model, "sarsop", precision=1e-6)
        pol = tmp / f"policy-{lam:g}.npz"
        sol.to_policy(model, mission).save(pol)
        _command(pol, {})  # warm the model cache and the compiled kernel
        runs = [_command(pol, {}) for _ in range(max(1, args.repeat))]
        walls = sorted(r[0] for r in runs)
        wall, rss, rc = float(np.median(walls)), max(r[1] for r in runs), runs[0][2]
        line = (f"λ = {lam:g} ({len(sol.alpha)} vectors): lifedet verify {wall:.2f} s median of "
                f"{len(runs)} (best {walls[0]:.2f}, worst {walls[-1]:.2f}), peak {rss:.0f} MiB, exit {rc}")
        if not args.skip_numpy:
            w2, r2, rc2 = _command(pol, {"LIFEDET_NO_NATIVE": "1"})
            line += f"; numpy path {w2:.2f} s, peak {r2:.0f} MiB (compiled kernel {w2 / wall:.1f}× faster)"
            assert rc2 == rc
        print(line)
        t_max, m_max = TARGETS.get(lam, (None, None))
        if t_max is not None:
            met = wall <= t_max and (m_max is None or rss <= m_max)
            ok &= met
            print(f"  target ≤ {t_max:g} s" + (f", ≤ {m_max:g} MB" if m_max else "") + f": {'met' if met else 'MISSED'}")
        if args.per_property:
            per_property(pol)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"(benchmark process peak {rss:.0f} MiB)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
