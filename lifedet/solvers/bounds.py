"""Initial bounds shared by the solvers: blind-policy lower bounds and the fast informed bound.

Both are tables over (action, volume, hidden class), valid at every belief: a blind policy's
value vector is a lower bound, and the fast informed bound (FIB; Hauskrecht 2000) is an upper
bound at least as tight as the fully observable MDP value.
"""
from __future__ import annotations

import numpy as np

from lifedet.model import ActionKind, Model


def _fresh_sample(model: Model, a: int, fresh: np.ndarray) -> np.ndarray:
    """Continuation value (X,) after accumulate / reset when a fresh sample is worth `fresh[x']`."""
    if model.kind[a] == ActionKind.ACCUMULATE:
        return model.acc_kernel.matvec(fresh)
    return fresh[model.next_volume[a]]  # reset declaration: prior belief at the next state


def _backup_table(model: Model, a: int, per_class: np.ndarray, fresh: np.ndarray) -> np.ndarray:
    """R + γ·(continuation) for action a, where `per_class[x', y]` is the continuation when the
    hidden class is kept (instruments) and `fresh[x']` the value of a new sample."""
    kind = model.kind[a]
    gamma = model.discount
    if kind == ActionKind.INSTRUMENT:
        nxt = per_class[model.next_volume[a]]
        if model.ends is not None and model.ends[a].any():  # the run loses the sample (age)
            lost = model.ends[a]
            nxt[lost] = 0.0 if model.declaration == "terminal" else \
                fresh[model.next_volume[a, lost]][:, None]
    elif kind == ActionKind.DECLARE and model.declaration == "terminal":
        nxt = np.zeros_like(per_class)
    else:
        nxt = np.repeat(_fresh_sample(model, a, fresh)[:, None], model.n_hidden, axis=1)
    return model.reward[a] + gamma * nxt


def blind_lower_bound(model: Model, tol: float = 1e-13, max_iter: int = 1_000_000) -> np.ndarray:
    """Value of "always take action a" (outcomes ignored), shape (A, X, n_y).

    Iterated upwards from the worst possible value, so every iterate is a valid lower bound on
    the blind policy's value and hence on the optimum."""
    worst = min(model.reward.min(), 0.0) / (1.0 - model.discount)
    out = np.empty(model.reward.shape)
    for a in range(model.n_actions):
        v = np.full(model.reward.shape[1:], worst)
        for _ in range(max_iter):
            nv = _backup_table(model, a, v, v @ model.prior)
            done = np.abs(nv - v).max() < tol
            v = nv
            if done:
                break
        out[a] = v
    return out


def fast_informed_bound(model: Model, tol: float = 1e-13, max_iter: int = 1_000_000) -> np.ndarray:
    """FIB corner values Q(a, x, y), shape (A, X, n_y); the bound at (x, b) is max_a Q(a, x)·b.

    Q(a,s) = R(s,a) + γ Σ_o max_a' Σ_s' T(s'|s,a) O(o|s',a) Q(a',s'). An instrument keeps y,
    so for it FIB equals the MDP bound; after accumulation or a reset the new class is drawn
    from the prior and only the volume is observed, so the max over a' is taken against the
    prior mixture — which is what makes FIB tighter than the MDP here. Iterated downwards from
    an upper bound, so every iterate is a valid upper bound."""
    gamma = model.discount
    top = max(model.reward.max(), 0.0) / (1.0 - gamma)
    Q = np.full(model.reward.shape, top)
    for _ in range(max_iter):
        per_class = Q.max(axis=0)  # (X, ny)
        fresh = (Q @ model.prior).max(axis=0)  # (X,) best single action against the prior
        newQ = np.stack([_backup_table(model, a, per_class, fresh) for a in range(model.n_actions)])
        newQ = np.minimum(newQ, Q)
        done = np.abs(newQ - Q).max() < tol
        Q = newQ
        if done:
            break
    return Q
