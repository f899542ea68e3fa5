"""Benchmark of the generated C executor (`lifedet export-executor`) on the default mission's
λ = 0.72 and λ = 0.935 policies: bytes of code and tables, and the cost of one decision (action
lookup + belief update), against the Python executors measured in the same run.

The decisions are a trace of closed-loop rollouts (lifedet.simulate, 2,000 episodes × 200
steps): volume, belief and outcome of every step. The C side is a small benchmark program
compiled with the checker's flags (`cc -std=c99 -O2 ...`) that reads the trace (hexadecimal
floats on stdin) and times, over many passes, the lookup alone, the update alone and both.
The Python baselines, timed on the same decisions: `lifedet.policy.execute` (the pure-Python
argmax over the volume's alpha vectors) with `lifedet.belief.update_one`; the numpy regions
lookup `Regions.actions` called per decision; and the same, vectorised over the whole trace
(amortised per decision). Printed as ns per decision and as ratios Python / C, and the time
`lifedet check-executor` takes for each module (its text comparison and the whole proof).

    python benchmarks/executor.py [--policy FILE ...] [--episodes 2000] [--cc cc]
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lifedet.policy import open_policy

# this folder holds verify.py: keep it off the path so `import verify` finds the package
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]

BENCH_C = r"""/* lifedet executor benchmark: reads "x l k" lines (hex floats), times the executor */
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "PREFIXexecutor.h"

static double seconds(void) { return (double)clock() / (double)CLOCKS_PER_SEC; }

int main(int argc, char **argv)
{
    long n = 0, cap = 1024, i, r, passes;
    int *xs = malloc((size_t)cap * sizeof *xs), *ks = malloc((size_t)cap * sizeof *ks), *as;
    double *ls = malloc((size_t)cap * sizeof *ls), t0, t_look, t_upd, t_both, l, sum = 0.0;
    long acts = 0;
    char line[256];
    if (argc != 2 || !xs || !ks || !ls)
        return 2;
    passes = atol(argv[1]);
    while (fgets(line, sizeof line, stdin)) {
        char *p;
        if (n == cap) {
            cap *= 2;
            xs = realloc(xs, (size_t)cap * sizeof *xs);
            ks = realloc(ks, (size_t)cap * sizeof *ks);
            ls = realloc(ls, (size_t)cap * sizeof *ls);
            if (!xs || !ks || !ls)
                return 2;
        }
        xs[n] = (int)strtol(line, &p, 10);
        ls[n] = strtod(p, &p);
        ks[n] = (int)strtol(p, &p, 10);
        n++;
    }
    as = malloc((size_t)(n ? n : 1) * sizeof *as);
    if (!as)
        return 2;
    for (i = 0; i < n; i++)
        as[i] = PREFIXaction(xs[i], ls[i]);

    t0 = seconds();
    for (r = 0; r < passes; r++)
        for (i = 0; i < n; i++)
            acts += PREFIXaction(xs[i], ls[i]);
    t_look = seconds() - t0;

    t0 = seconds();
    for (r = 0; r < passes; r++)
        for (i = 0; i < n; i++) {
            l = ls[i];
            acts += PREFIXupdate(as[i], xs[i], ks[i], &l);
            sum += l;
        }
    t_upd = seconds() - t0;

    t0 = seconds();
    for (r = 0; r < passes; r++)
        for (i = 0; i < n; i++) {
            int a = PREFIXaction(xs[i], ls[i]);
            l = ls[i];
            acts += PREFIXupdate(a, xs[i], ks[i], &l);
            sum += l;
        }
    t_both = seconds() - t0;

    printf("%ld %ld %.9e %.9e %.9e %ld %g\n", n, passes, t_look, t_upd, t_both, acts, sum);
    return 0;
}
"""


def solve(lam: float, out: Path) -> Path:
    from lifedet import mission as M
    from lifedet import solvers
    from lifedet.model import build_model

    mission = M.load().with_overrides(lam=lam)
    model = build_model(mission)
    sol = solvers.run(model, "sarsop", precision=1e-6, timeout=120)
    path = out / f"policy-{lam}.npz"
    sol.to_policy(model, mission).save(path)
    return path


def sizes(cc: str, files, tables, tmp: Path) -> dict[str, int]:
    """Object sections of the module (-O2) and the table bytes by part (from the tables)."""
    obj = tmp / f"{files.prefix}executor.o"
    subprocess.run([cc, *FLAGS, "-c", str(files.source), "-I", str(files.directory), "-o", str(obj)], check=True)
    out = {"source_bytes": files.source.stat().st_size + files.header.stat().st_size}
    size = shutil.which("size")
    if size:
        text = subprocess.run([size, "-A", str(obj)], capture_output=True, text=True, check=True).stdout
        code = ro = 0
        for ln in text.splitlines():
            f = ln.split()
            if len(f) >= 2 and f[1].isdigit():
                if f[0].startswith(".text"):
                    code += int(f[1])
                elif f[0].startswith((".rodata", ".data")):
                    ro += int(f[1])
        out["code_bytes"], out["object_table_bytes"] = code, ro

    def isz(v: int) -> int:
        return 1 if v < 2 ** 8 else 2 if v < 2 ** 16 else 4

    P, A, X = len(tables.threshold), len(tables.action_names), tables.n_volumes
    K, G = int(tables.outcome_start[-1]), len(tables.group_llr)
    out["region_bytes"] = P * (8 + 2 * isz(A - 1)) + (X + 1) * isz(P)
    out["update_bytes"] = A * X + (A + 1) * isz(K) + (K + 1) * isz(G) + (G + 1) * 8 + A
    out["full_llr_table_bytes"] = K * 8  # what a table of one double per outcome would take
    out["entries"], out["outcomes"], out["groups"] = P, K, G
    return out


def trace(policy, model, mission, episodes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, l, b, k) of every step of closed-loop rollouts of the policy."""
    from lifedet import belief as B
    from lifedet.simulate import PolicyController, environment, rollout

    env = environment(model, mission)
    r = rollout(env, PolicyController(policy), episodes=episodes, steps=200, seed=0, trace=True)
    tr = r.trace
    x, b, k = tr["volume"].ravel(), tr["belief"].ravel(), tr["outcome"].ravel()
    with np.errstate(divide="ignore"):
        l = np.asarray(B.logit(b), dtype=float)
    return x, l, b, np.maximum(k, 0)


