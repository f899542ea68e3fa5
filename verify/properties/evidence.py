"""`evidence_before_declaration`: at least k instrument outcomes since the sample started
before any declaration (reachability in the product of the cell graph with a counter)."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from lifedet.model import ActionKind
from verify.abstraction.counter import counter_product
from verify.abstraction.graph import Abstraction, EdgeKind
from verify.properties.common import need_two_classes
from verify.properties.risk import Event, check_event
from verify.properties.search import Candidates, likely_paths
from verify.subject import Subject
from verify.verdict import Status, Trace, Verdict


def check_evidence_before_declaration(s: Subject, prop, siblings=None) -> Verdict:
    """At least k informative instrument outcomes since the sample started (at the start
    point, an accumulation or a declaration) before any declaration: reachability in the
    product of the cell graph with a counter 0..k."""
    need_two_classes(s, prop)
    k = int(prop.params["min_outcomes"])
    m = s.model

    def find(ab: Abstraction, active: np.ndarray):
        part = ab.partition
        C = ab.n_cells
        n = (k + 1) * C
        prod_g = counter_product(ab, k)
        starts = s.starts(part, prop.scope)
        starts = starts[active[starts]]
        dec = m.kind[part.action] == ActionKind.DECLARE
        bad = np.zeros(n, dtype=bool)
        for j in range(k):
            bad[j * C:(j + 1) * C] = dec & active
        reached = prod_g.reach(starts)  # the product graph's reachability, from the base arrays
        info = {"product_nodes": int(n), "counter_levels": k + 1,
                "bad_product_nodes_reached": int((bad & reached).sum())}
        if not (bad & reached).any():
            return Candidates([], info)
        # the weighted product graph, for the most probable paths: the counter step depends on
        # the source cell's action only, so product row j·C + c is base row c with its columns
        # moved to one level — CSR assembled level by level
        g = ab.weighted_from(active)
        kind_c = np.full(C, int(EdgeKind.DECLARE), dtype=np.int64)
        kind_c[ab.src] = ab.kind
        idx = np.int32 if n < 2 ** 31 and (k + 1) * g.nnz < 2 ** 31 else np.int64
        per_row = np.diff(g.indptr)
        indptr = np.concatenate([g.indptr[:-1].astype(idx) + j * g.nnz for j in range(k + 1)] +
                                [np.array([(k + 1) * g.nnz], dtype=idx)])
        indices = np.empty((k + 1) * g.nnz, dtype=idx)
        for j in range(k + 1):
            shift = (prod_g.level_of(kind_c, j) * C).astype(idx)
            np.add(g.indices, np.repeat(shift, per_row), out=indices[j * g.nnz:(j + 1) * g.nnz])
        prod = sp.csr_matrix((np.tile(g.data, k + 1), indices, indptr), shape=(n, n))
        del g, indices, indptr
        paths = likely_paths(prod, starts, bad & reached, s.budget.candidates)
        return Candidates([[c % C for c in p] for p in paths], info)

    def final(x, b, a):
        return m.kind[a] == ActionKind.DECLARE

    def post(v: Verdict) -> Verdict:
        if v.status != Status.VIOLATED or v.trace is None:
            return v
        n_since = _outcomes_since_start(m, v.trace)
        if n_since >= k:  # the exact count must confirm
            return Verdict(Status.INCONCLUSIVE, "replayed trace declares after enough outcomes",
                           evidence=v.evidence, engine=v.engine)
        return Verdict(v.status, v.reason + f"; {n_since} outcome(s) since the sample started",
                       exact=True, trace=v.trace, evidence={**v.evidence, "outcomes_before_declaration": n_since},
                       engine=v.engine)

    def event(ab: Abstraction, active: np.ndarray, starts: np.ndarray) -> Event:
        prod = counter_product(ab, k)
        dec = m.kind[ab.partition.action] == ActionKind.DECLARE
        reach = prod.reach(starts)  # product nodes the scope's starts reach
        bad = prod.lift(dec & active, range(k)) & reach  # a declaration at counter level < k
        return Event(prod, reach, bad, bad, prod.lift(dec), starts)

    return check_event(s, prop, f"reachable declaration after fewer than {k} outcomes", event,
                       find, final, post)

def _outcomes_since_start(m, trace: Trace) -> int:
    n = 0
    for st in trace.steps[:-1]:
        kd = m.kind[st.action]
        if kd == ActionKind.INSTRUMENT and st.outcome is not None:
            n += 1
        elif kd in (ActionKind.ACCUMULATE, ActionKind.DECLARE):
            n = 0
    return n
