"""The mission's Bayesian network (pgmpy), its discretisation, and instrument likelihoods.

The planner never sees the network: `instrument_likelihoods` runs one exact joint query per
instrument and compiles P(outcome | hidden class) into numpy arrays once. pgmpy is imported
lazily (it costs 2–3 s and ~300 MiB), so commands that do not build a model start fast.

Discretisation (mission key `choices.discretisation`):

* `point` — the authors' code: a Beta is evaluated at `bins` equally spaced points of [0, 1],
  both ends included; a Gaussian at the bin centres of [lo, hi]; then normalised. A Beta with a
  shape parameter below 1 has infinite density at an end point, which the authors' V_B network
  turned into NaN; here it is an error that names the key.
* `bin` — the paper's text ("histogram binning"): the density is integrated over `bins` equal
  intervals of [0, 1] (Beta) or [lo, hi] (Gaussian) and renormalised.
"""
from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np
from scipy import stats

if TYPE_CHECKING:  # pragma: no cover
    from lifedet.mission import Dist, Domain, Mission


def discretise(dist: "Dist", domain: "Domain | None", card: int, mode: str) -> np.ndarray:
    """Probability vector over `card` bins for one distribution spec."""
    fam, prm = dist.family, dist.params
    if fam == "probs":
        return np.asarray(prm, dtype=float)
    if fam == "weights":
        w = np.asarray(prm, dtype=float)
        return w / w.sum()
    if fam == "beta":
        a, b = prm
        if mode == "point":
            x = np.linspace(0.0, 1.0, card)
            with np.errstate(divide="ignore"):
                w = stats.beta.pdf(x, a, b)
            if not np.all(np.isfinite(w)):
                raise ValueError(
                    f"Beta({a:g}, {b:g}) has infinite density at an end point, so point "
                    "discretisation is undefined (NaN after normalising, as in the authors' V_B "
                    "network); expected both parameters >= 1, or choices.discretisation = 'bin'")
        else:
            w = np.diff(stats.beta.cdf(np.linspace(0.0, 1.0, card + 1), a, b))
    elif fam == "gaussian":
        mu, sd = prm
        lo, hi = domain.lo, domain.hi
        if mode == "point":
            x = lo + (np.arange(card) + 0.5) * (hi - lo) / card
            w = stats.norm.pdf(x, mu, sd)
        else:
            w = np.diff(stats.norm.cdf(np.linspace(lo, hi, card + 1), mu, sd))
    else:  # pragma: no cover - the loader admits only the families above
        raise ValueError(f"unknown family {fam}")
    s = w.sum()
    if not s > 0:
        raise ValueError(f"{fam}{tuple(prm)} puts no mass on the node's bins")
    return w / s


def _import_pgmpy():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pgmpy 1.1 emits FutureWarnings on import
        from pgmpy.factors.discrete import TabularCPD
        from pgmpy.inference import VariableElimination
        from pgmpy.models import DiscreteBayesianNetwork
    return DiscreteBayesianNetwork, TabularCPD, VariableElimination


def build_network(mission: "Mission"):
    """A checked pgmpy `DiscreteBayesianNetwork` with one `TabularCPD` per node.

    pgmpy's TabularCPD wants values of shape (card, prod(parent cards)) with the first evidence
    variable slowest — exactly our (*parent cards, card) array, reshaped and transposed.
    """
    DiscreteBayesianNetwork, TabularCPD, _ = _import_pgmpy()
    net = DiscreteBayesianNetwork()
    net.add_nodes_from(mission.nodes)
    net.add_edges_from((p, n.name) for n in mission.nodes.values() for p in n.parents)
    cpds = []
    for n in mission.nodes.values():
        values = n.cpd.reshape(-1, n.card).T
        if n.parents:
            cards = [mission.nodes[p].card for p in n.parents]
            cpds.append(TabularCPD(n.name, n.card, values, evidence=list(n.parents),
                                   evidence_card=cards))
        else:
            cpds.append(TabularCPD(n.name, n.card, values))
    net.add_cpds(*cpds)
    net.check_model()
    return net


def instrument_likelihoods(mission: "Mission", net=None) -> tuple[np.ndarray, ...]:
    """P(joint outcome | hidden class) per instrument, shape (K, n_hidden).

    One joint query P(observed nodes, hidden) per instrument, divided by the prior. Outcome k is
    the C-order (first listed node slowest) flat index over the instrument's `observes` nodes.
    """
    if mission.kind == "tabular":
        return tuple(i.likelihood for i in mission.instruments)
    _, _, VariableElimination = _import_pgmpy()
    net = build_network(mission) if net is None else net
    ve = VariableElimination(net)
    hidden = mission.hidden_node
    out = []
    for inst in mission.instruments:
        want = list(inst.observes) + [hidden]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            f = ve.query(variables=want, joint=True, show_progress=False)
        vals = np.transpose(f.values, [f.variables.index(v) for v in want])
        joint = vals.reshape(-1, len(mission.hidden_states))
        out.append(np.ascontiguousarray(joint / mission.prior))
    return tuple(out)


def outcome_cards(mission: "Mission", instrument_index: int) -> tuple[int, ...]:
    """Cardinalities of an instrument's observed nodes (to unravel a flat outcome index)."""
    inst = mission.instruments[instrument_index]
    if mission.kind == "tabular":
        return (len(inst.outcomes),)
    return tuple(mission.nodes[o].card for o in inst.observes)
