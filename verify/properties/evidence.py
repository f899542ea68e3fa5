"""`evidence_before_declaration`: at least k instrument outcomes since the sample started
before any declaration (reachability in the product of the cell graph with a counter)."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from lifedet.model import ActionKind
from verify.abstraction.graph import Abstraction, EdgeKind, counter_product, reach_forward, reach_mask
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
        g = ab.weighted.tocoo()
        es, et, w = g.row, g.col, g.data
        # the counter step depends on the source cell's action only
        kind_c = np.full(C, int(EdgeKind.DECLARE), dtype=np.int64)
        kind_c[ab.src] = ab.kind
        kind = kind_c[es]
        rows, cols, ws = [], [], []
        for j in range(k + 1):
            jn = np.where(kind == EdgeKind.OUTCOME, min(j + 1, k), np.where(kind == EdgeKind.SILENT, j, 0))
            rows.append(j * C + es)
            cols.append(jn * C + et)
            ws.append(w)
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
        reach = reach_forward(prod, starts)  # product nodes the scope's starts reach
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
