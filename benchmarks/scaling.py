"""Scaling benchmark: every step of the pipeline on the default mission at a finer volume
resolution — capacity 100, 200, 400 and 800 units (101 … 801 volume levels), every
instrument's use scaled with the capacity (the accumulation rate is a fraction of capacity
already, so μ and σ scale too) — each step a fresh `lifedet` process, as a user runs it:

* model build, cold (an empty LIFEDET_CACHE_DIR: pgmpy inference) and warm (a cache hit);
* `lifedet solve --precision 1e-3` (SARSOP, λ = 0.72);
* `lifedet simulate` of 10,000 episodes × 200 steps;
* `lifedet verify` with the default spec set (exit 1 on a violation is a verdict, not a failure).

For each: the wall time of the whole process and its peak RSS (`ru_maxrss` of the child), and
for solve, simulate and verify also the time the command reports for its own work (without
interpreter start, imports and the model build), which is what grows with the model. Then the
growth exponent between consecutive sizes, log(t2/t1) / log(n2/n1) with n the number of volume
levels: 1 is linear. Target (issue 12): solve and verify grow at most linearly.

    python benchmarks/scaling.py [--quick] [--skip-verify] [--capacities 100 200 400 800]

`--quick`: capacities 100 and 200 only. Verification is the slowest step (tens of seconds at
100 levels on a loaded 2-core machine, more at 800).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# keep this folder off the path so that `import verify` (a sibling benchmark) is never shadowed
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

_CHILD = ("import json, resource, sys, time\n"
          "t = time.perf_counter()\n"
          "from lifedet.cli import main\n"
          "rc = main(sys.argv[1:])\n"
          "print('SCALING', json.dumps({'rc': int(rc), 'inner_s': time.perf_counter() - t,\n"
          "      'rss_kib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}), file=sys.stderr)\n")


def scaled_mission_text(base, capacity: int) -> str:
    """The default mission's TOML at `capacity`, every instrument's use scaled by
    capacity / base capacity (an integer factor; `use` is in volume units, at most the capacity)."""
    if capacity % base.capacity:
        raise SystemExit(f"capacity {capacity}: expected a multiple of {base.capacity}")
    k = capacity // base.capacity
    text = base.text.replace(f"capacity = {base.capacity}", f"capacity = {capacity}", 1)
    for inst in base.instruments:
        text, n = re.subn(rf'(name = "{re.escape(inst.name)}"\n(?:.*\n)*?use = ){inst.use}\b',
                          rf"\g<1>{inst.use * k}", text, count=1)
        if n != 1:
            raise SystemExit(f"could not scale the use of {inst.name}")
    return text


def run_step(args: list[str], env: dict, json_out: bool = False) -> dict:
    """One `lifedet` command in a fresh process: wall s, peak RSS MiB, exit code, its JSON."""
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", _CHILD, *args], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t
    line = [ln for ln in r.stderr.splitlines() if ln.startswith("SCALING ")]
    if not line:
        raise RuntimeError(f"lifedet {' '.join(args)} failed:\n{r.stderr[-3000:]}")
    info = json.loads(line[-1][len("SCALING "):])
    out = {"wall": wall, "rss": info["rss_kib"] / 1024, "rc": info["rc"], "inner": info["inner_s"]}
    if json_out:
        out["json"] = json.loads(r.stdout)
    return out


def _env(cache: Path) -> dict:
    env = {**os.environ, "LIFEDET_CACHE_DIR": str(cache)}
    env.pop("LIFEDET_NO_CACHE", None)
    return env


def measure(capacity: int, text: str, work: Path, args) -> dict:
    """Every step at one capacity. The cold build gets an empty cache folder of its own; the
    other steps share one folder (`work/cache`) that the untimed warm-up filled: the model entry,
    and the verifier's compiled interval kernel."""
    d = work / f"c{capacity}"
    d.mkdir()
    mission = d / "mission.toml"
    mission.write_text(text)
    policy = d / "policy.npz"
    env = _env(work / "cache")
    res = {"capacity": capacity}
    res["cold"] = run_step(["model", "--mission", str(mission), "--json"], _env(d / "cold-cache"), json_out=True)
    res["levels"] = res["cold"]["json"]["n_volumes"]
    run_step(["model", "--mission", str(mission)], env)  # fills the shared cache (untimed)
    res["warm"] = run_step(["model", "--mission", str(mission), "--json"], env)
    s = run_step(["solve", "--mission", str(mission), "--lambda", "0.72", "--precision", "1e-3",
                  "-o", str(policy), "--json", "--quiet"], env, json_out=True)
    s["own"] = s["json"]["wall_s"]  # the solver alone (model_s is reported apart)
    s["note"] = f"gap {s['json']['root_gap']:.1e}, {s['json']['alpha_count']} alphas"
    res["solve"] = s
    m = run_step(["simulate", str(policy), "--episodes", str(args.episodes), "--steps", str(args.steps),
                  "--json"], env, json_out=True)
    m["own"] = m["json"]["wall_s"]
    m["note"] = f"FNR {m['json']['fnr']['value']:.4f}"
    res["simulate"] = m
    if not args.skip_verify:
        v = run_step(["verify", str(policy), "--json"], env, json_out=True)
        if v["rc"] not in (0, 1):
            raise RuntimeError(f"verify exited {v['rc']} at capacity {capacity}")
        sm = v["json"]["summary"]
        v["own"] = v["json"]["timing"]["total_s"] - v["json"]["timing"].get("model_s", 0.0)
        v["note"] = f"{sm['proved']} proved, {sm['violated']} violated, {sm['inconclusive']} inconclusive"
        res["verify"] = v
    return res


