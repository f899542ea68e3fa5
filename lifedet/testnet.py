"""The test network: outcome samplers that play the truth in rollouts.

`network_sampler` draws an instrument's joint outcome node by node given the true life state,
in topological order, each node from its CPD row for the values already drawn for its parents
(o7 given o2, o8 given o4 and o5, ...). Intermediate nodes are re-drawn at every use, so
repeated uses are i.i.d. given the life state, as in the model. By default the rows are the
mission's own compiled CPDs, so the network is consistent with the model by construction (tests
check this against the compiled joint likelihoods, not assume it). With `continuous=True` a node
whose CPD came from a Beta or Gaussian is drawn from that continuous distribution and binned
into equal-width bins (the authors' `observation_simulate`, docs/model.md §9.4); drawing the
bin with probability F(edge_k+1) − F(edge_k) is the same draw, so it is done that way. Another
mission may serve as the truth (model mismatch), e.g. `orbilander-authors-testnet`.

`model_tables` draws from the planning model's compiled joint tables instead: not a test
network but the independent reference the node-by-node sampler is checked against, and the
sampler for tabular missions. Every draw is an inverse-CDF lookup of given uniforms, so a
rollout decides the random stream and samplers stay pure functions.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from lifedet.distributions import binned, continuous_product, flatten
from lifedet.errors import InputError
from lifedet.model import Model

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
        dists = flatten(node.given, len(node.parents))
        return np.stack([binned(d, node.domain, card) for d in dists])
    if node.form == "product":
        comps = [g for _, g in node.given]
        rows = []
        flat = node.cpd.reshape(-1, card)
        for r, combo in enumerate(np.ndindex(*[len(g) for g in comps])):
            ds = [comps[f][v] for f, v in enumerate(combo)]
            d = continuous_product(ds)
            rows.append(flat[r] if d is None else binned(d, node.domain, card))
        return np.stack(rows)
    return node.cpd.reshape(-1, card)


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
