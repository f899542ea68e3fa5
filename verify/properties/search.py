"""Counterexample-guided refinement on the abstraction, shared by the path properties.

A property describes what a counterexample looks like on one abstraction (`Candidates`: cell
paths from the scope's start cells, most probable first, and the exact check the concrete end
must pass). `search` replays each path on concrete beliefs; the first that survives the exact
re-check makes the verdict VIOLATED with its trace. Where replays fail, the cells on the path
are split at their midpoints and the abstraction is rebuilt, up to the budget's rounds; no
abstract counterexample at all is a proof.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from verify.abstraction.cells import Partition
from verify.abstraction.graph import Abstraction
from verify.abstraction.replay import Replay, extend_lasso, replay_cells
from verify.subject import Scope, Subject
from verify.verdict import Status, Verdict


@dataclass(frozen=True)
class Candidates:
    """What a property's search found on one abstraction: abstract counterexample paths (cell
    sequences from a start cell), counts for the evidence, optionally its own exact final
    check (replaces the default) and the wording of the proof when there are no paths."""

    paths: list[list[int]]
    info: dict[str, Any]
    final: Callable[[int, Fraction, int], bool] | None = None
    proof: str | None = None


def summary(ab: Abstraction, active: np.ndarray, rounds: int, **more) -> dict[str, Any]:
    part = ab.partition
    per_vol = np.diff(part.start)
    # per active cell: its hyperedges hstart[c]:hstart[c+1], their edges tstart[hstart[c]]:…
    c = np.flatnonzero(active)
    h0, h1 = ab.hstart[c], ab.hstart[c + 1]
    return {"cells": int(part.n_cells), "cells_per_volume_min": int(per_vol.min()),
            "reachable_cells": int(len(c)), "hyperedges": int((h1 - h0).sum()),
            "edges": int((ab.tstart[h1] - ab.tstart[h0]).sum()), "refinements": rounds, **more}


def likely_paths(w: sp.csr_matrix, starts: np.ndarray, bad: np.ndarray, limit: int) -> list[list[int]]:
    """Most probable abstract paths (Dijkstra on −log p) from any start to the `limit` bad
    cells that are most probable to reach."""
    dist, pred, _src = csgraph.dijkstra(w, directed=True, indices=np.unique(starts), return_predecessors=True,
                                  min_only=True)
    hit = np.flatnonzero(bad & np.isfinite(dist))
    hit = hit[np.argsort(dist[hit], kind="stable")][:limit]
    return [_path(pred, int(c)) for c in hit]


def _path(pred: np.ndarray, c: int) -> list[int]:
    out = [int(c)]
    while pred[out[-1]] >= 0:  # scipy marks the sources with −9999
        out.append(int(pred[out[-1]]))
    return out[::-1]


def _splits_for(part: Partition, cells: list[int]) -> dict[int, list[float]]:
    """Midpoints that split the non-degenerate cells on a failed path."""
    out: dict[int, list[float]] = {}
    for c in cells:
        lo, hi = float(part.lo[c]), float(part.hi[c])
        if lo == hi:
            continue
        m = hi - 1.0 if math.isinf(lo) else lo + 1.0 if math.isinf(hi) else 0.5 * (lo + hi)
        out.setdefault(int(part.volume[c]), []).append(m)
    return out


def _merge_splits(a: dict, b: dict) -> dict:
    out = {k: list(v) for k, v in a.items()}
    for k, v in b.items():
        out.setdefault(k, []).extend(v)
    return out


def search(s: Subject, scope: Scope, find: Callable[[Abstraction, np.ndarray], Candidates],
            final_check: Callable[[int, Fraction, int], bool], what: str,
            lasso: bool = False) -> Verdict:
    """Counterexample-guided refinement: find abstract paths to bad cells, replay them
    concretely, split the cells where replays fail, repeat."""
    splits: dict[int, list[float]] = {}
    tried = 0
    for rnd in range(s.budget.refinements + 1):
        part = s.partition(splits)
        ab = s.abstraction(part, scope)
        active = s.active(ab, scope)
        found = find(ab, active)
        paths = found.paths
        check = found.final or final_check
        ev = summary(ab, active, rnd, **found.info)
        if not paths:
            return Verdict(Status.PROVED, found.proof or f"no {what} in the sound abstraction",
                           exact=False, evidence=ev, engine="abstraction")
        new: dict[int, list[float]] = {}
        for cells in paths[: s.budget.candidates]:
            tried += 1
            rep: Replay = replay_cells(s.model, s.policy, part, s.groups, cells, check,
                                       max_states=s.budget.replay_states)
            if rep.trace is not None:
                tr = extend_lasso(s.model, s.policy, rep.trace, part.prior_belief) if lasso else rep.trace
                return Verdict(Status.VIOLATED, f"{what}: concrete trace of {len(tr.steps)} steps "
                               f"(probability {tr.probability:.3g})", exact=True, trace=tr,
                               evidence={**ev, "abstract_path": [part.describe(c) for c in cells]},
                               engine="abstraction+replay")
            new = _merge_splits(new, _splits_for(part, cells[: (rep.failed_at or len(cells)) + 1]))
        splits = _merge_splits(splits, new)
    return Verdict(Status.INCONCLUSIVE, f"the abstraction has a {what} but {tried} replays found no "
                   f"concrete one within {s.budget.refinements} refinements", evidence=ev,
                   engine="abstraction+replay")


def bad_cells_finder(s: Subject, scope: Scope, bad_of: Callable[[Abstraction, np.ndarray], np.ndarray]):
    """`find` for search: shortest abstract paths from the scope's starts to the nearest bad
    cells (one path per bad cell, nearest first)."""
    def find(ab: Abstraction, active: np.ndarray):
        bad = bad_of(ab, active) & active
        info = {"bad_cells": int(bad.sum())}
        if not bad.any():
            return Candidates([], info)
        return Candidates(likely_paths(ab.weighted_from(active), scope_starts(s, ab, active, scope), bad,
                                        s.budget.candidates), info)
    return find


def scope_starts(s: Subject, ab: Abstraction, active: np.ndarray, scope: Scope) -> np.ndarray:
    st = s.starts(ab.partition, scope)
    return st[active[st]]
