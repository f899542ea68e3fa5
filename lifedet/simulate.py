"""Rollouts of a policy or the ConOps against a test network, and the metrics of the paper.

Three parts, each a plain function of the previous one's data:

* **Test network** (`network_sampler`): draws an instrument's joint outcome node by node given the
  true life state, in topological order, each node from its CPD row for the values already drawn
  for its parents (o7 given o2, o8 given o4 and o5, ...). Intermediate nodes are re-drawn at
  every use, so repeated uses are i.i.d. given the life state, as in the model. By default the
  rows are the mission's own compiled CPDs, so the network is consistent with the model by
  construction (tests check this against the compiled joint likelihoods, not assume it). With
  `continuous=True` a node whose CPD came from a Beta or Gaussian is drawn from that continuous
  distribution and binned into equal-width bins (the authors' `observation_simulate`); drawing
  the bin with probability F(edge_k+1) − F(edge_k) is the same draw, so it is done that way.
  Another mission may serve as the truth (model mismatch), e.g. `orbilander-authors-testnet`.
* **Rollouts** (`rollout`): N episodes × T steps advanced together as numpy arrays, every random
  draw from one seeded generator (a (slots × N) block of uniforms per step, each episode using
  its own column), in the paper's protocol: an empty chamber at the prior; after a declaration
  the sample is reset in place (same volume, new life state from the prior, prior belief). The
  belief is updated in log-odds with the *planning* model's likelihoods; an outcome of zero
  probability under the current belief leaves it unchanged and is counted. `rollout_reference`
  is a plain per-episode loop over the same random stream; the two must agree exactly.
* **Metrics** (`metrics`): pooled FNR/FPR over declarations with 95 % Wilson intervals (the
  headline), the paper's metric as the authors' code computes it (reference-model.md §9.2–9.3),
  declarations per episode, steps and volume per declaration, zero-likelihood counts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from scipy import stats
from scipy.special import expit

from lifedet.errors import InputError
from lifedet.model import ActionKind, Model, accumulation_kernel, log_likelihood_ratio

SIM_VERSION = "2"  # part of every cache key: bump when the random stream or a metric changes
SLOT_VOLUME, SLOT_LIFE, SLOT_NODES = 0, 1, 2  # rows of the per-step block of uniforms
WILSON_Z = 1.959963984540054  # two-sided 95 %


# ---------------------------------------------------------------------------------------------
# categorical sampling by inverse CDF


def cdf_rows(p: np.ndarray) -> np.ndarray:
    """Cumulative rows (last axis) with every entry from the last positive bin on set to exactly
    1.0, so that for u in [0, 1) `#{j: cdf[j] <= u}` never selects a bin of probability 0 (not
    even through rounding of the cumulative sum)."""
    p = np.asarray(p, dtype=float)
    c = np.cumsum(p, axis=-1)
    last = p.shape[-1] - 1 - np.argmax((p > 0)[..., ::-1], axis=-1)
    c[np.arange(p.shape[-1]) >= last[..., None]] = 1.0
    return c


def draw_rows(cdf: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inverse-CDF draws, one per row: `cdf` (n, card) already gathered per draw, u (n,)."""
    return (u[:, None] >= cdf).sum(axis=1)


# ---------------------------------------------------------------------------------------------
# outcome samplers (the "truth")


