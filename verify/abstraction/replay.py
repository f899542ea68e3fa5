"""Replaying abstract counterexamples on concrete beliefs, and re-checking traces exactly.

An abstract path is a sequence of cells. `replay_cells` searches for concrete beliefs that
follow it: starting from the exact start belief, at each step it applies the policy's action
and keeps every outcome group whose successor lies in the next cell (all of them, not only the
group the abstract path used; beliefs within 1e-12 merged, at most `max_states` kept). If the
last cell is reached, the concrete path is rebuilt with one real outcome per step and
re-checked in exact rational arithmetic: beliefs as `Fraction` Bayes products of the outcome
likelihoods, actions by the exact onboard rule. Only then is it a trace; otherwise the step
where the concrete beliefs left the abstract path is reported so the cells can be refined.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from lifedet.model import ActionKind, Model
from lifedet.policy import AlphaVectorPolicy
from verify.abstraction.cells import Partition
from verify.arithmetic import expit, logit, outcome_probability, posterior, two_class
from verify.regions.exact import exact_action
from verify.verdict import Step, Trace


@dataclass(frozen=True)
class Replay:
    """Outcome of a replay: a trace (success) or the index of the first cell no concrete
    belief reached (failure)."""

    trace: Trace | None
    failed_at: int | None
    final_belief: Fraction | None = None
    reason: str = ""


@dataclass(frozen=True)
class _Node:
    volume: int
    l: float
    parent: int
    group: int  # outcome group (instrument), new volume (accumulate), -1 otherwise


def start_belief(part: Partition, c: int) -> Fraction:
    """The exact concrete belief a replay starts from in cell c: the prior for a prior cell,
    else an exact rational among the cell's members (`Partition.witness`)."""
    if c in set(part.prior_cell.tolist()):
        return part.prior_belief
    return part.witness(c)


def replay_cells(model: Model, policy: AlphaVectorPolicy, part: Partition, groups, cells: list[int],
                 final_check: Callable[[int, Fraction, int], bool] | None = None,
                 max_states: int = 5000, tol: float = 1e-12) -> Replay:
    """Concrete beliefs along `cells`, from the exact `start_belief` of cells[0].
    `final_check(volume, exact belief, action)` must hold at the end (the property's own exact
    condition)."""
    regions = policy.regions
    c0 = cells[0]
    b0 = start_belief(part, c0)
    l_prior = logit(part.prior_belief)
    layers: list[list[_Node]] = [[_Node(int(part.volume[c0]), logit(b0), -1, -1)]]
    for i in range(1, len(cells)):
        c = cells[i]
        lo, hi, xc = part.lo[c], part.hi[c], int(part.volume[c])
        nxt: list[_Node] = []
        seen: dict[tuple[int, float], int] = {}
        for j, nd in enumerate(layers[-1]):
            a = int(regions.actions(np.array([nd.volume]), np.array([expit(nd.l)]))[0])
            for node in _successors(model, part, groups, nd, j, a, l_prior):
                if node.volume != xc or not (lo <= node.l <= hi):
                    continue
                key = (node.volume, round(float(expit(node.l)) / tol) * tol if np.isfinite(node.l) else node.l)
                if key in seen:
                    continue
                seen[key] = len(nxt)
                nxt.append(node)
                if len(nxt) >= max_states:
                    break
            if len(nxt) >= max_states:
                break
        if not nxt:
            return Replay(None, i, reason=f"no concrete belief reaches abstract step {i}")
        layers.append(nxt)
    # rebuild candidate paths (closest to the cell centre first) and re-check them exactly
    last = layers[-1]
    for k in range(min(len(last), 50)):
        path, j = [], k
        for t in range(len(layers) - 1, -1, -1):
            path.append(layers[t][j])
            j = layers[t][j].parent
        path.reverse()
        tr = exact_trace(model, policy, part, groups, path, b0)
        if tr is None:
            continue
        trace, b_end, a_end = tr
        if final_check is None or final_check(path[-1].volume, b_end, a_end):
            return Replay(trace, None, b_end)
    return Replay(None, len(cells) - 1, reason="concrete beliefs reach the last cell but fail the exact re-check")


def _successors(model: Model, part: Partition, groups, nd: _Node, j: int, a: int, l_prior: float):
    x = nd.volume
    k = model.kind[a]
    if k == ActionKind.DECLARE or model.ends_at(a, x):  # a new sample at the next state
        yield _Node(int(model.next_volume[a, x]), l_prior, j, -1)
    elif k == ActionKind.ACCUMULATE:
        for xp in model.acc_kernel.row(x)[0]:
            yield _Node(int(xp), l_prior, j, int(xp))
    else:
        xn = int(model.next_volume[a, x])
        if not model.informative[a, x]:
            yield _Node(xn, nd.l, j, -1)
            return
        g = groups[a]
        b = float(expit(nd.l))
        p = (1 - b) * g.lik[:, 0] + b * g.lik[:, 1]
        for gi in np.flatnonzero(p > 0):
            s = g.llr[gi]
            l = nd.l if np.isinf(nd.l) else nd.l + s
            yield _Node(xn, float(l), j, int(gi))


