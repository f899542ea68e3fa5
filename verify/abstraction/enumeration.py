"""Engine (a): exact enumeration of the closed loop's beliefs to a horizon.

Follows concrete beliefs from given start points with their path probabilities, through every
outcome group, declarations absorbing; beliefs of one volume equal within 1e-12 merge. It is
exhaustive only to its horizon and explodes on long horizons (more than 2M beliefs at λ 0.72),
so it serves as the independent check of the abstraction (`verify.abstraction.graph`) on short
horizons and small models, not as a proof engine.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lifedet.model import ActionKind, Model
from lifedet.policy import AlphaVectorPolicy
from verify.abstraction.graph import outcome_groups
from verify.arithmetic import expit


@dataclass(frozen=True)
class Enumeration:
    """Concrete beliefs after each step, from the start points, declarations absorbing.

    `layers[t]` = (volume, log-odds, probability) of the beliefs not yet declared after t
    steps; `declared[t]` the probability of declaring at step t + 1, `wrong[t]` the part of
    it that declares the wrong class."""

    layers: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]
    declared: np.ndarray
    wrong: np.ndarray
    visited_actions: tuple[np.ndarray, ...]  # per step: (n, 3) volume, action, informative flag


def enumerate_beliefs(model: Model, policy: AlphaVectorPolicy, volume: np.ndarray,
                      logodds: np.ndarray, prob: np.ndarray, horizon: int,
                      groups=None, merge_tol: float = 1e-12, max_beliefs: int = 2_000_000) -> Enumeration:
    """Push a distribution over beliefs through `horizon` steps of the closed loop, exactly
    (every outcome group), declarations absorbing; beliefs within `merge_tol` merge."""
    groups = outcome_groups(model) if groups is None else groups
    regions = policy.regions
    prior_l = float(np.log(model.prior[1]) - np.log(model.prior[0]))
    x, l, p = (np.asarray(volume, dtype=np.int64), np.asarray(logodds, dtype=float),
               np.asarray(prob, dtype=float))
    layers, declared, wrong, visited = [(x, l, p)], [], [], []
    for _ in range(horizon):
        b = expit(l)
        a = regions.actions(x, b)
        visited.append(np.stack([x, a, model.informative[a, x].astype(np.int64)], axis=1))
        k = model.kind[a]
        dec = k == ActionKind.DECLARE
        y = model.declares[a[dec]]
        declared.append(float(p[dec].sum()))
        wrong.append(float(np.sum(p[dec] * np.where(y == 1, 1 - b[dec], b[dec]))))
        nx, nl, npb = [], [], []
        acc = k == ActionKind.ACCUMULATE
        if np.any(acc):
            i, xp, pk = model.acc_kernel.edges(x[acc])
            nx.append(xp)
            nl.append(np.full(len(xp), prior_l))
            npb.append(p[acc][i] * pk)
        for ai in np.unique(a[k == ActionKind.INSTRUMENT]):
            m = a == ai
            xs, ls, ps, bs = x[m], l[m], p[m], b[m]
            xn = model.next_volume[ai, xs]
            inf = model.informative[ai, xs]
            kept = np.ones(len(xs), dtype=bool)
            if model.ends is not None:  # runs that lose the sample: a new one at the prior
                gone = model.ends[ai, xs]
                kept = ~gone
                inf = inf & kept
                nx.append(xn[gone])
                nl.append(np.full(int(gone.sum()), prior_l))
                npb.append(ps[gone])
            if np.any(~inf & kept):
                nx.append(xn[~inf & kept])
                nl.append(ls[~inf & kept])
                npb.append(ps[~inf & kept])
            if np.any(inf):
                g = groups[ai]
                pg = (1 - bs[inf])[:, None] * g.lik[None, :, 0] + bs[inf][:, None] * g.lik[None, :, 1]
                ci, gi = np.nonzero(pg > 0)
                with np.errstate(invalid="ignore"):
                    lnew = ls[inf][ci] + g.llr[gi]
                lnew = np.where(np.isnan(lnew), ls[inf][ci], lnew)  # certainty stays certain
                nx.append(xn[inf][ci])
                nl.append(lnew)
                npb.append(ps[inf][ci] * pg[ci, gi])
        if not nx:
            x, l, p = x[:0], l[:0], p[:0]
        else:
            x, l, p = _merge(np.concatenate(nx), np.concatenate(nl), np.concatenate(npb), merge_tol)
        if len(x) > max_beliefs:
            raise MemoryError(f"exact enumeration exceeded {max_beliefs} beliefs")
        layers.append((x, l, p))
    return Enumeration(tuple(layers), np.array(declared), np.array(wrong), tuple(visited))


def _merge(x: np.ndarray, l: np.ndarray, p: np.ndarray, tol: float):
    """Merge beliefs of one volume whose b differ by at most tol (summing probabilities)."""
    b = expit(l)
    order = np.lexsort((b, x))
    x, l, b, p = x[order], l[order], b[order], p[order]
    new = np.ones(len(x), dtype=bool)
    new[1:] = (x[1:] != x[:-1]) | (np.diff(b) > tol)
    idx = np.cumsum(new) - 1
    ps = np.bincount(idx, weights=p)
    return x[new], l[new], ps
