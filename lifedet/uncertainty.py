"""Expert uncertainty: the perturbed missions drawn from a bayesnet mission's optional
`[uncertainty]` table (`lifedet study robustness`). The table's schema and parser live one
layer down, in `lifedet.uncertaintytable`, because the mission loader needs them; the draws
need a loaded mission, so they live here, above `lifedet.mission`.

Every CPD of a mission is an expert's guess. The table says, per node, how far the guess may
be off; a *draw* is one mission the experts could equally have written. Three mechanisms, each
a key of `[uncertainty.nodes]` (`o5 = { spread = 0.1, concentration = 100 }`), applied in this
order to each listed node:

* `spread = s` — the node's Beta/Gaussian parameters vary by a relative amount s, each
  independently (per row and parameter, z ~ N(0, 1)), and the CPD is re-discretised with the
  mission's discretisation. A point-discretised Beta row is ∝ x^(a−1)·(1−x)^(b−1), so there
  the exponents are scaled, (a−1, b−1) × exp(s·z); with `bin` the parameters, (a, b) ×
  exp(s·z); a Gaussian's mean moves by s·σ·z and its σ scales by exp(s·z′).
* `temper = t` — one exponent per node and draw, e^(t·z): every row of the CPD is raised to it
  and renormalised, so the node's evidence is systematically sharper or flatter than the
  experts think (a node, not an instrument, is tempered: three instruments share o5's count).
* `concentration = c` — each row becomes a Dirichlet draw with the row as its mean and total
  concentration c: the expert's row weighs as much as c observations, and an entry p varies
  with standard deviation √(p(1−p)/(c+1)).

**Support is preserved**: an outcome the nominal row makes impossible stays impossible and a
possible one stays possible (the exponent scaling above keeps the zeros of point
discretisation where they are; Dirichlet entries are floored at the smallest normal double).
The certain outcomes of docs/model.md §5 therefore stay certain in every draw — a study asks
"what if the likelihoods are off", not "what if an impossible outcome happens" (that is
`lifedet simulate --continuous`).

**Reproducible**: the random numbers of node n in draw i come from
`np.random.default_rng([seed, i, crc32(n), mechanism])`, so draw i depends only on (seed, i),
and changing one node's uncertainty leaves the other nodes' draws unchanged. A draw is itself
a mission (`Mission.text` holds the drawn CPDs as explicit tables, without `[uncertainty]`),
with the same nodes, instruments and outcome spaces, so a policy of the nominal mission applies
to it unchanged. With no mechanism active a draw *is* the nominal mission.
"""
from __future__ import annotations

import math
import zlib
from typing import Any

import numpy as np

from lifedet.cpds import Node
from lifedet.distributions import Dist, discretise, flatten, product_of_experts
from lifedet.mission import Mission, loads
from lifedet.uncertaintytable import NodeUncertainty, Uncertainty

__all__ = ["NodeUncertainty", "Uncertainty", "rng", "draw", "perturbed_cpd", "dirichlet",
           "draw_text", "divergence"]

TINY = float(np.finfo(float).tiny)  # floor of a Dirichlet entry that is positive in the nominal row
_SPREAD, _TEMPER, _DIRICHLET = 0, 1, 2  # mechanism numbers in the random stream


# ---------------------------------------------------------------------------------------------
# drawing


def rng(seed: int, index: int, node: str, mechanism: int) -> np.random.Generator:
    """The stream of one mechanism of one node in draw `index`: a function of these alone."""
    return np.random.default_rng([int(seed), int(index), zlib.crc32(node.encode()), mechanism])


def draw(mission: Mission, seed: int, index: int, *, prior: bool = True) -> Mission:
    """Draw `index` of the mission's uncertainty model: a mission with the same network
    structure, instruments and outcome spaces and perturbed CPDs (the nominal mission itself
    when nothing is uncertain). `prior=False` keeps the hidden node (the prior) nominal and
    draws every other node exactly as `prior=True` does (each node has its own stream).
    Raises ValueError for a mission without `[uncertainty]`."""
    unc = mission.uncertainty
    if unc is None:
        raise ValueError(f"{mission.source}: the mission has no [uncertainty] table")
    if seed < 0 or index < 0:
        raise ValueError("seed and index must be non-negative")
    active = [n for n in unc.nodes if n.active and (prior or n.node != mission.hidden_node)]
    if not active:
        return mission
    cpds = {n.node: perturbed_cpd(mission, mission.nodes[n.node], n, seed, index) for n in active}
    return loads(draw_text(mission, cpds), source=f"{mission.source}#draw-{index}")


