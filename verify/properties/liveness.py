"""Time to a declaration: `declares_eventually` (qualitative, a lasso is the counterexample)
and `declares_within` (P(a declaration within N steps), sound bounds)."""
from __future__ import annotations

from fractions import Fraction
from typing import Any

import numpy as np
from scipy.sparse import csgraph

from lifedet.model import ActionKind
from verify.abstraction import iteration as IV
from verify.abstraction.cells import Partition
from verify.abstraction.graph import Abstraction
from verify.abstraction.reach import runs_meet
from verify.properties.common import need_two_classes, per_start, quantitative
from verify.properties.search import Candidates, likely_paths, scope_starts, search, summary
from verify.regions import exact as RG
from verify.subject import Subject, mask_digest
from verify.verdict import Status, Verdict


def check_declares_eventually(s: Subject, prop, siblings=None) -> Verdict:
    """Every bottom strongly connected component of the closed loop contains a declaration.

    Sound test: the adversary picks, for every outcome group, any of the cells its image
    overlaps, and any end of the cell (so outcomes of probability 0 there may vanish). Cells
    from which it can avoid declarations forever (Prob0E, a greatest fixpoint) must not be
    reachable. A concrete violation is a belief, reached by a concrete path, in a cell that
    cannot reach any declaration at all (a closed set: no concrete continuation declares)."""
    need_two_classes(s, prop)
    m = s.model

    def find(ab: Abstraction, active: np.ndarray):
        part = ab.partition
        dec = active & (m.kind[part.action] == ActionKind.DECLARE)
        can = s.can_reach(ab, dec)
        never = active & ~can
        avoid = _prob0e(ab, active & ~dec)
        info = {"declaring_cells": int(dec.sum()), "cells_that_cannot_declare": int(never.sum()),
                "cells_that_may_avoid_declaring": int(avoid.sum()),
                "bottom_components_without_declaration": _bottom_components(ab, never)}
        target = never if never.any() else avoid
        if not target.any():
            return Candidates([], info, proof="every reachable cell declares with probability 1 "
                              "however the abstraction's choices are resolved (no cell can avoid declaring)")
        paths = likely_paths(ab.weighted_from(active), scope_starts(s, ab, active, prop.scope), target,
                              s.budget.candidates)

        def final(x: int, b: Fraction, a: int) -> bool:
            # every cell that may represent the concrete belief (its closure within 1e-9,
            # same action) cannot reach a declaration: the concrete run never declares again
            c = _representing_cells(s, part, x, b, a)
            return len(c) > 0 and bool(np.all(never[c]))

        return Candidates(paths, info, final)

    v = search(s, prop.scope, find, lambda x, b, a: False, "reachable non-declaring closed set",
                lasso=True)
    if v.status == Status.VIOLATED:
        return Verdict(v.status, "with positive probability no declaration ever follows; " + v.reason,
                       exact=True, trace=v.trace, evidence=v.evidence, engine=v.engine)
    return v

def _representing_cells(s: Subject, part: Partition, x: int, b: Fraction, a: int) -> np.ndarray:
    """Cells that may stand for the exact belief b at volume x: the degenerate cell when b is
    exactly its point (the prior, a breakpoint, certainty), else every open cell whose closure
    comes within 1e-9 of b in log-odds and carries the action a."""
    a0, e0 = int(part.start[x]), int(part.start[x + 1])
    if b == part.prior_belief:
        return np.array([part.prior_cell[x]])
    if b in (0, 1):
        return np.array([a0 if b == 0 else e0 - 1])
    l = RG.logit(b)
    if b in s.regions.volumes[x].points:  # the breakpoint's own cell
        return np.array([c for c in range(a0, e0) if part.exact_points.get(c) == b], dtype=np.int64)
    c = part.near(x, l, 1e-9)
    return c[(part.lo[c] < part.hi[c]) & (part.action[c] == a)]

def _prob0e(ab: Abstraction, R0: np.ndarray) -> np.ndarray:
    """Greatest set R ⊆ R0 such that every cell of R has an end e where every hyperedge of
    positive probability at e has a target in R: from R an adversary can avoid leaving R.
    Each round looks only at the hyperedges of the cells still in R."""
    R = R0.copy()
    h = np.flatnonzero(R[ab.src])
    while True:
        src = ab.src[h]
        hit = runs_meet(ab, h, R)
        bad_lo = np.zeros(ab.n_cells, dtype=bool)
        bad_hi = np.zeros(ab.n_cells, dtype=bool)
        bad_lo[src[(ab.p_lo[h] > 0) & ~hit]] = True
        bad_hi[src[(ab.p_hi[h] > 0) & ~hit]] = True
        gone = R & bad_lo & bad_hi
        if not gone.any():
            return R
        R &= ~gone
        h = h[R[src]]