STEPS = (("cold", "model cold"), ("warm", "model warm"), ("solve", "solve 1e-3"),
         ("simulate", "simulate"), ("verify", "verify"))


def exponent(a: float, b: float, n1: int, n2: int) -> str:
    if a <= 0 or b <= 0:
        return "-"
    return f"{math.log(b / a) / math.log(n2 / n1):.2f}"


def report(rows: list[dict], args) -> None:
    steps = [(k, n) for k, n in STEPS if k in rows[0]]
    print(f"\n{'capacity':>8} {'levels':>6}  " + "  ".join(f"{n:>22}" for _, n in steps))
    print(f"{'':>8} {'':>6}  " + "  ".join(f"{'wall s / own s / MiB':>22}" for _ in steps))
    for r in rows:
        cells = []
        for k, _ in steps:
            s = r[k]
            own = f"{s['own']:.2f}" if "own" in s else "-"
            cells.append(f"{s['wall']:7.2f} / {own:>6} / {s['rss']:5.0f}")
        print(f"{r['capacity']:8d} {r['levels']:6d}  " + "  ".join(f"{c:>22}" for c in cells))
    print("\ngrowth exponent log(t2/t1)/log(n2/n1) (1 = linear; own time where the command reports "
          "it, else wall; peak RSS in brackets)")
    for a, b in zip(rows, rows[1:]):
        n1, n2 = a["levels"], b["levels"]
        cells = []
        for k, _ in steps:
            key = "own" if "own" in a[k] else "wall"
            cells.append(f"{exponent(a[k][key], b[k][key], n1, n2):>6} [{exponent(a[k]['rss'], b[k]['rss'], n1, n2):>5}]")
        print(f"{n1:>6} -> {n2:<6}  " + "  ".join(f"{c:>22}" for c in cells))
    if len(rows) > 2:
        a, b = rows[0], rows[-1]
        cells = []
        for k, _ in steps:
            key = "own" if "own" in a[k] else "wall"
            cells.append(f"{exponent(a[k][key], b[k][key], a['levels'], b['levels']):>6} "
                         f"[{exponent(a[k]['rss'], b[k]['rss'], a['levels'], b['levels']):>5}]")
        print(f"{a['levels']:>6} -> {b['levels']:<6}  " + "  ".join(f"{c:>22}" for c in cells) + "  (first to last)")
    print("\nratios measured in this run: warm / cold model build = " +
          ", ".join(f"{r['warm']['wall'] / r['cold']['wall']:.2f}" for r in rows))
    for k, _ in steps:
        notes = [r[k].get("note") for r in rows if r[k].get("note")]
        if notes:
            print(f"{k}: " + " | ".join(notes))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="capacities 100 and 200 only")
    ap.add_argument("--skip-verify", action="store_true", help="leave out `lifedet verify`")
    ap.add_argument("--capacities", type=int, nargs="+", default=None)
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    caps = args.capacities or ([100, 200] if args.quick else [100, 200, 400, 800])
    from lifedet import mission as M

    base = M.load()
    print(f"scaling benchmark: default mission at capacities {caps} (uses scaled), λ = 0.72, "
          f"{args.episodes} × {args.steps} rollouts, {'no verify' if args.skip_verify else 'default specs'}; "
          f"{os.cpu_count()} CPUs, python {sys.version.split()[0]}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="lifedet-scaling-") as tmp:
        if not args.skip_verify:  # untimed: compiles the verifier's native kernel, warms the disk
            t = time.perf_counter()
            w = Path(tmp) / "warmup"
            w.mkdir()
            (w / "mission.toml").write_text(base.text)
            run_step(["solve", "--mission", str(w / "mission.toml"), "--precision", "1e-2", "-o",
                      str(w / "p.npz"), "--quiet"], _env(Path(tmp) / "cache"))
            run_step(["verify", str(w / "p.npz"), "--json"], _env(Path(tmp) / "cache"))
            print(f"  warm-up (untimed): {time.perf_counter() - t:.1f} s", flush=True)
        for cap in caps:
            t = time.perf_counter()
            rows.append(measure(cap, scaled_mission_text(base, cap), Path(tmp), args))
            print(f"  capacity {cap}: done in {time.perf_counter() - t:.1f} s", flush=True)
    report(rows, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
