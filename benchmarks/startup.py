"""Start-up benchmark: whole-process wall time of `lifedet model`, `lifedet solve --precision
1e-3` and `lifedet simulate POLICY` (10,000 × 200) with a cold and a warm compiled-model cache,
their ratio warm/cold, and the time `lifedet --help` spends importing — all measured in this run.

    python benchmarks/startup.py [--repeat 3] [--pyc] [--mission FILE]

Each command runs as a fresh `python -m lifedet ...` process (the console script adds the
launcher's own start-up, e.g. a pyenv shim). *Cold*: LIFEDET_CACHE_DIR is a new empty folder
for every run, so the model is inferred with pgmpy and stored; *warm*: a folder holding the
entry. Times are the best of `--repeat` runs (the median in brackets): the machine is shared,
the minimum is the least disturbed; `cpu` is the user + system time of that run, which other
processes on the machine disturb less than the wall time. The interpreter's own start-up
(`python -c pass`) and `import numpy` are printed as the floor no command can go below.

With PYTHONDONTWRITEBYTECODE set (this sandbox), every process recompiles lifedet's sources;
`--pyc` measures as a normal install does: byte code cached (in a temporary PYTHONPYCACHEPREFIX,
populated by an untimed first run, the checkout is not written to).

Targets (warm cache, this 2-core machine): model ≤ 0.6 s, solve ≤ 0.35 s (issue 19: no scipy
for `expit`; issue 12 asked ≤ 1.2 s), simulate ≤ 2.5 s; a cold run no slower than before the cache (model ≈ 5 s, solve 5–6 s).
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS = {"model": 0.6, "solve": 0.35, "simulate": 2.5}


CPU: list[float] = []  # CPU seconds (user + system) of every run, in order


def run(argv: list[str], env: dict, cwd: Path) -> float:
    """Wall seconds of one process (its CPU seconds appended to CPU)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(argv, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                       text=True)
    dt = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    CPU.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} exited {r.returncode}:\n{r.stderr}")
    if "Warning" in r.stderr:
        print(f"  (stderr of {' '.join(argv[2:])}: {r.stderr.strip()[:300]})")
    return dt


def timed(argv: list[str], env: dict, cwd: Path, repeat: int, cache: Path | None,
          fresh: bool) -> list[float]:
    """Wall times of `repeat` runs; `fresh`: a new empty cache folder for each run."""
    out = []
    del CPU[:]
    for i in range(repeat):
        e = dict(env)
        if cache is not None:
            e["LIFEDET_CACHE_DIR"] = str(cache / f"cold-{i}" if fresh else cache)
        out.append(run(argv, e, cwd))
    return out


def fmt(ts: list[float]) -> str:
    """Best wall time (median), then the CPU time of that best run."""
    return f"{min(ts):6.2f} s ({statistics.median(ts):5.2f}) cpu {CPU[ts.index(min(ts))]:5.2f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per measurement (default 3)")
    ap.add_argument("--pyc", action="store_true",
                    help="cache byte code (in a temporary PYTHONPYCACHEPREFIX) as a normal install does")
    ap.add_argument("--mission", default=None, help="mission file or shipped name (default: orbilander)")
    args = ap.parse_args()
    R = args.repeat

    with tempfile.TemporaryDirectory(prefix="lifedet-startup-") as tmp:
        work = Path(tmp)
        env = {k: v for k, v in os.environ.items() if k not in ("LIFEDET_NO_CACHE", "LIFEDET_CACHE_DIR")}
        if args.pyc:
            env.pop("PYTHONDONTWRITEBYTECODE", None)
            env["PYTHONPYCACHEPREFIX"] = str(work / "pycache")
        py = [sys.executable]
        lifedet = py + ["-m", "lifedet"]
        mission = ["--mission", args.mission] if args.mission else []
        cmds = {
            "model": lifedet + ["model", *mission],
            "solve": lifedet + ["solve", *mission, "--precision", "1e-3", "--quiet", "-o",
                                str(work / "solved.npz")],
            "simulate": lifedet + ["simulate", str(work / "policy.npz"), *mission],
        }
        warm = work / "warm"
        # untimed: the policy to simulate, the warm entry, and (with --pyc) the byte code
        run(lifedet + ["solve", *mission, "--precision", "1e-3", "--quiet", "-o", str(work / "policy.npz")],
            {**env, "LIFEDET_CACHE_DIR": str(warm)}, work)
        if args.pyc:
            run(cmds["simulate"], {**env, "LIFEDET_CACHE_DIR": str(warm)}, work)
            run(lifedet + ["--help"], env, work)

        if args.pyc:
            pyc = "cached (--pyc)"
        elif os.environ.get("PYTHONDONTWRITEBYTECODE"):
            pyc = "not cached (PYTHONDONTWRITEBYTECODE: lifedet recompiled in every process; see --pyc)"
        else:
            pyc = "as configured"
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, load average {load:.1f} "
              f"at the start; byte code {pyc}; best of {R} (median)\n")
        floor = fmt(timed(py + ["-c", "pass"], env, work, R, None, False))
        numpy = fmt(timed(py + ["-c", "import numpy"], env, work, R, None, False))
        special = fmt(timed(py + ["-c", "import scipy.special"], env, work, R, None, False))
        helps = fmt(timed(lifedet + ["--help"], env, work, R, None, False))
        imp = []
        code = ("import time; t = time.perf_counter(); from lifedet.cli import build_parser; "
                "build_parser(); print(time.perf_counter() - t)")
        for _ in range(R):
            r = subprocess.run(py + ["-c", code], env=env, cwd=work, capture_output=True, text=True, check=True)
            imp.append(float(r.stdout.strip()))
        print(f"{'floor: python -c pass':<34} {floor}")
        print(f"{'floor: import numpy':<34} {numpy}")
        print(f"{'import scipy.special':<34} {special}")
        print(f"{'lifedet --help (whole process)':<34} {helps}")
        print(f"{'lifedet --help: imports + parser':<34} {min(imp):6.2f} s ({statistics.median(imp):5.2f})"
              "   (in process, after start-up)\n")

        print(f"{'command':<34} {'cold wall (median) cpu':>26} {'warm wall (median) cpu':>26} "
              f"{'warm/cold':>9} {'target':>7}  met")
        for name, argv in cmds.items():
            cold = timed(argv, env, work, R, work / f"cold-{name}", True)
            cold_s = fmt(cold)
            hot = timed(argv, env, work, R, warm, False)
            hot_s = fmt(hot)
            target = TARGETS[name]
            met = min(hot) <= target
            label = {"model": "lifedet model", "solve": "lifedet solve --precision 1e-3",
                     "simulate": "lifedet simulate (10,000 × 200)"}[name]
            print(f"{label:<34} {cold_s:>26} {hot_s:>26} {min(hot) / min(cold):9.2f} {target:6.1f}s  "
                  f"{'yes' if met else 'NO'}")
        print("\nwarm = the compiled model and the CPDs read from the cache (no pgmpy, no scipy.stats; "
              "`model` imports no scipy at all); cold = an empty cache (pgmpy inference, entry written)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
