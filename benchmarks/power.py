"""On-board resources (issue 22): solve and verify the shipped `orbilander-power` mission, and
how both grow with the number of energy levels and the age limit.

    python benchmarks/power.py [--quick]

Every number is measured in this run. The baseline is the default mission (volume only) solved
and verified the same way; the growth table varies the battery capacity (energy levels) and the
maximum sample age of orbilander-power, and prints the fitted exponent of time against the
number of observed states (1 = linear). Targets (issue 22): solve to root gap 1e-3 ≤ 30 s,
`verify` with specs/orbilander-power/ ≤ 60 s and ≤ 2 GB (peak RSS of the verify step).
`--quick`: the shipped mission only, no growth table.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# keep this folder off the path so that `import verify` finds the package, not verify.py here
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from lifedet import mission as M  # noqa: E402
from lifedet.tomlsource import set_value  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs" / "orbilander-power"


_CHILD = ("import resource, sys; from lifedet.cli import main; rc = main(sys.argv[1:]); "
          "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr); sys.exit(rc)")


def run(cmd: list[str]) -> tuple[float, int, int]:
    """(seconds, exit code, peak RSS in MiB) of one CLI command in its own process."""
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", _CHILD, *cmd], capture_output=True, text=True)
    dt = time.perf_counter() - t0
    lines = p.stderr.strip().splitlines()
    return dt, p.returncode, int(lines[-1]) // 1024 if lines and lines[-1].isdigit() else -1


def solve_verify(mission_file: Path, specs: Path, out: Path) -> dict:
    ts, rcs, _ = run(["solve", "--mission", str(mission_file), "--precision", "1e-3", "-o", str(out)])
    tv, rcv, mem = run(["verify", str(out), str(specs)])
    return {"solve_s": ts, "solve_rc": rcs, "verify_s": tv, "verify_rc": rcv, "verify_mib": mem}


def variant(text: str, capacity: int, max_age: int) -> str:
    text = set_value(text, ("resources", "energy"), "capacity", capacity)
    text = set_value(text, ("resources", "energy"), "initial", capacity)
    return set_value(text, ("resources", "sample_age"), "max_age", max_age)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="the shipped mission only")
    args = ap.parse_args()
    power = M.load("orbilander-power")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        base = solve_verify(M.default_path(), ROOT / "specs", d / "base.npz")
        shipped = solve_verify(M.mission_path("orbilander-power"), SPECS, d / "power.npz")
        print(f"{'mission':>18} {'states':>7} {'solve s':>8} {'ratio':>6} {'verify s':>9} {'ratio':>6} "
              f"{'verify MiB':>10} {'exit':>5}")
        print(f"{'orbilander':>18} {101:7d} {base['solve_s']:8.2f} {1:6.1f} {base['verify_s']:9.2f} "
              f"{1:6.1f} {base['verify_mib']:10d} {base['verify_rc']:5d}")
        ok = shipped["solve_s"] <= 30 and shipped["verify_s"] <= 60 and shipped["verify_mib"] <= 2048
        print(f"{'orbilander-power':>18} {power.n_states:7d} {shipped['solve_s']:8.2f} "
              f"{shipped['solve_s'] / base['solve_s']:6.1f} {shipped['verify_s']:9.2f} "
              f"{shipped['verify_s'] / base['verify_s']:6.1f} {shipped['verify_mib']:10d} "
              f"{shipped['verify_rc']:5d}   targets (30 s, 60 s, 2 GB): {'met' if ok else 'MISSED'}")
        if args.quick:
            return
        print(f"\n{'energy levels':>13} {'max age':>7} {'states':>7} {'solve s':>8} {'verify s':>9} {'MiB':>6}")
        rows = []
        for cap, age in ((4, 6), (8, 6), (16, 6), (32, 6), (8, 3), (8, 12)):  # reserve stays 2
            f = d / f"v{cap}-{age}.toml"
            f.write_text(variant(power.text, cap, age))
            states = 101 * (cap + 1) * (age + 1)
            r = solve_verify(f, SPECS, d / f"v{cap}-{age}.npz")
            rows.append((states, r["solve_s"], r["verify_s"]))
            print(f"{cap + 1:13d} {age:7d} {states:7d} {r['solve_s']:8.2f} {r['verify_s']:9.2f} "
                  f"{r['verify_mib']:6d}", flush=True)
        n, ts, tv = (np.log([r[i] for r in rows]) for i in range(3))
        print(f"\ngrowth exponents against observed states: solve {np.polyfit(n, ts, 1)[0]:.2f}, "
              f"verify {np.polyfit(n, tv, 1)[0]:.2f} (1 = linear)")


if __name__ == "__main__":
    main()
