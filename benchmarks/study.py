"""Robustness-study benchmark: draws per minute on one process, a local pool of 2 workers and a
Dask cluster of 2 workers on this machine, and the overhead of Dask per draw, all measured in
this run.

    python benchmarks/study.py [--draws 8] [--episodes 10000] [--steps 200] [--specs DIR]

One draw = what `lifedet study robustness` does per perturbed model of the default mission's
`[uncertainty]` table: draw the model, verify the λ = 0.72 policy against the spec set
(default: the shipped pre-launch set) and simulate it (N × T rollouts). Each backend runs the
same draws 0..K−1 from a cold start (worker interpreters import lifedet and pgmpy on their first
draw, as in a real study); the Dask cluster (`dask scheduler` + two `dask worker --nthreads 1`)
is started by this script on 127.0.0.1 beforehand and stopped at the end, so its start-up is
not counted (a user's cluster is already running). The rows of every backend must be identical.
The backends run in alternating rounds (`--repeat`, best of each: the load of other work on
the machine drifts). The last line predicts the wall time of a 200-draw study (plus the nominal
model) per backend.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from lifedet import mission as M
from lifedet import solvers
from lifedet.experiments import backends as BK
from lifedet.experiments import study as ST
from lifedet.model import build_model

# this folder holds verify.py: keep it off the path so `import verify` finds the package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]


@dataclass(frozen=True)
class Timing:
    """One backend's run of draws 0..k−1: its wall time, when each row arrived, its rows."""

    workers: int
    wall: float
    arrivals: tuple[float, ...]  # seconds from the start, sorted
    rows: tuple[str, ...]  # JSON lines by draw

    @property
    def warm(self) -> float:
        """Until every worker has delivered one row (start-up: imports, the first draw)."""
        return self.arrivals[self.workers - 1]

    @property
    def rate(self) -> float:
        """Draws per second once every worker is warm."""
        n = len(self.arrivals) - self.workers
        return n / (self.arrivals[-1] - self.warm) if n > 0 else len(self.arrivals) / self.wall

    def predict(self, draws: int) -> float:
        return self.warm + (draws - self.workers) / self.rate


def timed(inp: ST.StudyInputs, k: int, workers: int, **backend) -> Timing:
    t0 = time.perf_counter()
    rows, arrivals = [], []
    for r in BK.run_unordered(ST.run_draw, inp, list(range(k)), **backend):
        arrivals.append(time.perf_counter() - t0)
        rows.append(r)
    return Timing(workers=workers, wall=time.perf_counter() - t0, arrivals=tuple(arrivals),
                  rows=tuple(r.line() for r in sorted(rows, key=lambda r: r.draw)))


def start_cluster(folder: Path, workers: int) -> tuple[str, list[subprocess.Popen]]:
    sched = folder / "scheduler.json"
    procs = [subprocess.Popen(["dask", "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(sched)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)]
    t = time.monotonic()
    while not sched.exists():
        if time.monotonic() - t > 60:
            raise RuntimeError("the Dask scheduler did not start")
        time.sleep(0.2)
    for _ in range(workers):
        procs.append(subprocess.Popen(["dask", "worker", "--scheduler-file", str(sched), "--nthreads", "1",
                                       "--host", "127.0.0.1", "--no-dashboard", "--local-directory", str(folder)],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
    address = json.loads(sched.read_text())["address"]
    from distributed import Client

    with Client(address, timeout=30) as c:
        c.wait_for_workers(workers, timeout=120)
    return address, procs


def stop_cluster(procs: list[subprocess.Popen]) -> None:
    for p in reversed(procs):
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--draws", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--specs", default=None, help="spec folder or file (default: the shipped set)")
    ap.add_argument("--backends", default="1,pool,dask", help="comma-separated subset of 1,pool,dask")
    ap.add_argument("--repeat", type=int, default=2, help="rounds per backend (the best is shown)")
    args = ap.parse_args()
    k = args.draws
    from verify.study import draw_verifier

    t0 = time.perf_counter()
    mission = M.load().with_overrides(lam=0.72)
    model = build_model(mission)
    policy = solvers.run(model, "sarsop", precision=1e-6).to_policy(model, mission)
    verifier = draw_verifier(args.specs)
    inp = ST.inputs(policy, mission, model.likelihoods, verifier,
                    ST.StudyConfig(draws=k, episodes=args.episodes, steps=args.steps))
    print(f"setup (model, SARSOP λ = 0.72, specs: {len(verifier.ids)} properties): "
          f"{time.perf_counter() - t0:.1f} s; {k} draws per backend, {args.episodes} × {args.steps} "
          f"rollouts per draw; {os.cpu_count()} cores\n")

    which = [w for w in ("1", "pool", "dask") if w in args.backends.split(",")]
    if "dask" in which and not BK.dask_available():
        print(f"(Dask not installed: {BK.INSTALL_HINT})")
        which.remove("dask")
    names = {"1": "1 process", "pool": "local pool, 2 workers", "dask": "Dask, 2 workers"}
    runs: dict[str, list[Timing]] = {names[w]: [] for w in which}
    with tempfile.TemporaryDirectory(prefix="lifedet-bench-dask-") as d:
        address, procs = start_cluster(Path(d), 2) if "dask" in which else ("", [])
        try:
            # rounds in alternating order, best of each: other load on the machine drifts
            for r in range(args.repeat):
                for w in (which if r % 2 == 0 else which[::-1]):
                    kw = {"jobs": 1} if w == "1" else {"jobs": 2} if w == "pool" else {"scheduler": address}
                    runs[names[w]].append(timed(inp, k, 1 if w == "1" else 2, **kw))
        finally:
            stop_cluster(procs)
    results = {name: max(ts, key=lambda t: t.rate) for name, ts in runs.items()}
    if len({t.rows for ts in runs.values() for t in ts}) != 1:
        print("ROWS DIFFER between runs or backends")
    base = next(iter(results.values()))
    print(f"{'backend':<24} {'wall s':>8} {'start-up s':>11} {'draws/min':>10} {'warm s/draw':>12} "
          f"{'speed-up':>9}  same rows")
    for name, t in results.items():
        print(f"{name:<24} {t.wall:8.1f} {t.warm:11.1f} {60 * t.rate:10.2f} {1 / t.rate:12.2f} "
              f"{t.rate / base.rate:8.2f}×  {'yes' if t.rows == base.rows else 'NO'}")
    print("(start-up: until every worker has delivered its first row; draws/min: after that)")
    if "Dask, 2 workers" in results and "local pool, 2 workers" in results:
        pool, dask = results["local pool, 2 workers"], results["Dask, 2 workers"]
        print(f"\nDask overhead against the local pool of the same size: {1 / dask.rate - 1 / pool.rate:+.2f} s "
              f"per draw once warm ({pool.rate / dask.rate:.2f}× the pool's time per draw); start-up "
              f"{dask.warm - pool.warm:+.1f} s")
    n = 201  # 200 draws and the nominal model
    print("predicted wall time of a 200-draw study: " + ", ".join(
        f"{name} {t.predict(n) / 60:.0f} min" for name, t in results.items()))

if __name__ == "__main__":
    main()
