"""Rollouts of a policy or the ConOps against a test network, in the paper's protocol.

`rollout` advances N episodes × T steps together as numpy arrays, every random draw from one
seeded generator (a (slots × N) block of uniforms per step, each episode using its own column):
an empty chamber at the prior; after a declaration the sample is reset in place (same volume,
new life state from the prior, prior belief). The belief is updated in log-odds with the
*planning* model's likelihoods (`lifedet.belief.update`); an outcome of zero probability under
the current belief follows the mission's zero-likelihood rule and is counted. The outcomes come
from the environment's sampler (`lifedet.testnet`), the accumulation from its kernel (which may
differ from the model's: off-nominal fallout with the policy kept fixed).
`rollout_reference` is a plain per-episode loop over the same random stream; the two must agree
exactly. Metrics of a run: `lifedet.metrics`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lifedet import belief as B
from lifedet.errors import InputError
from lifedet.metrics import Metrics, metrics
from lifedet.model import AccumulationKernel, ActionKind, Model, accumulation_kernel
from lifedet.observed import ProductKernel
from lifedet.testnet import cdf_rows, check_compatible, draw_rows, model_tables, network_sampler

SIM_VERSION = "2"  # part of every cache key: bump when the random stream or a metric changes
SLOT_VOLUME, SLOT_LIFE, SLOT_NODES = 0, 1, 2  # rows of the per-step block of uniforms


# ---------------------------------------------------------------------------------------------
# the environment


@dataclass(frozen=True)
class Environment:
    """What a rollout runs against. The planning `model` gives the dynamics (uses,
    informativeness, rewards) and the likelihoods of the belief update; the `sampler` gives the
    outcomes (the truth); `acc_kernel` the accumulation, which may differ from the model's
    (off-nominal fallout with the policy kept fixed), drawn by inverse CDF within a row."""

    model: Model
    sampler: Any  # OutcomeSampler
    acc_kernel: AccumulationKernel | ProductKernel = field(repr=False)  # P(x' | x, accumulate)
    accumulation_rate: float | None
    llr: tuple[np.ndarray | None, ...] = field(repr=False)  # per action, planning model
    truth_cdf: np.ndarray = field(repr=False)  # cumulative P(hidden class), the truth's prior
    prior_b: float  # planning prior P(class 1): the belief after a reset, exactly
    prior_l: float  # its log-odds
    zero_likelihood: str  # the planning mission's rule (lifedet.belief)

    @property
    def n_slots(self) -> int:
        return SLOT_NODES + self.sampler.n_slots


def environment(model: Model, mission=None, *, truth=None, continuous: bool = False,
                accumulation_rate: float | None = None, sampler=None) -> Environment:
    """Assemble an Environment.

    `mission` is the planning mission (needed for the accumulation settings when
    `accumulation_rate` overrides the rate, and as the default truth); `truth` another mission
    whose network generates the outcomes; `sampler` overrides both (e.g. `model_tables`)."""
    if model.n_hidden != 2:
        raise InputError(f"{model.name}: rollouts need two hidden classes (log-odds beliefs, "
                         f"exact regions); this model has {model.n_hidden}")
    if truth is not None and truth.kind != "bayesnet":
        raise InputError(f"{truth.source}: a truth mission must be a bayesnet mission (a network "
                         f"to draw outcomes from); this one is {truth.kind}")
    if sampler is None:
        src = truth if truth is not None else mission
        if src is None or src.kind == "tabular":
            if continuous:
                raise InputError("a continuous test network needs a bayesnet mission (a network "
                                 "to draw from)")
            sampler = model_tables(model)
        else:
            sampler = network_sampler(src, continuous=continuous)
            check_compatible(model, src)
    kernel = model.acc_kernel
    if accumulation_rate is not None:
        if mission is None or mission.accumulation is None:
            raise InputError("an accumulation rate needs a bayesnet mission with accumulation")
        if not 0.0 < accumulation_rate <= 1.0:
            raise InputError(f"accumulation rate: expected a fraction of capacity in (0, 1], "
                             f"got {accumulation_rate}")
        acc = mission.accumulation
        kernel = accumulation_kernel(model.capacity, accumulation_rate, acc.sd_fraction, acc.kernel,
                                     acc.support_sd)
        if isinstance(model.acc_kernel, ProductKernel):  # the resources move as in the model
            kernel = ProductKernel(kernel, model.acc_kernel.rest, model.acc_kernel.rest_next)
    llr = tuple(None if o is None else B.log_likelihood_ratio(o) for o in model.obs)
    p = model.prior
    return Environment(model=model, sampler=sampler, acc_kernel=kernel,
                       accumulation_rate=accumulation_rate, llr=llr,
                       truth_cdf=cdf_rows(np.asarray(sampler.prior, dtype=float)),
                       prior_b=float(p[1]), prior_l=B.prior_logodds(p),  # as onboard
                       zero_likelihood=model.zero_likelihood)


# ---------------------------------------------------------------------------------------------
# controllers


@dataclass(frozen=True)
class PolicyController:
    """An alpha-vector policy, looked up through its exact action regions (no scan of vectors)."""

    policy: Any  # AlphaVectorPolicy
    label: str = "policy"

    def begin(self, n: int) -> None:
        return None

    def decide(self, state, x: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.policy.regions.actions(x, b)

    def scalar(self) -> "_ScalarPolicy":
        return _ScalarPolicy(self.policy.regions)


class _ScalarPolicy:
    def __init__(self, regions):
        self.regions = regions

    def act(self, x: int, b: float) -> int:
        return int(self.regions.actions(np.array([x]), np.array([b]))[0])


# ---------------------------------------------------------------------------------------------
# rollouts


@dataclass(frozen=True)
class Rollouts:
    """Per-episode counters of one run (arrays of length N unless said otherwise).

    `conf[n, d, y]`: declarations of class d when the sample's class was y; `conf_last` those made
    at the final step (the authors' loop never counts them); `discarded[n, y]`: accumulations
    while the current sample's class was y (the sample is thrown away); `zero_likelihood`:
    outcomes of probability 0 under the current belief (belief kept); `impossible`: outcomes of
    probability 0 under the true class in the planning model."""

    episodes: int
    steps: int
    seed: int
    conf: np.ndarray
    conf_last: np.ndarray
    discarded: np.ndarray
    zero_likelihood: np.ndarray
    impossible: np.ndarray
    informative_uses: np.ndarray
    reward: np.ndarray
    action_counts: np.ndarray  # (A,) over all episodes and steps
    steps_to_declare: int  # Σ over declarations of the steps since the previous one (or the start)
    volume_to_declare: int  # Σ over declarations of the volume consumed in that window
    action_names: tuple[str, ...] = ()
    trace: dict[str, np.ndarray] | None = field(default=None, repr=False)  # (T, N) each, optional
    # `[resources]` only (None without): samples lost to age, steps whose action lacked energy
    lost: np.ndarray | None = None
    starved: np.ndarray | None = None


def _new_trace(steps: int, n: int) -> dict[str, np.ndarray]:
    """Per step and episode: the action, and the volume, belief and true class it was taken at."""
    return {"action": np.zeros((steps, n), dtype=np.int64), "volume": np.zeros((steps, n), dtype=np.int64),
            "belief": np.zeros((steps, n)), "life": np.zeros((steps, n), dtype=np.int64),
            "outcome": np.full((steps, n), -1, dtype=np.int64)}  # -1: no informative outcome


def rollout(env: Environment, controller, *, episodes: int, steps: int, seed: int,
            trace: bool = False) -> Rollouts:
    """All episodes at once. One generator: first N uniforms for the initial life states, then
    per step a (slots × N) block; each episode reads only its own column. `trace` also records
    every step (T × N arrays; for tests and small runs)."""
    _check_size(episodes, steps)
    m = env.model
    N, A = episodes, m.n_actions
    rng = np.random.default_rng(seed)
    y = draw_rows(np.broadcast_to(env.truth_cdf, (N, len(env.truth_cdf))), rng.random(N))
    x = np.full(N, m.start_state, dtype=np.int64)
    lo = np.full(N, env.prior_l)
    b = np.full(N, env.prior_b)
    ny = m.n_hidden
    lost = np.zeros(N, dtype=np.int64)
    starved = np.zeros(N, dtype=np.int64)
    conf = np.zeros((N, ny, ny), dtype=np.int64)
    conf_last = np.zeros_like(conf)
    discarded = np.zeros((N, ny), dtype=np.int64)
    zero = np.zeros(N, dtype=np.int64)
    imposs = np.zeros(N, dtype=np.int64)
    info_uses = np.zeros(N, dtype=np.int64)
    reward = np.zeros(N)
    counts = np.zeros(A, dtype=np.int64)
    since_steps = np.zeros(N, dtype=np.int64)
    since_vol = np.zeros(N, dtype=np.int64)
    tot_steps = tot_vol = 0
    kind_of, decl_of = m.kind, m.declares
    vol_of = m.space.volume
    state = controller.begin(N)
    tr = _new_trace(steps, N) if trace else None
    for t in range(steps):
        a = np.asarray(controller.decide(state, x, b), dtype=np.int64)
        if tr is not None:
            tr["action"][t], tr["volume"][t], tr["belief"][t], tr["life"][t] = a, x, b, y
        u = rng.random((env.n_slots, N))
        reward += m.reward[a, x, y]
        counts += np.bincount(a, minlength=A)
        since_steps += 1
        kind = kind_of[a]
        if m.powered is not None:
            starved += ~m.powered[a, x]
        gone = np.flatnonzero(m.ends[a, x]) if m.ends is not None else np.zeros(0, dtype=np.int64)

        ins = np.flatnonzero(kind == ActionKind.INSTRUMENT)
        if len(ins):
            ai, xi = a[ins], x[ins]
            x_new = m.next_volume[ai, xi]
            since_vol[ins] += vol_of[xi] - vol_of[x_new]
            x[ins] = x_new
            inf = m.informative[ai, xi]
            for i in np.unique(ai[inf]):
                idx = ins[inf & (ai == i)]
                k = env.sampler.sample(int(i), y[idx], u[SLOT_NODES:, idx])
                if tr is not None:
                    tr["outcome"][t, idx] = k
                lo[idx], b[idx], z = B.update(lo[idx], b[idx], env.llr[i][k], env.zero_likelihood,
                                              env.prior_l, env.prior_b)
                zero[idx[z]] += 1
                imposs[idx[m.obs[i][k, y[idx]] == 0]] += 1
                info_uses[idx] += 1
        if len(gone):  # samples lost to age: a new sample, as after a declaration
            lost[gone] += 1
            y[gone] = draw_rows(np.broadcast_to(env.truth_cdf, (len(gone), ny)), u[SLOT_LIFE, gone])
            lo[gone], b[gone] = env.prior_l, env.prior_b

        acc = np.flatnonzero(kind == ActionKind.ACCUMULATE)
        if len(acc):
            discarded[acc, y[acc]] += 1
            x[acc] = env.acc_kernel.sample(x[acc], u[SLOT_VOLUME, acc])
            y[acc] = draw_rows(np.broadcast_to(env.truth_cdf, (len(acc), ny)), u[SLOT_LIFE, acc])
            lo[acc], b[acc] = env.prior_l, env.prior_b

        dec = np.flatnonzero(kind == ActionKind.DECLARE)
        if len(dec):
            d = decl_of[a[dec]]
            conf[dec, d, y[dec]] += 1
            if t == steps - 1:
                conf_last[dec, d, y[dec]] += 1
            tot_steps += int(since_steps[dec].sum())
            tot_vol += int(since_vol[dec].sum())
            since_steps[dec] = 0
            since_vol[dec] = 0
            x[dec] = m.next_volume[a[dec], x[dec]]  # the same volume; energy drawn, age 0
            y[dec] = draw_rows(np.broadcast_to(env.truth_cdf, (len(dec), ny)), u[SLOT_LIFE, dec])
            lo[dec], b[dec] = env.prior_l, env.prior_b
    return Rollouts(episodes=N, steps=steps, seed=seed, conf=conf, conf_last=conf_last,
                    discarded=discarded, zero_likelihood=zero, impossible=imposs,
                    informative_uses=info_uses, reward=reward, action_counts=counts,
                    steps_to_declare=tot_steps, volume_to_declare=tot_vol,
                    action_names=tuple(m.action_names), trace=tr,
                    lost=lost if m.ends is not None else None,
                    starved=starved if m.powered is not None else None)


def rollout_reference(env: Environment, controller, *, episodes: int, steps: int, seed: int,
                      trace: bool = False) -> Rollouts:
    """The same protocol as a plain loop, one episode after another, scalar arithmetic. It
    draws the same stream as `rollout` (all of it up front) so the two can be compared exactly."""
    _check_size(episodes, steps)
    m = env.model
    N, A, ny = episodes, m.n_actions, m.n_hidden
    rng = np.random.default_rng(seed)
    u0 = rng.random(N)
    blocks = np.stack([rng.random((env.n_slots, N)) for _ in range(steps)])  # (T, slots, N)
    conf = np.zeros((N, ny, ny), dtype=np.int64)
    conf_last = np.zeros_like(conf)
    discarded = np.zeros((N, ny), dtype=np.int64)
    zero = np.zeros(N, dtype=np.int64)
    imposs = np.zeros(N, dtype=np.int64)
    info_uses = np.zeros(N, dtype=np.int64)
    reward = np.zeros(N)
    counts = np.zeros(A, dtype=np.int64)
    tot_steps = tot_vol = 0
    lost = np.zeros(N, dtype=np.int64)
    starved = np.zeros(N, dtype=np.int64)
    vol_of = m.space.volume
    tr = _new_trace(steps, N) if trace else None

    def life(u: float) -> int:
        return int(np.searchsorted(env.truth_cdf, u, side="right"))

    for n in range(N):
        ctrl = controller.scalar()
        y, x, lo, b = life(u0[n]), m.start_state, env.prior_l, env.prior_b
        since_s = since_v = 0
        r = 0.0
        for t in range(steps):
            u = blocks[t, :, n]
            a = int(ctrl.act(x, b))
            if tr is not None:
                tr["action"][t, n], tr["volume"][t, n], tr["belief"][t, n], tr["life"][t, n] = a, x, b, y
            r = r + float(m.reward[a, x, y])
            counts[a] += 1
            since_s += 1
            kind = int(m.kind[a])
            if m.powered is not None and not m.powered[a, x]:
                starved[n] += 1
            if kind == ActionKind.INSTRUMENT:
                gone = m.ends_at(a, x)
                x_new = int(m.next_volume[a, x])
                since_v += int(vol_of[x] - vol_of[x_new])
                informative = bool(m.informative[a, x])
                x = x_new
                if informative:
                    k = env.sampler.sample_one(a, y, u[SLOT_NODES:])
                    if tr is not None:
                        tr["outcome"][t, n] = k
                    lo, b, z = B.update_one(lo, b, float(env.llr[a][k]), env.zero_likelihood,
                                            env.prior_l, env.prior_b)
                    zero[n] += z
                    if m.obs[a][k, y] == 0:
                        imposs[n] += 1
                    info_uses[n] += 1
                if gone:
                    lost[n] += 1
                    y, lo, b = life(u[SLOT_LIFE]), env.prior_l, env.prior_b
            elif kind == ActionKind.ACCUMULATE:
                discarded[n, y] += 1
                x = env.acc_kernel.sample_one(x, float(u[SLOT_VOLUME]))
                y, lo, b = life(u[SLOT_LIFE]), env.prior_l, env.prior_b
            else:
                d = int(m.declares[a])
                conf[n, d, y] += 1
                if t == steps - 1:
                    conf_last[n, d, y] += 1
                tot_steps += since_s
                tot_vol += since_v
                since_s = since_v = 0
                x = int(m.next_volume[a, x])
                y, lo, b = life(u[SLOT_LIFE]), env.prior_l, env.prior_b
        reward[n] = r
    return Rollouts(episodes=N, steps=steps, seed=seed, conf=conf, conf_last=conf_last,
                    discarded=discarded, zero_likelihood=zero, impossible=imposs,
                    informative_uses=info_uses, reward=reward, action_counts=counts,
                    steps_to_declare=tot_steps, volume_to_declare=tot_vol,
                    action_names=tuple(m.action_names), trace=tr,
                    lost=lost if m.ends is not None else None,
                    starved=starved if m.powered is not None else None)


def _check_size(episodes: int, steps: int) -> None:
    if not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise InputError(f"episodes: expected a positive integer, got {episodes!r}")
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise InputError(f"steps: expected a positive integer, got {steps!r}")


def simulate(env: Environment, controller, *, episodes: int = 10_000, steps: int = 200,
             seed: int = 0) -> Metrics:
    """Roll out and summarise (the default sizes are the paper's)."""
    return metrics(rollout(env, controller, episodes=episodes, steps=steps, seed=seed))
