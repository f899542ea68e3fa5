"""Rollout benchmark: steps per second of the vectorised engine, and its ratio to the plain
per-episode reference loop, both measured in this run.

    python benchmarks/simulate.py [--episodes 10000] [--steps 200] [--subset 100]

One policy (SARSOP, λ = 0.72, default mission) and the two ConOps variants, each rolled out for
N × T steps with the consistent test network and with the authors' test network. The
reference loop (`rollout_reference`, scalar arithmetic, one episode after another) is timed on
`--subset` episodes and extrapolated linearly to N (its cost is per episode-step); it is also
checked to give exactly the vectorised engine's counters on that subset. Target (issue 3):
10,000 × 200 rollouts of one policy in ≤ 3 s wall.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from lifedet import mission as M
from lifedet import simulate as S
from lifedet import solvers
from lifedet.conops import conops
from lifedet.model import build_model


def best_of(fn, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--subset", type=int, default=100, help="episodes for the reference loop")
    args = ap.parse_args()
    N, T, n = args.episodes, args.steps, args.subset

    t0 = time.perf_counter()
    mission = M.load().with_overrides(lam=0.72)
    model = build_model(mission)
    policy = solvers.run(model, "sarsop", precision=1e-6).to_policy(model, mission)
    testnet = M.load("orbilander-authors-testnet")
    print(f"setup (model, SARSOP λ = 0.72 to 1e-6): {time.perf_counter() - t0:.2f} s; "
          f"{N} episodes × {T} steps = {N * T:,} episode-steps per run\n")
    print(f"{'controller':<26} {'test network':<22} {'vectorised s':>12} {'steps/s':>12} "
          f"{'reference s (extrap.)':>22} {'ratio':>8}  exact")
    for truth_name, truth in (("own CPDs", None), ("authors' test network", testnet)):
        env = S.environment(model, mission, truth=truth)
        for name, ctrl in (("SARSOP λ = 0.72", S.PolicyController(policy)),
                           ("ConOps Algorithm 1", conops(model, "algorithm1")),
                           ("ConOps authors' code", conops(model, "authors"))):
            vec = best_of(lambda: S.rollout(env, ctrl, episodes=N, steps=T, seed=0))
            t1 = time.perf_counter()
            ref = S.rollout_reference(env, ctrl, episodes=n, steps=T, seed=1)
            ref_s = (time.perf_counter() - t1) * N / n
            small = S.rollout(env, ctrl, episodes=n, steps=T, seed=1)
            exact = all(np.array_equal(getattr(ref, f), getattr(small, f))
                        for f in ("conf", "conf_last", "discarded", "zero_likelihood", "reward"))
            print(f"{name:<26} {truth_name:<22} {vec:12.3f} {N * T / vec:12.3e} {ref_s:22.1f} "
                  f"{ref_s / vec:7.0f}×  {'yes' if exact else 'NO'}")
    print("\ntarget: ≤ 3 s wall for 10,000 × 200 rollouts of one policy")


if __name__ == "__main__":
    main()
