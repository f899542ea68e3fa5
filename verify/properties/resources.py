"""`energy_floor` and `sample_loss`: the on-board resources (`[resources]`, `lifedet.resources`).

* `energy_floor` — the battery never falls below its reserve: a cell is bad when its action
  leaves less than the reserve (an action the battery cannot power, or an accumulation drawn
  from the reserve).
* `sample_loss` — a sample is (almost) never lost to age: a cell is bad when its action is an
  instrument run at the age limit (`Model.ends`).

Both are events over cells of the abstraction, so they take every scope and the risk
parameters (`max_probability` over a `horizon`) like `feasible_actions`; a qualitative
violation is a replayed concrete trace whose steps show energy and age (`lifedet.observed`).
"""
from __future__ import annotations

import numpy as np

from lifedet.errors import InputError
from lifedet.model import Model
from lifedet.observed import ProductKernel
from verify.properties.risk import check_event, plain_event
from verify.properties.search import bad_cells_finder
from verify.subject import Subject
from verify.verdict import Verdict


def energy_after(model: Model) -> np.ndarray:
    """(A, X) energy level after each action at each state. Accumulation moves the energy
    deterministically (`ProductKernel.rest_next`), whatever volume the plume gives."""
    sp = model.space
    out = sp.energy[np.where(model.next_volume >= 0, model.next_volume, 0)]
    acc = model.accumulate
    if acc >= 0 and isinstance(model.acc_kernel, ProductKernel):
        out[acc] = sp.energy[model.acc_kernel.rest_next[np.arange(model.n_volumes) % sp.rest]]
    return out


def low_energy(model: Model) -> np.ndarray:
    """(A, X) True where the action leaves the battery below the reserve. From a start at or
    above the reserve (scopes reachable, resets) a state below it is reached only through such
    an action; in scope `all` a start below the reserve is not itself a breach — the question
    there is whether the policy's action leaves the battery below the floor."""
    return energy_after(model) < model.space.reserve


def floor_cells(model: Model):
    """`bad(ab, active)` of `energy_floor`: the cells whose action leaves the battery below the
    reserve (shared with the Storm export, `verify.storm`)."""
    low = low_energy(model)
    return lambda ab, active: low[ab.partition.action, ab.partition.volume]


def loss_cells(model: Model):
    """`bad(ab, active)` of `sample_loss`: the cells whose action is a run at the age limit."""
    ends = model.ends
    return lambda ab, active: ends[ab.partition.action, ab.partition.volume]


def check_energy_floor(s: Subject, prop, siblings=None) -> Verdict:
    m = s.model
    if not m.space.has_energy:
        raise InputError(f"{prop.source}: property '{prop.id}': energy_floor needs a mission with "
                         f"[resources.energy]; {m.name} has none")
    low = low_energy(m)
    bad = floor_cells(m)
    return check_event(s, prop, f"energy below the reserve ({m.space.reserve})", plain_event(m, bad),
                       bad_cells_finder(s, prop.scope, bad), lambda x, b, a: bool(low[a, x]))


def check_sample_loss(s: Subject, prop, siblings=None) -> Verdict:
    m = s.model
    if m.ends is None:
        raise InputError(f"{prop.source}: property '{prop.id}': sample_loss needs a mission with "
                         f"[resources.sample_age]; {m.name} has none")
    ends = m.ends
    bad = loss_cells(m)
    return check_event(s, prop, f"sample lost to age (an instrument run at age {m.space.n_age - 1})",
                       plain_event(m, bad), bad_cells_finder(s, prop.scope, bad),
                       lambda x, b, a: bool(ends[a, x]))