def perturbed_cpd(mission: Mission, node: Node, u: NodeUncertainty, seed: int, index: int) -> np.ndarray:
    """The node's compiled CPD under draw `index` (same shape and zero pattern as the nominal)."""
    cpd = node.cpd
    if u.spread > 0:
        cpd = _spread(mission, node, u.spread, rng(seed, index, node.name, _SPREAD))
    rows = cpd.reshape(-1, node.card)
    if u.temper > 0:
        t = math.exp(u.temper * rng(seed, index, node.name, _TEMPER).standard_normal())
        with np.errstate(divide="ignore"):
            w = np.where(rows > 0, np.exp(t * np.log(np.where(rows > 0, rows, 1.0))), 0.0)
        rows = w / w.sum(axis=1, keepdims=True)
    if u.concentration is not None:
        g = rng(seed, index, node.name, _DIRICHLET)
        rows = np.stack([dirichlet(g, row, u.concentration) for row in rows])
    return rows.reshape(node.cpd.shape)


def dirichlet(g: np.random.Generator, mean: np.ndarray, concentration: float) -> np.ndarray:
    """One Dirichlet(concentration · mean) draw over the positive entries of `mean` (zeros stay
    zero), computed in log space so that tiny parameters do not underflow to an exact 0: a
    Gamma(α) variate is Gamma(α + 1) · U^(1/α). Positive entries are floored at `TINY`."""
    pos = np.flatnonzero(mean > 0)
    alpha = concentration * mean[pos]
    logg = np.log(g.standard_gamma(alpha + 1.0)) + np.log(g.random(len(pos))) / alpha
    w = np.exp(logg - logg.max())
    out = np.zeros_like(mean, dtype=float)
    out[pos] = np.maximum(w / w.sum(), TINY)
    return out / out.sum()


def _spread(mission: Mission, node: Node, s: float, g: np.random.Generator) -> np.ndarray:
    """Re-discretise the node's CPD with every Beta/Gaussian parameter perturbed (one pair of
    normal variates per distribution, in the order of `_dists`)."""
    mode = mission.choices.discretisation

    def vary(d: Dist) -> Dist:
        z = g.standard_normal(2)
        if d.family == "beta":
            a, b = d.params
            if mode == "point":  # scale the exponents a−1, b−1: zeros at the ends stay zeros
                return Dist("beta", (1.0 + (a - 1.0) * math.exp(s * z[0]),
                                     1.0 + (b - 1.0) * math.exp(s * z[1])), d.key)
            return Dist("beta", (a * math.exp(s * z[0]), b * math.exp(s * z[1])), d.key)
        if d.family == "gaussian":
            mu, sd = d.params
            return Dist("gaussian", (mu + s * sd * z[0], sd * math.exp(s * z[1])), d.key)
        return d

    def disc(d: Dist) -> np.ndarray:
        return discretise(d, node.domain, node.card, mode)

    if node.form == "dist":
        return disc(vary(node.given))
    if node.form == "given":
        rows = [disc(vary(d)) for d in flatten(node.given, len(node.parents))]
        return np.stack(rows).reshape(node.cpd.shape)
    comps = [tuple(disc(vary(d)) for d in g_) for _, g_ in node.given]  # 'product'
    cpd = product_of_experts(comps, node.card)
    return cpd / cpd.sum(axis=-1, keepdims=True)


def draw_text(mission: Mission, cpds: dict[str, np.ndarray]) -> str:
    """The mission's TOML with the given nodes' CPDs written as explicit tables (a root as
    `probs`) and without `[uncertainty]`: a draw is one point, itself a valid mission file.
    Floats are written with `repr`, so the text parses back to exactly these arrays."""
    import tomlkit

    doc = tomlkit.parse(mission.text)
    doc.pop("uncertainty", None)
    for name, cpd in cpds.items():
        t = doc["nodes"][name]
        del t["cpd"]
        it = tomlkit.inline_table()
        it["probs" if cpd.ndim == 1 else "table"] = cpd.tolist()
        t["cpd"] = it
    return tomlkit.dumps(doc)


def divergence(planning_obs: tuple[Any, ...], truth_obs: tuple[Any, ...]) -> float:
    """max over instruments and classes of KL(truth ‖ planning) of the outcome distribution, in
    nats: how far a draw's instruments are from what the policy believes (0 for the nominal)."""
    worst = 0.0
    for p, q in zip(planning_obs, truth_obs):
        if p is None or q is None:
            continue
        p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
        for y in range(p.shape[1]):
            m = q[:, y] > 0
            with np.errstate(divide="ignore"):
                kl = float(np.sum(q[m, y] * (np.log(q[m, y]) - np.log(p[m, y]))))
            worst = max(worst, kl)
    return worst