class OutcomeSampler(Protocol):
    n_slots: int
    label: str

    def sample(self, i: int, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Outcome indices of instrument i for true classes y (n,), uniforms u (n_slots, n)."""

    def sample_one(self, i: int, y: int, u: np.ndarray) -> int:
        """The same draw for one episode (u: that episode's column), written as a plain loop."""


@dataclass(frozen=True)
class NodePlan:
    """One node to draw: its parents as positions in the instrument's draw list (−1 = the
    hidden class), their cardinalities, and CDF rows indexed by the C-order parent combination."""

    name: str
    parents: tuple[int, ...]
    pcards: tuple[int, ...]
    cdf: np.ndarray = field(repr=False)  # (prod(pcards), card)


@dataclass(frozen=True)
class InstrumentPlan:
    nodes: tuple[NodePlan, ...]  # topological order
    observed: tuple[int, ...]  # positions of the observed nodes, in the instrument's order
    strides: tuple[int, ...]  # C-order strides of the outcome index over the observed nodes


@dataclass(frozen=True)
class NetworkSampler:
    """Node-by-node ancestral sampler of every instrument's outcome given the life state."""

    label: str
    plans: tuple[InstrumentPlan | None, ...]  # per action; None for non-instruments
    prior: np.ndarray = field(repr=False)  # the truth's P(hidden class)
    continuous: bool = False

    @property
    def n_slots(self) -> int:
        return max((len(p.nodes) for p in self.plans if p is not None), default=1)

    def sample(self, i: int, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        plan = self.plans[i]
        vals: list[np.ndarray] = []
        for j, nd in enumerate(plan.nodes):
            cfg = np.zeros(len(y), dtype=np.int64)
            for pos, pc in zip(nd.parents, nd.pcards):
                cfg = cfg * pc + (y if pos < 0 else vals[pos])
            vals.append(draw_rows(nd.cdf[cfg], u[j]))
        k = np.zeros(len(y), dtype=np.int64)
        for pos, st in zip(plan.observed, plan.strides):
            k += vals[pos] * st
        return k

    def sample_one(self, i: int, y: int, u: np.ndarray) -> int:
        plan = self.plans[i]
        vals: list[int] = []
        for j, nd in enumerate(plan.nodes):
            cfg = 0
            for pos, pc in zip(nd.parents, nd.pcards):
                cfg = cfg * pc + (y if pos < 0 else vals[pos])
            vals.append(int(np.searchsorted(nd.cdf[cfg], u[j], side="right")))
        return sum(vals[pos] * st for pos, st in zip(plan.observed, plan.strides))


@dataclass(frozen=True)
class ModelTables:
    """Draws each joint outcome directly from the planning model's compiled tables obs[a][:, y]
    (one uniform per use). Not a test network: the independent reference that the node-by-node
    sampler is checked against, and the sampler for tabular missions (no network)."""

    label: str
    cdf: tuple[np.ndarray | None, ...] = field(repr=False)  # per action (K, n_y), per column
    prior: np.ndarray = field(repr=False)
    n_slots: int = 1

    def sample(self, i: int, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        k = np.zeros(len(y), dtype=np.int64)
        c = self.cdf[i]
        for cls in range(c.shape[1]):
            m = y == cls
            if m.any():
                k[m] = np.searchsorted(c[:, cls], u[0, m], side="right")
        return k

    def sample_one(self, i: int, y: int, u: np.ndarray) -> int:
        return int(np.searchsorted(self.cdf[i][:, y], u[0], side="right"))


def model_tables(model: Model) -> ModelTables:
    cdf = tuple(None if o is None else cdf_rows(np.asarray(o).T).T.copy() for o in model.obs)
    return ModelTables(label=f"{model.name} (compiled joint tables)", cdf=cdf,
                       prior=model.prior.copy())


def network_sampler(mission, continuous: bool = False) -> NetworkSampler:
    """The sampler of a bayesnet mission: its compiled CPDs, or with `continuous` the Beta /
    Gaussian each CPD came from, binned into equal-width bins."""
    if mission.kind != "bayesnet":
        raise InputError(f"{mission.source}: a test network needs a bayesnet mission, this one "
                         f"is {mission.kind}")
    hidden = mission.hidden_node
    plans: list[InstrumentPlan | None] = []
    for inst in mission.instruments:
        order = _ancestors_in_order(mission, inst.observes, hidden)
        pos = {n: j for j, n in enumerate(order)}
        nodes = []
        for n in order:
            node = mission.nodes[n]
            rows = _continuous_rows(mission, node) if continuous else node.cpd.reshape(-1, node.card)
            nodes.append(NodePlan(name=n, parents=tuple(-1 if q == hidden else pos[q]
                                                        for q in node.parents),
                                  pcards=tuple(mission.nodes[q].card for q in node.parents),
                                  cdf=cdf_rows(rows)))
        cards = [mission.nodes[o].card for o in inst.observes]
        strides = tuple(int(np.prod(cards[j + 1:])) for j in range(len(cards)))
        plans.append(InstrumentPlan(nodes=tuple(nodes), observed=tuple(pos[o] for o in inst.observes),
                                    strides=strides))
    n_other = 1 + len(mission.declarations)  # accumulate + declarations
    label = f"{mission.name} ({'continuous, equal-width bins' if continuous else 'compiled CPDs'})"
    return NetworkSampler(label=label, plans=tuple(plans) + (None,) * n_other,
                       prior=mission.prior.copy(), continuous=continuous)


def _ancestors_in_order(mission, observed: tuple[str, ...], hidden: str) -> list[str]:
    """The observed nodes and their ancestors (without the hidden node), parents first."""
    out: list[str] = []

    def visit(n: str) -> None:
        if n == hidden or n in out:
            return
        for q in mission.nodes[n].parents:
            visit(q)
        out.append(n)

    for o in observed:
        visit(o)
    return out


def _continuous_rows(mission, node) -> np.ndarray:
    """Per parent combination (C order), the bin probabilities of a continuous draw.

    `given` rows from a Beta or Gaussian are drawn continuously; a `product` of Betas is the
    Beta with the multiplied density (a = Σa − (m−1), b = Σb − (m−1)), of Gaussians the
    precision-weighted Gaussian — the densities whose point discretisation the model uses.
    `probs` / `weights` rows and explicit `table` CPDs have no continuous origin and are drawn
    from their discrete values."""
    card = node.card
    if node.form == "given":
        dists = _flatten(node.given, len(node.parents))
        return np.stack([_binned(d, node.domain, card) for d in dists])
    if node.form == "product":
        comps = [g for _, g in node.given]
        rows = []
        flat = node.cpd.reshape(-1, card)
        for r, combo in enumerate(np.ndindex(*[len(g) for g in comps])):
            ds = [comps[f][v] for f, v in enumerate(combo)]
            d = _product(ds)
            rows.append(flat[r] if d is None else _binned(d, node.domain, card))
        return np.stack(rows)
    return node.cpd.reshape(-1, card)


def _flatten(given: Any, depth: int) -> list:
    if depth == 1:
        return list(given)
    return [d for g in given for d in _flatten(g, depth - 1)]


def _product(ds: list):
    """The continuous density proportional to the product, or None if there is none."""
    from lifedet.mission import Dist

    fams = {d.family for d in ds}
    if fams == {"beta"}:
        m = len(ds)
        a = sum(d.params[0] for d in ds) - (m - 1)
        b = sum(d.params[1] for d in ds) - (m - 1)
        return Dist("beta", (a, b), ds[0].key) if a > 0 and b > 0 else None
    if fams == {"gaussian"}:
        prec = sum(1.0 / d.params[1] ** 2 for d in ds)
        mu = sum(d.params[0] / d.params[1] ** 2 for d in ds) / prec
        return Dist("gaussian", (mu, 1.0 / math.sqrt(prec)), ds[0].key)
    return None


def _binned(d, domain, card: int) -> np.ndarray:
    """P(bin k) of one continuous draw binned as bin = clamp(⌊(x − lo)/(hi − lo)·card⌋, 0, card−1):
    a Beta lives on [0, 1] (the authors' rule); a Gaussian's tails fall into the end bins."""
    if d.family == "probs":
        return np.asarray(d.params, dtype=float)
    if d.family == "weights":
        w = np.asarray(d.params, dtype=float)
        return w / w.sum()
    if d.family == "beta":
        edges = stats.beta.cdf(np.linspace(0.0, 1.0, card + 1), *d.params)
    else:
        inner = stats.norm.cdf(np.linspace(domain.lo, domain.hi, card + 1)[1:-1], *d.params)
        edges = np.concatenate(([0.0], inner, [1.0]))
    edges[0], edges[-1] = 0.0, 1.0
    return np.diff(edges)


# ---------------------------------------------------------------------------------------------
# the environment


@dataclass(frozen=True)
class Environment:
    """What a rollout runs against. The planning `model` gives the dynamics (uses,
    informativeness, rewards) and the likelihoods of the belief update; the `sampler` gives the
    outcomes (the truth); `acc_cdf` the accumulation, which may differ from the model's
    (off-nominal fallout with the policy kept fixed)."""

    model: Model
    sampler: Any  # OutcomeSampler
    acc_cdf: np.ndarray = field(repr=False)  # (X, X) cumulative P(x' | x, accumulate)
    accumulation_rate: float | None
    llr: tuple[np.ndarray | None, ...] = field(repr=False)  # per action, planning model
    truth_cdf: np.ndarray = field(repr=False)  # cumulative P(hidden class), the truth's prior
    prior_b: float  # planning prior P(class 1): the belief after a reset, exactly
    prior_l: float  # its log-odds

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
                raise InputError("--continuous needs a bayesnet mission (a network to draw from)")
            sampler = model_tables(model)
        else:
            sampler = network_sampler(src, continuous=continuous)
            check_compatible(model, src)
    kernel = model.acc_kernel
    if accumulation_rate is not None:
        if mission is None or mission.accumulation is None:
            raise InputError("--accumulation-rate needs a bayesnet mission with accumulation")
        if not 0.0 < accumulation_rate <= 1.0:
            raise InputError(f"--accumulation-rate: expected a fraction of capacity in (0, 1], "
                             f"got {accumulation_rate}")
        acc = mission.accumulation
        kernel = accumulation_kernel(model.capacity, accumulation_rate, acc.sd_fraction, acc.kernel)
    llr = tuple(None if o is None else log_likelihood_ratio(np.asarray(o)) for o in model.obs)
    p = model.prior
    return Environment(model=model, sampler=sampler, acc_cdf=cdf_rows(kernel),
                       accumulation_rate=accumulation_rate, llr=llr,
                       truth_cdf=cdf_rows(np.asarray(sampler.prior, dtype=float)),
                       prior_b=float(p[1]), prior_l=float(np.log(p[1]) - np.log(p[0])))


def check_compatible(model: Model, truth) -> None:
    """A truth mission must produce the planning model's outcomes: same instruments observing
    the same nodes with the same cardinalities."""
    from lifedet.bayesnet import outcome_cards

    insts = truth.instruments
    if len(insts) != len(model.instruments):
        raise InputError(f"{truth.source}: the truth has {len(insts)} instruments, the planning "
                         f"model {len(model.instruments)}")
    for i, inst in enumerate(insts):
        if tuple(inst.observes) != tuple(model.obs_nodes[i]) or \
                tuple(outcome_cards(truth, i)) != tuple(model.obs_cards[i]):
            raise InputError(
                f"{truth.source}: instrument {i} ({inst.name}) observes {list(inst.observes)} with "
                f"cardinalities {list(outcome_cards(truth, i))}; the planning model expects "
                f"{list(model.obs_nodes[i])} with {list(model.obs_cards[i])}")


# ---------------------------------------------------------------------------------------------
# controllers


class Controller(Protocol):
    """A policy-like object: `begin(n)` makes the per-episode state of one run (owned by the run),
    `decide(state, x, b)` the actions of all episodes at volumes x and beliefs b = P(class 1),
    `scalar()` a fresh one-episode controller with `act(x, b)` for the reference loop."""

    label: str

    def begin(self, n: int) -> Any: ...

    def decide(self, state: Any, x: np.ndarray, b: np.ndarray) -> np.ndarray: ...

    def scalar(self) -> Any: ...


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
    x = np.zeros(N, dtype=np.int64)
    lo = np.full(N, env.prior_l)
    b = np.full(N, env.prior_b)
    ny = m.n_hidden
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

        ins = np.flatnonzero(kind == ActionKind.INSTRUMENT)
        if len(ins):
            ai, xi = a[ins], x[ins]
            x_new = m.next_volume[ai, xi]
            since_vol[ins] += xi - x_new
            x[ins] = x_new
            inf = m.informative[ai, xi]
            for i in np.unique(ai[inf]):
                idx = ins[inf & (ai == i)]
                k = env.sampler.sample(int(i), y[idx], u[SLOT_NODES:, idx])
                if tr is not None:
                    tr["outcome"][t, idx] = k
                with np.errstate(invalid="ignore"):  # inf + -inf: zero likelihood
                    new = lo[idx] + env.llr[i][k]
                z = np.isnan(new)
                lo[idx] = np.where(z, lo[idx], new)
                b[idx] = np.where(z, b[idx], expit(new))
                zero[idx[z]] += 1
                imposs[idx[m.obs[i][k, y[idx]] == 0]] += 1
                info_uses[idx] += 1

        acc = np.flatnonzero(kind == ActionKind.ACCUMULATE)
        if len(acc):
            discarded[acc, y[acc]] += 1
            x[acc] = draw_rows(env.acc_cdf[x[acc]], u[SLOT_VOLUME, acc])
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
            y[dec] = draw_rows(np.broadcast_to(env.truth_cdf, (len(dec), ny)), u[SLOT_LIFE, dec])
            lo[dec], b[dec] = env.prior_l, env.prior_b
    return Rollouts(episodes=N, steps=steps, seed=seed, conf=conf, conf_last=conf_last,
                    discarded=discarded, zero_likelihood=zero, impossible=imposs,
                    informative_uses=info_uses, reward=reward, action_counts=counts,
                    steps_to_declare=tot_steps, volume_to_declare=tot_vol,
                    action_names=tuple(m.action_names), trace=tr)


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
    tr = _new_trace(steps, N) if trace else None

    def life(u: float) -> int:
        return int(np.searchsorted(env.truth_cdf, u, side="right"))

    for n in range(N):
        ctrl = controller.scalar()
        y, x, lo, b = life(u0[n]), 0, env.prior_l, env.prior_b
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
            if kind == ActionKind.INSTRUMENT:
                x_new = int(m.next_volume[a, x])
                since_v += x - x_new
                informative = bool(m.informative[a, x])
                x = x_new
                if informative:
                    k = env.sampler.sample_one(a, y, u[SLOT_NODES:])
                    if tr is not None:
                        tr["outcome"][t, n] = k
                    new = lo + float(env.llr[a][k])
                    if math.isnan(new):
                        zero[n] += 1
                    else:
                        lo, b = new, float(expit(new))
                    if m.obs[a][k, y] == 0:
                        imposs[n] += 1
                    info_uses[n] += 1
            elif kind == ActionKind.ACCUMULATE:
                discarded[n, y] += 1
                x = int(np.searchsorted(env.acc_cdf[x], u[SLOT_VOLUME], side="right"))
                y, lo, b = life(u[SLOT_LIFE]), env.prior_l, env.prior_b
            else:
                d = int(m.declares[a])
                conf[n, d, y] += 1
                if t == steps - 1:
                    conf_last[n, d, y] += 1
                tot_steps += since_s
                tot_vol += since_v
                since_s = since_v = 0
                y, lo, b = life(u[SLOT_LIFE]), env.prior_l, env.prior_b
        reward[n] = r
    return Rollouts(episodes=N, steps=steps, seed=seed, conf=conf, conf_last=conf_last,
                    discarded=discarded, zero_likelihood=zero, impossible=imposs,
                    informative_uses=info_uses, reward=reward, action_counts=counts,
                    steps_to_declare=tot_steps, volume_to_declare=tot_vol,
                    action_names=tuple(m.action_names), trace=tr)


def _check_size(episodes: int, steps: int) -> None:
    if not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise InputError(f"--episodes: expected a positive integer, got {episodes!r}")
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise InputError(f"--steps: expected a positive integer, got {steps!r}")


# ---------------------------------------------------------------------------------------------
# metrics


@dataclass(frozen=True)
class Rate:
    """k of n with a 95 % Wilson score interval; value is nan (interval [0, 1]) when n = 0."""

    k: int
    n: int
    value: float
    lo: float
    hi: float

    def to_dict(self) -> dict:
        return {"k": self.k, "n": self.n, "value": _num(self.value), "ci95": [self.lo, self.hi]}


def wilson(k: int, n: int, z: float = WILSON_Z) -> Rate:
    """Wilson score interval: (p̂ + z²/2n ± z·sqrt(p̂(1−p̂)/n + z²/4n²)) / (1 + z²/n)."""
    if n == 0:
        return Rate(k=0, n=0, value=math.nan, lo=0.0, hi=1.0)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return Rate(k=k, n=n, value=p, lo=max(0.0, centre - half), hi=min(1.0, centre + half))


@dataclass(frozen=True)
class PaperRate:
    """The mean over episodes of a per-episode rate; episodes where it is 0/0 are skipped."""

    value: float
    episodes: int  # episodes where the rate is defined
    undefined: int  # episodes skipped (0/0)

    def to_dict(self) -> dict:
        return {"value": _num(self.value), "episodes": self.episodes, "undefined": self.undefined}


@dataclass(frozen=True)
class Metrics:
    episodes: int
    steps: int
    seed: int
    tp: int
    fn: int
    fp: int
    tn: int
    fnr: Rate
    fpr: Rate
    paper_fnr: PaperRate
    paper_fpr: PaperRate
    paper_fpr_package: PaperRate
    declarations_per_episode: float
    steps_per_declaration: float
    volume_per_declaration: float
    discarded_biotic: int
    discarded_abiotic: int
    zero_likelihood: int
    impossible_under_truth: int
    informative_uses: int
    mean_reward: float
    action_counts: dict[str, int]

    @property
    def declarations(self) -> int:
        return self.tp + self.fn + self.fp + self.tn

    def to_dict(self) -> dict:
        return {
            "episodes": self.episodes, "steps": self.steps, "seed": self.seed,
            "declarations": self.declarations,
            "confusion": {"tp": self.tp, "fn": self.fn, "fp": self.fp, "tn": self.tn},
            "fnr": self.fnr.to_dict(), "fpr": self.fpr.to_dict(),
            "paper_fnr": self.paper_fnr.to_dict(), "paper_fpr": self.paper_fpr.to_dict(),
            "paper_fpr_package": self.paper_fpr_package.to_dict(),
            "declarations_per_episode": self.declarations_per_episode,
            "steps_per_declaration": _num(self.steps_per_declaration),
            "volume_per_declaration": _num(self.volume_per_declaration),
            "discarded_biotic": self.discarded_biotic, "discarded_abiotic": self.discarded_abiotic,
            "zero_likelihood": self.zero_likelihood,
            "impossible_under_truth": self.impossible_under_truth,
            "informative_uses": self.informative_uses,
            "mean_reward": self.mean_reward, "action_counts": dict(self.action_counts),
        }


def _num(v: float) -> float | None:
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def paper_fpr_package(conf: np.ndarray, conf_last: np.ndarray, discarded: np.ndarray) -> PaperRate:
    """The FPR of the authors' final package version (commit 3177174, reference-model.md §9.2):
    every accumulation while the sample is abiotic also counts in ft. Not the headline, not the
    §9.3 paper metric; reported because the paper's FPR values are close to it."""
    c = conf - conf_last
    ft = c[:, 1, 0] + discarded[:, 0]
    return _macro(ft, ft + c[:, 0, 0])


def paper_rates(conf: np.ndarray, conf_last: np.ndarray, discarded: np.ndarray) -> tuple[PaperRate, PaperRate]:
    """The authors' per-episode counters (reference-model.md §9.2) and macro average (§9.3).

    Declarations made at the final step are not counted (their loop counts a declaration at the
    top of the next step). tt = declared biotic & biotic; tf = declared abiotic & biotic, plus
    one per accumulation while the sample is biotic; ft = declared biotic & abiotic; ff =
    declared abiotic & abiotic. FNR_e = tf/(tt+tf), FPR_e = ft/(ft+ff); reported: the mean over
    the episodes where each is defined, with the number skipped."""
    c = conf - conf_last
    tt, ff = c[:, 1, 1], c[:, 0, 0]
    tf = c[:, 0, 1] + discarded[:, 1]
    ft = c[:, 1, 0]
    return _macro(tf, tt + tf), _macro(ft, ft + ff)


def _macro(k: np.ndarray, n: np.ndarray) -> PaperRate:
    ok = n > 0
    v = float(np.mean(k[ok] / n[ok])) if ok.any() else math.nan
    return PaperRate(value=v, episodes=int(ok.sum()), undefined=int((~ok).sum()))


def metrics(r: Rollouts) -> Metrics:
    """Every metric of a run (two hidden classes: 0 abiotic / negative, 1 biotic / positive)."""
    tot = r.conf.sum(axis=0)  # [declared, truth]
    tp, fn, fp, tn = int(tot[1, 1]), int(tot[0, 1]), int(tot[1, 0]), int(tot[0, 0])
    n_decl = tp + fn + fp + tn
    pf, pp = paper_rates(r.conf, r.conf_last, r.discarded)
    return Metrics(
        episodes=r.episodes, steps=r.steps, seed=r.seed, tp=tp, fn=fn, fp=fp, tn=tn,
        fnr=wilson(fn, tp + fn), fpr=wilson(fp, fp + tn), paper_fnr=pf, paper_fpr=pp,
        paper_fpr_package=paper_fpr_package(r.conf, r.conf_last, r.discarded),
        declarations_per_episode=n_decl / r.episodes,
        steps_per_declaration=r.steps_to_declare / n_decl if n_decl else math.nan,
        volume_per_declaration=r.volume_to_declare / n_decl if n_decl else math.nan,
        discarded_biotic=int(r.discarded[:, 1].sum()), discarded_abiotic=int(r.discarded[:, 0].sum()),
        zero_likelihood=int(r.zero_likelihood.sum()), impossible_under_truth=int(r.impossible.sum()),
        informative_uses=int(r.informative_uses.sum()), mean_reward=float(r.reward.mean()),
        action_counts={n: int(c) for n, c in zip(r.action_names, r.action_counts)},
    )


def simulate(env: Environment, controller, *, episodes: int = 10_000, steps: int = 200,
             seed: int = 0) -> Metrics:
    """Roll out and summarise (the default sizes are the paper's)."""
    return metrics(rollout(env, controller, episodes=episodes, steps=steps, seed=seed))
