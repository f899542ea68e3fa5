"""`misclassification_bound`: P(the first declaration after a sample starts is wrong) ≤ ε,
with sound bounds from unbounded interval value iteration."""
from __future__ import annotations

import numpy as np

from lifedet.model import ActionKind
from verify.abstraction import iteration as IV
from verify.properties.common import quantitative
from verify.subject import Scope, Subject
from verify.verdict import Verdict


def check_misclassification_bound(s: Subject, prop, siblings=None) -> Verdict:
    eps = float(prop.params["epsilon"])
    m = s.model

    def compute(ab, active, starts):
        # a cell's value does not depend on the scope (the closed loop is the same), and the
        # resets scope's cells include the reachable scope's: compute once for both
        if prop.scope in (Scope.REACHABLE, Scope.RESETS):
            active = s.active(ab, Scope.RESETS)
            return s.cached(("misclassification", id(ab)), lambda: _compute(ab, active))
        return _compute(ab, active)

    def _compute(ab, active):
        part = ab.partition
        dec = active & (m.kind[part.action] == ActionKind.DECLARE)
        y = m.declares[part.action]
        # P(wrong | declare class y at b): b for class 0, 1 − b for class 1 (linear in b), its
        # range over the cell rounded outward (1 − b computed directly, never as 1 − float b)
        bmin, bmax = part.belief_range()
        nmin, nmax = part.nonbelief_range()
        wl = np.where(y == 1, nmin, bmin)
        wh = np.where(y == 1, nmax, bmax)
        can = s.can_reach(ab, dec)
        cut = np.zeros(part.n_cells, dtype=bool)
        cut[part.prior_cell] = True
        return IV.unbounded(ab, active, dec, wl, wh, can.astype(float), cut,
                            max_sweeps=s.budget.max_sweeps, order=s.levels(ab, active, dec, cut))

    return quantitative(s, prop, compute, "max", eps,
                         "P(the first declaration after a sample starts is wrong)")