def _bottom_components(ab: Abstraction, never: np.ndarray) -> int:
    """Bottom strongly connected components of the cell graph inside `never` (networkx on
    the condensation)."""
    if not never.any():
        return 0
    import networkx as nx

    idx = np.flatnonzero(never)
    sub = ab.adjacency[idx][:, idx]
    n, lab = csgraph.connected_components(sub, directed=True, connection="strong")
    coo = sub.tocoo()
    g = nx.DiGraph()
    g.add_nodes_from(range(n))
    e = np.unique(np.stack([lab[coo.row], lab[coo.col]], axis=1), axis=0)
    g.add_edges_from((int(a), int(b)) for a, b in e if a != b)
    return sum(1 for v in g.nodes if g.out_degree(v) == 0)

def check_declares_within(s: Subject, prop, siblings=None) -> Verdict:
    N, p = int(prop.params["steps"]), float(prop.params["probability"])
    m = s.model

    def compute(ab, active, starts):
        part = ab.partition
        dec = active & (m.kind[part.action] == ActionKind.DECLARE)
        one = np.ones(part.n_cells)
        return s.cached(("declares-within", id(ab), mask_digest(active), mask_digest(dec), N),
                        lambda: IV.bounded(ab, active, dec, one, one, N, cap=1.0))

    return quantitative(s, prop, compute, "min", p, f"P(a declaration within {N} steps)")


def check_mean_steps_to_declaration(s: Subject, prop, siblings=None) -> Verdict:
    """E[steps to the next declaration] ≤ max_steps (and, with `max_volume`, E[sample volume
    consumed by instruments until then] ≤ max_volume) from every start point.

    Expected-reward interval iteration on the abstraction (reward 1 per step, or the action's
    volume use). The upper iteration needs a sound starting point: if from every reachable
    cell a declaration follows within N steps with probability at least q (a lower bound
    computed first), the number of steps is dominated by N times a geometric count of
    N-step rounds, so E[steps] ≤ N / q; the iteration then only tightens it."""
    need_two_classes(s, prop)
    m = s.model
    T = float(prop.params["max_steps"])
    U = prop.params.get("max_volume")
    rounds_n = 200
    for rnd in range(s.budget.refinements + 1):
        part, ab, active, starts = s.closed_loop(prop.scope, rnd)
        dec = active & (m.kind[part.action] == ActionKind.DECLARE)
        one = np.ones(part.n_cells)
        reach = s.cached(("declares-within", id(ab), mask_digest(active), mask_digest(dec), rounds_n),
                         lambda: IV.bounded(ab, active, dec, one, one, rounds_n, cap=1.0))
        rest = active & ~dec
        q = float(reach.lower[rest].min()) if rest.any() else 1.0
        cap = np.inf if q <= 0 else rounds_n / q * (1 + 1e-9)
        cut = np.zeros(part.n_cells, dtype=bool)
        cut[part.prior_cell] = True
        order = s.levels(ab, active, dec, cut)  # the misclassification bound's order, shared
        steps = IV.unbounded(ab, active, dec, one, one, np.full(part.n_cells, cap), cut,
                             max_sweeps=s.budget.max_sweeps, reward=one, order=order)
        quantities = [("E[steps to a declaration]", steps, T)]
        if U is not None:
            use = np.where(m.kind[part.action] == ActionKind.INSTRUMENT, m.use[part.action], 0).astype(float)
            zero = np.zeros(part.n_cells)
            vol = IV.unbounded(ab, active, dec, zero, zero, np.full(part.n_cells, cap * float(use.max(initial=0))),
                               cut, max_sweeps=s.budget.max_sweeps, reward=use, order=order)
            quantities.append(("E[volume used until a declaration]", vol, float(U)))
        rows: list[dict[str, Any]] = []
        ok_all, bad_any = True, False
        for name, bd, limit in quantities:
            L, H = bd.lower[starts], bd.upper[starts]
            lo, hi = float(L.max(initial=0.0)), float(H.max(initial=0.0))
            ok_all &= hi <= limit
            bad_any |= lo > limit
            rows.append({"quantity": name, "lower": lo, "upper": hi, "limit": limit,
                         "converged": bd.converged, "iterations": bd.iterations,
                         "per_start": per_start(part, starts, L, H)})
        ev = summary(ab, active, rnd, min_declaration_probability_within_200=q,
                     start_points=int(len(starts)), quantities=rows)
        text = "; ".join(f"{r['quantity']} in [{_q(r['lower'])}, {_q(r['upper'])}] (limit {r['limit']:g})"
                         for r in rows)
        lo, hi = rows[0]["lower"], rows[0]["upper"]
        if ok_all or bad_any:
            return Verdict(Status.PROVED if ok_all else Status.VIOLATED, text, lower=lo, upper=hi,
                           evidence=ev, engine="interval value iteration (expected reward)")
    return Verdict(Status.INCONCLUSIVE, f"{text}: straddles a limit after {s.budget.refinements} "
                   "grid refinements", lower=lo, upper=hi, evidence=ev,
                   engine="interval value iteration (expected reward)")


def _q(v: float) -> str:
    """An expected quantity as text, an unbounded one as ∞ (not "inf")."""
    return ("∞" if v > 0 else "-∞") if np.isinf(v) else f"{v:.4g}"
