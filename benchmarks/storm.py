"""Benchmark of Storm's second opinion (`lifedet verify --second-opinion storm`, issue 21).

1. On the committed λ = 0.72 and λ = 0.935 policies (`reports/policies/`), in the same run and
   each in a fresh process (warm model cache): `lifedet verify POLICY` alone and with
   `--second-opinion storm` — wall time and peak RSS of both, and Storm's part of the second
   run as the command reports it (export to Storm, Storm's model checking, per quantity).
2. The largest abstraction Storm takes on this machine: the λ = 0.935 closed loop with the
   grid refined k = 0, 1, 2, … times (cell spacing halved each time), the two heaviest
   quantities of the default specs — P(wrong first declaration) from every sample start
   (unbounded: sound value iteration) and P(a declaration within 200 steps) (bounded: 399
   Storm steps) — our iteration and Storm on each, in a fresh process whose address space is
   capped (`--max-gib`), until one fails or exceeds `--max-seconds`.

    python benchmarks/storm.py [--lambdas 0.72 0.935] [--max-refine 4] [--max-gib 6] [--max-seconds 900]
                               [--skip-largest]

Needs the `storm` extra (stormpy). Other work on this 2-core machine slows every number: the
load average is printed first.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# keep this folder off the path so that `import verify` finds the package, not verify.py here
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

ROOT = Path(__file__).resolve().parent.parent

_VERIFY = ("import json, resource, sys, time\n"
           "t = time.perf_counter()\n"
           "from lifedet.cli import main\n"
           "rc = main(sys.argv[1:])\n"
           "print('BENCH', json.dumps({'rc': int(rc), 'inner_s': time.perf_counter() - t,\n"
           "      'rss_kib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}), file=sys.stderr)\n")

_LARGEST = r'''
import json, resource, sys, time
k, policy, cap = int(sys.argv[1]), sys.argv[2], float(sys.argv[3])
if cap > 0:
    resource.setrlimit(resource.RLIMIT_AS, (int(cap * 2**30), int(cap * 2**30)))
from dataclasses import replace
from lifedet.policy import AlphaVectorPolicy, rebuild_model
from verify import properties as P, storm
from verify.specs import load_specs
from verify.subject import Subject
pol = AlphaVectorPolicy.load(policy)
mission, model = rebuild_model(pol, policy)
props = {p.id: p for p in load_specs()}
s = Subject(model, pol, mission, thresholds=P.thresholds_of(props.values()))
out = {"k": k}
t = time.perf_counter()
part, ab, active, starts = s.closed_loop(props["misclassification-5pct-resets"].scope, k)
out.update(cells=int(part.n_cells), reachable=int(active.sum()), hyperedges=int(ab.n_hyperedges),
           build_s=time.perf_counter() - t)
rows = []
for pid, fn in (("misclassification-5pct-resets", storm._misclassification), ("declares-within-200", storm._declares_within)):
    t = time.perf_counter()
    q = replace(fn(s, props[pid], storm.Reported(None, None, {"refinements": k})), reported=None)
    ours = time.perf_counter() - t
    ex = storm.export(q)
    sv = storm.check(q, cache={storm._key(q, False): (q.graph, ex, {})})
    c = storm.compare(q, sv)
    rows.append({"id": pid, "ours_s": ours, "export_s": ex.seconds, "storm_s": sv.seconds, "states": ex.n_states,
                 "transitions": ex.n_transitions, "agree": c.agree})
    del ex, sv, c
out["rows"] = rows
out["rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print("LARGEST", json.dumps(out))
'''


def _run(code: str, args: list[str], timeout: float | None = None) -> tuple[dict | None, float, str]:
    """(the child's BENCH/LARGEST record or None, wall s, the tail of stderr on failure)."""
    t = time.perf_counter()
    try:
        r = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                           timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return None, time.perf_counter() - t, f"over {timeout:g} s"
    wall = time.perf_counter() - t
    for stream in (r.stderr, r.stdout):
        for line in stream.splitlines():
            if line.startswith(("BENCH ", "LARGEST ")):
                return json.loads(line.split(" ", 1)[1]), wall, ""
    return None, wall, (r.stderr or r.stdout).strip().splitlines()[-1:][0] if (r.stderr or r.stdout).strip() else f"exit {r.returncode}"


def verify_pair(policy: Path, work: Path) -> None:
    """`lifedet verify` alone and with the second opinion, each in a fresh process."""
    _run(_VERIFY, ["verify", str(policy), "--json-out", str(work / "warm.json")])  # warm the caches
    base, w0, err0 = _run(_VERIFY, ["verify", str(policy), "--json-out", str(work / "alone.json")])
    so, w1, err1 = _run(_VERIFY, ["verify", str(policy), "--second-opinion", "storm",
                                  "--json-out", str(work / "storm.json")])
    if base is None or so is None:
        print(f"  failed: {err0 or err1}")
        return
    rep = json.loads((work / "storm.json").read_text())
    op = rep["second_opinion"]
    export = sum(r["seconds"]["export"] for r in op["rows"])
    check = sum(r["seconds"]["storm"] for r in op["rows"])
    big = max(op["rows"], key=lambda r: r["model"]["transitions"])
    print(f"  lifedet verify                       {w0:7.2f} s  peak {base['rss_kib'] / 1024:6.0f} MiB  exit {base['rc']}")
    print(f"  lifedet verify --second-opinion storm {w1:6.2f} s  peak {so['rss_kib'] / 1024:6.0f} MiB  exit {so['rc']}"
          f"  ({'all agree' if op['agree'] else 'DISAGREES: ' + ', '.join(op['disagreements'])})")
    print(f"  Storm's part {rep['timing']['second_opinion_s']:.2f} s for {len(op['rows'])} quantities: "
          f"export {export:.2f} s, Storm {check:.2f} s (a model shared by several quantities is exported and "
          f"checked once); largest model {big['model']['states']:,} states, {big['model']['transitions']:,} "
          f"transitions ({big['id']})")
    slow = sorted(op["rows"], key=lambda r: -(r["seconds"]["export"] + r["seconds"]["storm"]))[:3]
    print("  slowest: " + "; ".join(f"{r['id']} {r['seconds']['export'] + r['seconds']['storm']:.2f} s "
                                    f"({r['storm']['method']})" for r in slow))


def largest(policy: Path, max_refine: int, cap: float, max_seconds: float) -> None:
    print(f"largest abstraction Storm takes (λ 0.935 closed loop, grid refined k times; address space "
          f"capped at {cap:g} GiB, {max_seconds:g} s per size):")
    print("  (build: our abstraction; ours: our interval iteration of the quantity; export: to Storm's "
          "format and into Storm; Storm: its model checking, minimum and maximum)")
    print(f"  {'k':>2} {'cells':>9} {'reachable':>9} {'hyperedges':>10} {'build s':>7} {'quantity':<30} "
          f"{'states':>9} {'transitions':>11} {'ours s':>7} {'export s':>8} {'Storm s':>8} {'peak MiB':>8}")
    best = None
    for k in range(max_refine + 1):
        rec, wall, err = _run(_LARGEST, [str(k), str(policy), str(cap)], timeout=max_seconds)
        if rec is None:
            print(f"  {k:>2} failed after {wall:.0f} s: {err}")
            break
        for r in rec["rows"]:
            print(f"  {k:>2} {rec['cells']:>9,} {rec['reachable']:>9,} {rec['hyperedges']:>10,} "
                  f"{rec['build_s']:>7.2f} {r['id']:<30} "
                  f"{r['states']:>9,} {r['transitions']:>11,} {r['ours_s']:>7.2f} {r['export_s']:>8.2f} "
                  f"{r['storm_s']:>8.2f} {rec['rss_mib']:>8.0f}" + ("" if r["agree"] else "  DISAGREES"))
        best = rec
    if best is not None:
        t = max(r["transitions"] for r in best["rows"])
        print(f"  largest taken: k = {best['k']}, {t:,} transitions, peak {best['rss_mib']:.0f} MiB")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--lambdas", nargs="+", default=["0.72", "0.935"])
    ap.add_argument("--max-refine", type=int, default=4)
    ap.add_argument("--max-gib", type=float, default=6.0, help="address-space cap of each largest-model run")
    ap.add_argument("--max-seconds", type=float, default=900.0)
    ap.add_argument("--skip-largest", action="store_true")
    args = ap.parse_args()
    try:
        import stormpy  # noqa: F401
    except ImportError:
        print("needs stormpy: pip install 'lifedet[storm]'", file=sys.stderr)
        return 2
    print(f"load average {os.getloadavg()[0]:.2f} (other work on the machine slows every number)")
    work = Path(tempfile.mkdtemp(prefix="lifedet-bench-storm-"))
    for lam in args.lambdas:
        policy = ROOT / "reports" / "policies" / f"orbilander-lambda-{lam}.npz"
        print(f"λ = {lam} ({policy.relative_to(ROOT)}):")
        verify_pair(policy, work)
    if not args.skip_largest:
        largest(ROOT / "reports" / "policies" / "orbilander-lambda-0.935.npz", args.max_refine, args.max_gib,
                args.max_seconds)
    print(f"(benchmark process peak {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
