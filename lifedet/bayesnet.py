"""The mission's Bayesian network (pgmpy) and the instrument likelihoods compiled from it.

The planner never sees the network: `instrument_likelihoods` computes one exact joint per
instrument (numpy's einsum, checked against pgmpy's variable elimination) and compiles
P(outcome | hidden class) into numpy arrays once. pgmpy is imported
lazily (it costs 2–3 s and ~300 MiB), so commands that do not build a model start fast.
(The CPDs themselves are compiled by the mission loader: `lifedet.cpds`.)
"""
from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from lifedet.mission import Mission


def _import_pgmpy():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pgmpy 1.1 emits FutureWarnings on import
        from pgmpy.factors.discrete import TabularCPD
        from pgmpy.inference import VariableElimination
        from pgmpy.models import DiscreteBayesianNetwork
    return DiscreteBayesianNetwork, TabularCPD, VariableElimination


def build_network(mission: "Mission", *, numbered: bool = False):
    """A checked pgmpy `DiscreteBayesianNetwork` with one `TabularCPD` per node.

    pgmpy's TabularCPD wants values of shape (card, prod(parent cards)) with the first evidence
    variable slowest — exactly our (*parent cards, card) array, reshaped and transposed.
    `numbered`: nodes are named by their index in the mission (0, 1, ...) instead of their
    names. pgmpy's elimination iterates over sets of node names, whose order for strings
    depends on the interpreter's hash seed, and so does the last bit of a likelihood (the sums
    run in another order); integers hash to themselves, so numbered queries give the same bits
    in every process (`instrument_likelihoods` uses them).
    """
    DiscreteBayesianNetwork, TabularCPD, _ = _import_pgmpy()
    ids = {name: (i if numbered else name) for i, name in enumerate(mission.nodes)}
    net = DiscreteBayesianNetwork()
    net.add_nodes_from(ids.values())
    net.add_edges_from((ids[p], ids[n.name]) for n in mission.nodes.values() for p in n.parents)
    cpds = []
    for n in mission.nodes.values():
        values = n.cpd.reshape(-1, n.card).T
        if n.parents:
            cards = [mission.nodes[p].card for p in n.parents]
            cpds.append(TabularCPD(ids[n.name], n.card, values, evidence=[ids[p] for p in n.parents],
                                   evidence_card=cards))
        else:
            cpds.append(TabularCPD(ids[n.name], n.card, values))
    net.add_cpds(*cpds)
    net.check_model()
    return net


CROSS_CHECK_RTOL = 1e-12  # einsum and pgmpy's elimination agree to a few ulps; more is a bug


def instrument_likelihoods(mission: "Mission", net=None) -> tuple[np.ndarray, ...]:
    """P(joint outcome | hidden class) per instrument, shape (K, n_hidden).

    One joint P(observed nodes, hidden) per instrument (`joint`), divided by the prior. Outcome
    k is the C-order (first listed node slowest) flat index over the instrument's `observes`
    nodes. The numbers come from numpy's own einsum loops, not from pgmpy: pgmpy contracts with
    BLAS, whose kernel is chosen by the CPU (OpenBLAS's AVX-512 kernel changes the last bit of
    14 of the default mission's 12,482 likelihoods), so the same mission gave other bits — other
    executor tables, other breakpoints — on another machine. pgmpy's variable elimination on
    the checked network (`net`, from `build_network(mission, numbered=True)`) stays the second
    method: every table must agree with it to `CROSS_CHECK_RTOL`, or the build stops.
    """
    if mission.kind == "tabular":
        return tuple(i.likelihood for i in mission.instruments)
    _, _, VariableElimination = _import_pgmpy()
    net = build_network(mission, numbered=True) if net is None else net
    ve = VariableElimination(net)
    index = {name: i for i, name in enumerate(mission.nodes)}
    hidden = index[mission.hidden_node]
    out = []
    for inst in mission.instruments:
        want = [*inst.observes, str(mission.hidden_node)]
        ours = joint(mission, want).reshape(-1, len(mission.hidden_states))
        ids = [index[o] for o in inst.observes] + [hidden]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            f = ve.query(variables=ids, joint=True, show_progress=False)
        theirs = np.transpose(f.values, [f.variables.index(v) for v in ids]).reshape(ours.shape)
        if not np.allclose(ours, theirs, rtol=CROSS_CHECK_RTOL, atol=0.0):
            k = int(np.argmax(np.abs(ours - theirs)))
            raise RuntimeError(f"instrument {inst.name}: the einsum joint and pgmpy's elimination disagree "
                               f"(flat entry {k}: {ours.flat[k]!r} vs {theirs.flat[k]!r})")
        out.append(np.ascontiguousarray(ours / mission.prior))
    return tuple(out)


def joint(mission: "Mission", want: list[str]) -> np.ndarray:
    """P(want) over the network, axes in the order of `want`: one einsum of the CPDs of
    `want`'s ancestors (every other node sums out to 1 and is left out), with numpy's own loops
    (`optimize=False`: no BLAS, so the same bits on every CPU)."""
    need: set[str] = set()
    todo = list(want)
    while todo:
        name = todo.pop()
        if name not in need:
            need.add(name)
            todo.extend(mission.nodes[name].parents)
    label = {name: i for i, name in enumerate(mission.nodes)}
    args: list = []
    for name, node in mission.nodes.items():  # the mission's order: a fixed expression
        if name in need:
            args += [np.asarray(node.cpd, dtype=np.float64), [label[p] for p in node.parents] + [label[name]]]
    return np.einsum(*args, [label[w] for w in want], optimize=False)


def outcome_cards(mission: "Mission", instrument_index: int) -> tuple[int, ...]:
    """Cardinalities of an instrument's observed nodes (to unravel a flat outcome index)."""
    inst = mission.instruments[instrument_index]
    if mission.kind == "tabular":
        return (len(inst.outcomes),)
    return tuple(mission.nodes[o].card for o in inst.observes)