def c_cost(cc: str, files, x, l, k, tmp: Path) -> tuple[float, float, float]:
    src = tmp / "bench.c"
    src.write_text(BENCH_C.replace("PREFIX", files.prefix), encoding="utf-8")
    exe = tmp / "bench"
    subprocess.run([cc, *FLAGS, "-I", str(files.directory), str(src), str(files.source), "-o", str(exe)],
                   check=True)
    text = "".join(f"{xi} {li.hex()} {ki}\n" for xi, li, ki in zip(x.tolist(), l.tolist(), k.tolist()))
    passes = max(1, 20_000_000 // len(x))
    out = subprocess.run([str(exe), str(passes)], input=text, capture_output=True, text=True, check=True).stdout
    f = out.split()
    n, p = int(f[0]), int(f[1])
    per = 1e9 / (n * p)
    return float(f[2]) * per, float(f[3]) * per, float(f[4]) * per


def python_cost(policy, model, x, l, b, k, n: int) -> dict[str, float]:
    """ns per decision of the Python executors on the first n decisions."""
    from lifedet import belief as B
    from lifedet.model import ActionKind
    from lifedet.policy import execute

    x, l, b, k = x[:n], l[:n], b[:n], k[:n]
    reg = policy.regions
    prior_l, prior_b = B.prior_logodds(model.prior), float(model.prior[1])
    llr = [B.log_likelihood_ratio(o) if model.kind[a] == ActionKind.INSTRUMENT else None
           for a, o in enumerate(model.obs)]
    rule = model.zero_likelihood
    per_vol = [(policy.alpha[s:e].tolist(), policy.action[s:e].tolist())
               for s, e in zip(policy.start[:-1], policy.start[1:])]
    kind, info = model.kind.tolist(), model.informative.tolist()

    def upd(a: int, xi: int, ki: int, li: float, bi: float) -> float:
        if kind[a] != ActionKind.INSTRUMENT:
            return prior_l
        if not info[a][xi]:
            return li
        return B.update_one(li, bi, float(llr[a][ki]), rule, prior_l, prior_b)[0]

    xs, ls, bs, ks = x.tolist(), l.tolist(), b.tolist(), k.tolist()
    t = time.perf_counter()
    for xi, li, bi, ki in zip(xs, ls, bs, ks):
        al, ac = per_vol[xi]
        upd(execute(al, ac, [1.0 - bi, bi]), xi, ki, li, bi)
    t_exec = (time.perf_counter() - t) / n * 1e9
    t = time.perf_counter()
    for xi, li, bi, ki in zip(xs, ls, bs, ks):
        a = int(reg.actions(np.array([xi]), np.array([bi]))[0])
        upd(a, xi, ki, li, bi)
    t_np1 = (time.perf_counter() - t) / n * 1e9
    t = time.perf_counter()
    a = reg.actions(x, b)
    out = l.copy()
    for ai in np.unique(a):
        idx = np.flatnonzero(a == ai)
        if kind[ai] != ActionKind.INSTRUMENT:
            out[idx] = prior_l
            continue
        idx = idx[model.informative[ai, x[idx]]]
        out[idx] = B.update(l[idx], b[idx], llr[ai][k[idx]], rule, prior_l, prior_b)[0]
    t_vec = (time.perf_counter() - t) / n * 1e9
    return {"execute": t_exec, "numpy_one": t_np1, "numpy_batch": t_vec}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", nargs="*", default=None, help="policy files (default: solve λ = 0.72 and 0.935)")
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--python-decisions", type=int, default=20_000)
    ap.add_argument("--cc", default="cc")
    args = ap.parse_args()
    cc = shutil.which(args.cc)
    if cc is None:
        print(f"no C compiler '{args.cc}' on PATH", file=sys.stderr)
        return 2

    from lifedet.executor import build_tables, export_executor
    from verify.executor import check_executor

    tmp = Path(tempfile.mkdtemp(prefix="lifedet-bench-executor-"))
    paths = [Path(p) for p in args.policy] if args.policy else [solve(lam, tmp) for lam in (0.72, 0.935)]
    print(f"compiler: {subprocess.run([cc, '--version'], capture_output=True, text=True).stdout.splitlines()[0]}, "
          f"flags {' '.join(FLAGS)}")
    for path in paths:
        t = time.perf_counter()
        out = tmp / f"executor-{path.stem}"
        case = open_policy(path)
        files = export_executor(case, out)
        t_export = time.perf_counter() - t
        policy, mission, model = case.policy, case.mission, case.model
        tables = build_tables(policy, model, str(path))
        sz = sizes(cc, files, tables, tmp)
        x, l, b, k = trace(policy, model, mission, args.episodes)
        c_look, c_upd, c_both = c_cost(cc, files, x, l, k, tmp)
        py = python_cost(policy, model, x, l, b, k, min(args.python_decisions, len(x)))
        lam = case.lam
        print(f"\n{path.name} (λ = {lam}): {len(policy.alpha)} alpha vectors, {sz['entries']} region entries "
              f"(after merging same-action regions), {sz['outcomes']} outcomes in {sz['groups']} LLR groups; "
              f"export {t_export:.2f} s")
        print(f"  source {sz['source_bytes']:,} bytes (.h + .c); object (-O2): code {sz.get('code_bytes', '?'):,} "
              f"bytes, tables {sz.get('object_table_bytes', '?'):,} bytes "
              f"(regions {sz['region_bytes']:,}, update {sz['update_bytes']:,}; a full table of one double "
              f"per outcome would be {sz['full_llr_table_bytes']:,})")
        print(f"  per decision over {len(x):,} decisions: C lookup {c_look:.1f} ns, update {c_upd:.1f} ns, "
              f"lookup + update {c_both:.1f} ns")
        chk = check_executor(out, case, cc=cc)
        print(f"  check-executor: {'EQUAL' if chk.ok else 'DIFFERENT'}; text identical to the generator's "
              f"({chk.code_lines:,} lines) in {chk.text_seconds:.2f} s, then {chk.action_queries:,} action and "
              f"{chk.update_queries:,} update queries compiled; {chk.seconds:.1f} s in all")
        for name, label in (("execute", "lifedet.policy.execute + belief.update_one"),
                            ("numpy_one", "Regions.actions per decision + belief.update_one"),
                            ("numpy_batch", "Regions.actions + belief.update, vectorised over the trace")):
            print(f"  Python {label}: {py[name]:,.0f} ns per decision = {py[name] / c_both:,.0f} × the C executor")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
