"""One checker per property kind; each returns a Verdict with its evidence.

A kind is declared by a `Kind` record: its parameters (name, type, required, check), the
scopes it handles and its checker. `verify.specs` validates spec files against these records;
a checker is only called with parameters and a scope its record accepts.

Region kinds (`feasible_actions`, `declaration_confidence`, `threshold_structure` in scope
`all`) are decided on the exact regions (`verify.regions`), with z3 as the second opinion
(the engine for more than two hidden classes). Every other check runs on the sound abstraction
(`verify.reach`): a property that holds there is PROVED; an abstract counterexample is replayed
on concrete beliefs (`verify.replay`) and becomes VIOLATED with its exact trace, or the cells
on its path are split and the check repeated, up to the budget, then INCONCLUSIVE.
Quantitative kinds get sound lower and upper bounds by interval value iteration
(`verify.interval_iteration`) and refine the whole grid while the bounds straddle the
threshold.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Callable, Mapping

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from lifedet.errors import InputError
from lifedet.model import ActionKind
from verify import interval_iteration as IV
from verify import regions as RG
from verify.cells import Partition
from verify.counterexamples import Candidates, bad_cells_finder, likely_paths, scope_starts, search, summary
from verify.reach import Abstraction, EdgeKind, reach_mask
from verify.region_checks import region_check
from verify.subject import Scope, Subject
from verify.verdict import Status, Trace, Verdict


@dataclass(frozen=True)
class Param:
    name: str
    type: str  # 'int' | 'number' | 'probability' | 'str' | 'list[str]' | 'table[probability]'
    required: bool = True
    doc: str = ""


@dataclass(frozen=True)
class Kind:
    name: str
    params: tuple[Param, ...]
    scopes: tuple[Scope, ...]
    check: Callable[..., Verdict]
    doc: str
    declaration_safety: bool = False  # a "never a wrong declaration" kind: needs a liveness pair
    liveness: bool = False  # a time-to-declaration kind


def _need_two_classes(s: Subject, prop) -> None:
    if not s.two_class:
        raise InputError(f"{prop.source}: property '{prop.id}': kind {prop.kind} in scope "
                         f"{prop.scope.value} needs a model with two hidden classes")


# ---------------------------------------------------------------------------------------------
# feasible_actions


def check_feasible_actions(s: Subject, prop, siblings=None) -> Verdict:
    m = s.model
    if prop.scope == Scope.ALL:
        return region_check(s, prop, "infeasible instrument",
                             lambda x: [RG.RegionWitness(x, (p.witness(),), (p.action,), (p,),
                                                          f"{m.action_names[p.action]} needs volume {int(m.use[p.action])}")
                                        for p in RG.infeasible_pieces(s.regions, m.feasible, x)],
                             lambda x, A, act: _smt_infeasible(s, x, A, act))
    _need_two_classes(s, prop)

    def bad(ab, active):
        part = ab.partition
        return ~m.feasible[part.action, part.volume]

    return search(s, prop.scope, bad_cells_finder(s, prop.scope, bad),
                   lambda x, b, a: not m.feasible[a, x], "reachable infeasible instrument use")


def _smt_infeasible(s: Subject, x: int, A, act):
    from verify import smt

    bad = {int(a) for a in np.unique(act) if not s.model.feasible[a, x]}
    return None if not bad else smt.find_action(A, act, bad)


# ---------------------------------------------------------------------------------------------
# declares_eventually


def check_declares_eventually(s: Subject, prop, siblings=None) -> Verdict:
    """Every bottom strongly connected component of the closed loop contains a declaration.

    Sound test: the adversary picks, for every outcome group, any of the cells its image
    overlaps, and any end of the cell (so outcomes of probability 0 there may vanish). Cells
    from which it can avoid declarations forever (Prob0E, a greatest fixpoint) must not be
    reachable. A concrete violation is a belief, reached by a concrete path, in a cell that
    cannot reach any declaration at all (a closed set: no concrete continuation declares)."""
    _need_two_classes(s, prop)
    m = s.model

    def find(ab: Abstraction, active: np.ndarray):
        part = ab.partition
        dec = active & (m.kind[part.action] == ActionKind.DECLARE)
        can = reach_mask(ab.adjacency.T.tocsr(), np.flatnonzero(dec)) if dec.any() else np.zeros_like(dec)
        never = active & ~can
        avoid = _prob0e(ab, active & ~dec)
        info = {"declaring_cells": int(dec.sum()), "cells_that_cannot_declare": int(never.sum()),
                "cells_that_may_avoid_declaring": int(avoid.sum()),
                "bottom_components_without_declaration": _bottom_components(ab, never)}
        target = never if never.any() else avoid
        if not target.any():
            return Candidates([], info, proof="every reachable cell declares with probability 1 "
                              "however the abstraction's choices are resolved (no cell can avoid declaring)")
        paths = likely_paths(ab.weighted, scope_starts(s, ab, active, prop.scope), target,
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
    if b in s.regions.volumes[x].points:
        deg = np.flatnonzero((part.lo[a0:e0] == part.hi[a0:e0]) & (part.lo[a0:e0] == l))
        return a0 + deg
    c = part.near(x, l, 1e-9)
    return c[(part.lo[c] < part.hi[c]) & (part.action[c] == a)]


def _prob0e(ab: Abstraction, R0: np.ndarray) -> np.ndarray:
    """Greatest set R ⊆ R0 such that every cell of R has an end e where every hyperedge of
    positive probability at e has a target in R: from R an adversary can avoid leaving R."""
    R = R0.copy()
    src, plo, phi = ab.src, ab.p_lo > 0, ab.p_hi > 0
    idx = ab.tstart[:-1]
    while True:
        hit = np.maximum.reduceat(R[ab.tgt].astype(np.int8), idx) > 0
        bad_lo = np.bincount(src, weights=(plo & ~hit), minlength=ab.n_cells) > 0
        bad_hi = np.bincount(src, weights=(phi & ~hit), minlength=ab.n_cells) > 0
        new = R & ~(bad_lo & bad_hi)
        if np.array_equal(new, R):
            return R
        R = new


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


# ---------------------------------------------------------------------------------------------
# quantitative: declares_within, misclassification_bound


def _quantitative(s: Subject, prop, compute: Callable[[Abstraction, np.ndarray, np.ndarray], IV.Bounds],
                  worst: str, threshold: float, what: str) -> Verdict:
    """Bounds at the scope's start cells; the worst start decides. `worst` is 'min' (a lower
    limit on the quantity) or 'max' (an upper limit). The grid is refined globally while the
    bounds straddle the threshold."""
    _need_two_classes(s, prop)
    for rnd in range(s.budget.refinements + 1):
        part = s.partition(refine=rnd)
        ab = s.abstraction(part, prop.scope)
        active = s.active(ab, prop.scope)
        starts = s.starts(part, prop.scope)
        starts = starts[active[starts]]
        bd = compute(ab, active, starts)
        L = np.clip(bd.lower[starts], 0.0, 1.0)
        U = np.clip(bd.upper[starts], 0.0, 1.0)
        if worst == "min":
            k = int(np.argmin(L))
            lo, hi = float(L.min()), float(U.min())
            ok, bad = lo >= threshold, hi < threshold
            kb = int(np.argmin(U))
        else:
            k = int(np.argmax(U))
            lo, hi = float(L.max()), float(U.max())
            ok, bad = hi <= threshold, lo > threshold
            kb = int(np.argmax(L))
        ev = summary(ab, active, rnd, iterations=bd.iterations, converged=bd.converged,
                      threshold=threshold, quantity=f"{worst} over start points of {what}",
                      start_points=int(len(starts)),
                      worst_start=part.describe(int(starts[kb if bad else k])),
                      per_start=_per_start(part, starts, L, U))
        if not (ok or bad) and 2 * int(active[ab.src].sum()) > s.budget.max_hyperedges:
            return Verdict(Status.INCONCLUSIVE, f"{what} in [{lo:.6g}, {hi:.6g}] straddles {threshold:g}; "
                           f"a finer grid would exceed {s.budget.max_hyperedges} abstract transitions",
                           lower=lo, upper=hi, evidence=ev, engine="interval value iteration")
        if ok or bad:
            c = int(starts[kb if bad else k])
            where = f"volume {int(part.volume[c])}"
            return Verdict(Status.PROVED if ok else Status.VIOLATED,
                           f"{what} in [{lo:.6g}, {hi:.6g}] "
                           f"({'meets' if ok else 'fails'} {'≥' if worst == 'min' else '≤'} {threshold:g}; "
                           f"worst start: {where})", lower=lo, upper=hi, exact=lo == hi,
                           evidence=ev, engine="interval value iteration")
    return Verdict(Status.INCONCLUSIVE, f"{what} in [{lo:.6g}, {hi:.6g}] straddles {threshold:g} after "
                   f"{s.budget.refinements} grid refinements", lower=lo, upper=hi, evidence=ev,
                   engine="interval value iteration")


def _per_start(part: Partition, starts: np.ndarray, L: np.ndarray, U: np.ndarray) -> list[dict]:
    if len(starts) > 200:
        return []
    return [{"volume": int(part.volume[c]), "lower": float(l), "upper": float(u)}
            for c, l, u in zip(starts, L, U)]


def check_declares_within(s: Subject, prop, siblings=None) -> Verdict:
    N, p = int(prop.params["steps"]), float(prop.params["probability"])
    m = s.model

    def compute(ab, active, starts):
        part = ab.partition
        dec = active & (m.kind[part.action] == ActionKind.DECLARE)
        one = np.ones(part.n_cells)
        return IV.bounded(ab, active, dec, one, one, N)

    return _quantitative(s, prop, compute, "min", p, f"P(a declaration within {N} steps)")


def check_misclassification(s: Subject, prop, siblings=None) -> Verdict:
    eps = float(prop.params["epsilon"])
    m = s.model

    def compute(ab, active, starts):
        part = ab.partition
        dec = active & (m.kind[part.action] == ActionKind.DECLARE)
        y = m.declares[part.action]
        bl, bh = part.b_lo, part.b_hi
        # P(wrong | declare class y at b): b for class 0, 1 - b for class 1 (linear in b)
        wl = np.where(y == 1, 1 - bh, bl)
        wh = np.where(y == 1, 1 - bl, bh)
        can = reach_mask(ab.adjacency.T.tocsr(), np.flatnonzero(dec)) if dec.any() else dec
        cut = np.zeros(part.n_cells, dtype=bool)
        cut[part.prior_cell] = True
        return IV.unbounded(ab, active, dec, wl, wh, can.astype(float), cut,
                            max_sweeps=s.budget.max_sweeps)

    return _quantitative(s, prop, compute, "max", eps,
                         "P(the first declaration after a sample starts is wrong)")


# ---------------------------------------------------------------------------------------------
# declaration_confidence


def _min_posterior(s: Subject, prop) -> dict[int, float]:
    names = s.model.hidden_states
    out = {}
    for k, v in prop.params["min_posterior"].items():
        if k not in names:
            raise InputError(f"{prop.source}: property '{prop.id}': key 'min_posterior.{k}': "
                             f"unknown hidden class (expected one of {', '.join(names)})")
        out[names.index(k)] = float(v)
    return out


def check_declaration_confidence(s: Subject, prop, siblings=None) -> Verdict:
    m = s.model
    mp = _min_posterior(s, prop)
    if prop.scope == Scope.ALL:
        return region_check(s, prop, "declaration below its confidence threshold",
                             lambda x: RG.confidence_defects(s.regions, x, m.declares, mp),
                             lambda x, A, act: _smt_confidence(s, x, A, act, mp))
    _need_two_classes(s, prop)

    def bad(ab, active):
        part = ab.partition
        y = m.declares[part.action]
        rep = np.where(part.lo == part.hi, part.lo,
                       np.where(np.isinf(part.lo), part.hi - 1, np.where(np.isinf(part.hi), part.lo + 1,
                                                                          0.5 * (part.lo + part.hi))))
        out = np.zeros(part.n_cells, dtype=bool)
        for cls, t in mp.items():
            lt = math.log(t) - math.log1p(-t) if 0 < t < 1 else (-math.inf if t <= 0 else math.inf)
            if cls == 1:
                out |= (y == 1) & (rep < lt)
            elif cls == 0:
                out |= (y == 0) & (rep > -lt)
        return out

    def final(x, b, a):
        y = int(m.declares[a])
        if y not in mp:
            return False
        post = b if y == 1 else 1 - b
        return post < Fraction(mp[y])

    return search(s, prop.scope, bad_cells_finder(s, prop.scope, bad), final,
                   "reachable declaration below its confidence threshold")


def _smt_confidence(s: Subject, x: int, A, act, mp: dict[int, float]):
    from verify import smt

    for d in np.unique(act):
        y = int(s.model.declares[d])
        if y in mp:
            w = smt.find_action(A, act, int(d), below=(y, Fraction(mp[y])))
            if w is not None:
                return w
    return None


# ---------------------------------------------------------------------------------------------
# evidence_before_declaration


def check_evidence(s: Subject, prop, siblings=None) -> Verdict:
    """At least k informative instrument outcomes since the sample started (at the start
    point, an accumulation or a declaration) before any declaration: reachability in the
    product of the cell graph with a counter 0..k."""
    _need_two_classes(s, prop)
    k = int(prop.params["min_outcomes"])
    m = s.model

    def find(ab: Abstraction, active: np.ndarray):
        part = ab.partition
        C = ab.n_cells
        g = ab.weighted.tocoo()
        es, et, w = g.row, g.col, g.data
        # the counter step depends on the source cell's action only
        kind_c = np.full(C, int(EdgeKind.DECLARE), dtype=np.int64)
        kind_c[ab.src] = ab.kind
        kind = kind_c[es]
        rows, cols, ws = [], [], []
        for j in range(k + 1):
            jn = np.where(kind == EdgeKind.OUTCOME, min(j + 1, k), np.where(kind == EdgeKind.SILENT, j, 0))
            rows.append(j * C + es), cols.append(jn * C + et), ws.append(w)
        n = (k + 1) * C
        prod = sp.csr_matrix((np.concatenate(ws), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
        starts = s.starts(part, prop.scope)
        starts = starts[active[starts]]
        dec = m.kind[part.action] == ActionKind.DECLARE
        bad = np.zeros(n, dtype=bool)
        for j in range(k):
            bad[j * C:(j + 1) * C] = dec & active
        reached = reach_mask(prod, starts)
        info = {"product_nodes": int(n), "counter_levels": k + 1,
                "bad_product_nodes_reached": int((bad & reached).sum())}
        paths = likely_paths(prod, starts, bad & reached, s.budget.candidates)
        return Candidates([[c % C for c in p] for p in paths], info)

    def final(x, b, a):
        return m.kind[a] == ActionKind.DECLARE

    v = search(s, prop.scope, find, final, f"reachable declaration after fewer than {k} outcomes")
    if v.status == Status.VIOLATED and v.trace is not None:
        n_since = _outcomes_since_start(m, v.trace)
        if n_since >= k:  # the exact count must confirm
            return Verdict(Status.INCONCLUSIVE, "replayed trace declares after enough outcomes",
                           evidence=v.evidence, engine=v.engine)
        return Verdict(v.status, v.reason + f"; {n_since} outcome(s) since the sample started",
                       exact=True, trace=v.trace, evidence={**v.evidence, "outcomes_before_declaration": n_since},
                       engine=v.engine)
    return v


def _outcomes_since_start(m, trace: Trace) -> int:
    n = 0
    for st in trace.steps[:-1]:
        kd = m.kind[st.action]
        if kd == ActionKind.INSTRUMENT and st.outcome is not None:
            n += 1
        elif kd in (ActionKind.ACCUMULATE, ActionKind.DECLARE):
            n = 0
    return n


# ---------------------------------------------------------------------------------------------
# threshold_structure


def check_threshold_structure(s: Subject, prop, siblings=None) -> Verdict:
    m = s.model
    if prop.scope == Scope.ALL:
        return region_check(s, prop, "declaration region that is not a threshold interval",
                             lambda x: RG.threshold_defects(s.regions, x, m.declares),
                             lambda x, A, act: _smt_threshold(s, x, A, act))
    _need_two_classes(s, prop)
    # per volume and declaration d of class y: d must act only above (y = 1) the highest belief
    # where another action acts, or only below (y = 0) the lowest one
    limits: dict[int, list[tuple[int, int, Fraction]]] = {}
    wit: dict[int, RG.RegionWitness] = {}
    for x in range(m.n_volumes):
        ws = RG.threshold_defects(s.regions, x, m.declares)
        if not ws:
            continue
        wit[x] = ws[0]
        pieces = s.regions.pieces(x)
        for d in np.flatnonzero(m.declares >= 0):
            y = int(m.declares[d])
            other = [p for p in pieces if p.action != d]
            if not other or y not in (0, 1):
                continue
            limits.setdefault(x, []).append((int(d), y, max(p.hi for p in other) if y == 1
                                             else min(p.lo for p in other)))

    def bad(ab, active):
        part = ab.partition
        out = np.zeros(part.n_cells, dtype=bool)
        for x, rs in limits.items():
            a, e = int(part.start[x]), int(part.start[x + 1])
            for d, y, lim in rs:
                ll = RG.logit(lim)
                on = part.action[a:e] == d
                out[a:e] |= on & ((part.lo[a:e] < ll) if y == 1 else (part.hi[a:e] > ll))
        return out

    def final(x, b, a):
        if x not in wit or not RG.recheck_witness(s.policy, wit[x]):
            return False
        for d, y, lim in limits.get(x, []):
            if a == d and ((y == 1 and b < lim) or (y == 0 and b > lim)):
                return True
        return False

    v = search(s, prop.scope, bad_cells_finder(s, prop.scope, bad), final,
                "reachable belief in a declaration island or out-of-order declaration region")
    if v.status == Status.VIOLATED and v.trace is not None:
        x = v.trace.steps[-1].volume
        return Verdict(v.status, v.reason, exact=True, trace=v.trace,
                       evidence={**v.evidence, "region_witness": wit[x].as_dict()}, engine=v.engine)
    return v


def _smt_threshold(s: Subject, x: int, A, act):
    from verify import smt

    for d in np.flatnonzero(s.model.declares >= 0):
        w = smt.threshold_defect(A, act, int(d), int(s.model.declares[d]))
        if w is not None:
            return w
    return None


# ---------------------------------------------------------------------------------------------
# robust_to


def check_robust_to(s: Subject, prop, siblings: Mapping[str, Any] | None = None) -> Verdict:
    """Re-check the listed properties with the same policy against a changed environment."""
    from lifedet import mission as M
    from lifedet.model import build_model

    params = prop.params
    if s.mission is None:
        raise InputError(f"{prop.source}: property '{prop.id}': robust_to needs the mission")
    if "mission" in params:
        path = params["mission"]
        mission = M.load(path)
        change = f"mission {path}"
    else:
        mission = s.mission.with_overrides(accumulation_rate=float(params["accumulation_rate"]))
        change = f"accumulation rate {params['accumulation_rate']:g}"
    model = build_model(mission, likelihoods=None if "mission" in params else s.model.likelihoods)
    s.policy.check_model(model, f"{prop.source}: property '{prop.id}'")
    sub = s.with_model(model, mission)
    out, worst = [], Status.PROVED
    for pid in params["properties"]:
        q = (siblings or {}).get(pid)
        if q is None:
            raise InputError(f"{prop.source}: property '{prop.id}': key 'properties': unknown id '{pid}'")
        v = KINDS[q.kind].check(sub, q, siblings)
        out.append({"id": pid, "kind": q.kind, "scope": q.scope.value, **v.as_dict()})
        worst = max(worst, v.status)
    reason = f"under {change}: " + ", ".join(f"{o['id']} {o['status']}" for o in out)
    return Verdict(worst, reason, evidence={"environment": change, "fingerprint": model.fingerprint,
                                            "verdicts": out}, engine="re-check")


# ---------------------------------------------------------------------------------------------
# the registry

_ANY = (Scope.REACHABLE, Scope.RESETS, Scope.ALL)
_LOOP = (Scope.REACHABLE, Scope.RESETS)

KINDS: dict[str, Kind] = {k.name: k for k in (
    Kind("feasible_actions", (), _ANY, check_feasible_actions,
         "never an instrument whose volume use exceeds the chamber volume"),
    Kind("declares_eventually", (), _ANY, check_declares_eventually,
         "with probability 1 a declaration follows (every bottom SCC of the closed loop declares)",
         liveness=True),
    Kind("declares_within", (Param("steps", "int", doc="N ≥ 1"),
                             Param("probability", "probability", doc="p in [0, 1]")),
         _ANY, check_declares_within, "P(a declaration within N steps) ≥ p from every start point",
         liveness=True),
    Kind("declaration_confidence", (Param("min_posterior", "table[probability]",
                                          doc="hidden class -> minimum posterior of the declared class"),),
         _ANY, check_declaration_confidence,
         "declare class y only when P(y) ≥ min_posterior[y]", declaration_safety=True),
    Kind("evidence_before_declaration", (Param("min_outcomes", "int", doc="k ≥ 1"),), _LOOP,
         check_evidence, "at least k instrument outcomes since the sample started before a declaration",
         declaration_safety=True),
    Kind("threshold_structure", (), _ANY, check_threshold_structure,
         "per volume the biotic region is one upper interval and the abiotic region one lower interval",
         declaration_safety=True),
    Kind("misclassification_bound", (Param("epsilon", "probability"),), _ANY, check_misclassification,
         "P(the first declaration after a sample starts is wrong) ≤ ε from every start point",
         declaration_safety=True),
    Kind("robust_to", (Param("properties", "list[str]"),
                       Param("accumulation_rate", "number", required=False),
                       Param("mission", "str", required=False)),
         _ANY, check_robust_to, "re-check listed properties under a changed environment"),
)}


def thresholds_of(props) -> tuple[float, ...]:
    """Belief values (P(class 1)) the partition must cut at, for declaration_confidence."""
    out = []
    for p in props:
        if p.kind == "declaration_confidence":
            for cls, t in p.params["min_posterior"].items():
                out += [float(t), 1.0 - float(t)]
    return tuple(v for v in out if 0 < v < 1)


def run(s: Subject, props, on_done: Callable | None = None) -> list[tuple[Any, Verdict, float]]:
    """Check every property; (property, verdict, seconds) in spec order."""
    import time

    byid = {p.id: p for p in props}
    out = []
    for p in props:
        t = time.perf_counter()
        v = KINDS[p.kind].check(s, p, byid)
        s.drop_refined()
        dt = time.perf_counter() - t
        out.append((p, v, dt))
        if on_done is not None:
            on_done(p, v, dt)
    return out