def exact_trace(model: Model, policy: AlphaVectorPolicy, part: Partition, groups, path: list[_Node],
                b0: Fraction):
    """The concrete path as a Trace, beliefs recomputed exactly from one real outcome per step;
    None if an exact action disagrees with the float lookup the search used. Returns
    (trace, exact final belief, exact final action)."""
    b = b0
    steps = []
    for t, nd in enumerate(path):
        row, a = exact_action(policy, nd.volume, two_class(b))
        fa = int(policy.regions.actions(np.array([nd.volume]), np.array([float(b)]))[0])
        if a != fa and t < len(path) - 1:
            return None
        if t == len(path) - 1:
            steps.append(Step(nd.volume, float(b), a, model.action_names[a], None,
                              "(the property fails here)", 1.0, str(b)))
            return Trace(tuple(steps)), b, a
        nx = path[t + 1]
        k = model.kind[a]
        if k == ActionKind.DECLARE:
            steps.append(Step(nd.volume, float(b), a, model.action_names[a], None,
                              "declared; new sample at the prior", 1.0, str(b)))
            b = part.prior_belief
        elif model.ends_at(a, nd.volume):
            steps.append(Step(nd.volume, float(b), a, model.action_names[a], None,
                              "sample lost to age; new sample at the prior", 1.0, str(b)))
            b = part.prior_belief
        elif k == ActionKind.ACCUMULATE:
            xp = nx.group
            steps.append(Step(nd.volume, float(b), a, model.action_names[a], xp, f"volume -> {int(model.space.volume[xp])}",
                              model.acc_kernel.probability(nd.volume, xp), str(b)))
            b = part.prior_belief
        elif nx.group < 0:  # uninformative
            steps.append(Step(nd.volume, float(b), a, model.action_names[a], None,
                              "uninformative", 1.0, str(b)))
        else:
            o = int(groups[a].representative[nx.group])
            l0, l1 = model.obs[a][o]
            steps.append(Step(nd.volume, float(b), a, model.action_names[a], o,
                              model.outcome_label(a, o), float(outcome_probability(b, l0, l1)),
                              str(b)))
            b = posterior(b, l0, l1)
            if b is None:  # the group has positive probability at the float belief only
                return None
    raise AssertionError("unreachable")


def extend_lasso(model: Model, policy: AlphaVectorPolicy, trace: Trace, prior: Fraction,
                 max_steps: int = 200) -> Trace:
    """Continue a trace from its last belief along the most probable outcome until an exact
    belief repeats, and mark the loop (`loop_start`). The trace is returned unchanged if no
    repetition occurs within `max_steps`."""
    last = trace.steps[-1]
    x, b = last.volume, Fraction(last.belief_exact) if last.belief_exact else Fraction(last.belief)
    seen: dict[tuple[int, Fraction], int] = {}
    steps = list(trace.steps[:-1])
    for _ in range(max_steps):
        if (x, b) in seen:
            return Trace(tuple(steps), loop_start=seen[(x, b)],
                         note="the steps from loop_start repeat forever without a declaration")
        seen[(x, b)] = len(steps)
        _, a = exact_action(policy, x, two_class(b))
        k = model.kind[a]
        if k == ActionKind.DECLARE:
            break
        if k == ActionKind.ACCUMULATE:
            xp = model.acc_kernel.most_likely(x)
            steps.append(Step(x, float(b), a, model.action_names[a], xp, f"volume -> {int(model.space.volume[xp])}",
                              model.acc_kernel.probability(x, xp), str(b)))
            x, b = xp, prior
            continue
        xn = int(model.next_volume[a, x])
        if model.ends_at(a, x):
            steps.append(Step(x, float(b), a, model.action_names[a], None,
                              "sample lost to age; new sample at the prior", 1.0, str(b)))
            x, b = xn, prior
            continue
        if not model.informative[a, x]:
            steps.append(Step(x, float(b), a, model.action_names[a], None, "uninformative", 1.0, str(b)))
            x = xn
            continue
        lik = model.obs[a]
        p = (1 - float(b)) * lik[:, 0] + float(b) * lik[:, 1]
        o = int(np.argmax(p))
        pz = outcome_probability(b, *lik[o])
        steps.append(Step(x, float(b), a, model.action_names[a], o, model.outcome_label(a, o), float(pz), str(b)))
        nb = posterior(b, *lik[o])
        if nb is None:  # pragma: no cover - the most probable outcome has positive probability
            break
        x, b = xn, nb
    return trace
