"""What is verified: one model and one policy, with everything derived from them.

Derived structures (exact regions, outcome groups, cell partitions, abstractions) are computed
once per run and shared by the checkers; they live in this object, never in module globals.
Scopes name the start points: `reachable` = the operational start (empty chamber, prior
belief; with resources the initial energy), `resets` = the prior wherever a new sample can
start (every volume; with resources age 0 at every energy above the reserve), `all` = every cell of every state.
"""
from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from fractions import Fraction
from functools import cached_property

import numpy as np

from lifedet.model import Model
from lifedet.policy import AlphaVectorPolicy
from verify.abstraction.cells import Partition, Resolution, build_partition
from verify.abstraction.graph import Abstraction, build_abstraction, outcome_groups, same_but_kernel, with_kernel
from verify.abstraction.iteration import levels as sweep_order
from verify.abstraction.reach import reach_backward, reach_forward
from verify.arithmetic import logit_bracket
from verify.regions.exact import ExactRegions, certify


def mask_digest(mask: np.ndarray) -> str:
    """A short key for a cell mask (results computed for a mask are shared by that key)."""
    return hashlib.sha256(np.packbits(mask).tobytes()).hexdigest()


class Scope(str, Enum):
    REACHABLE = "reachable"
    RESETS = "resets"
    ALL = "all"


@dataclass(frozen=True)
class Budget:
    """Effort limits of a run (frozen: the same for every checker)."""

    refinements: int = 3  # rounds of cell refinement before INCONCLUSIVE
    candidates: int = 12  # abstract counterexamples replayed per round
    replay_states: int = 4000  # concrete beliefs kept per replay step
    resolution: Resolution = field(default_factory=Resolution)
    smt: bool = True  # z3 second opinion on region properties (two classes)
    max_sweeps: int = 2000  # interval value iteration
    max_hyperedges: int = 6_000_000  # no global grid refinement beyond this (memory)


class Subject:
    """The model and the policy under verification, plus the run's caches."""

    def __init__(self, model: Model, policy: AlphaVectorPolicy, mission=None,
                 budget: Budget = Budget(), thresholds: tuple[float, ...] = ()):
        self.model, self.policy, self.mission, self.budget = model, policy, mission, budget
        self.thresholds = tuple(sorted(set(float(t) for t in thresholds)))
        self._partitions: dict = {}
        self._abstractions: dict = {}
        self._results: dict = {}
        self._ahead: dict = {}  # key -> _Ahead: results computed in a background thread
        self._kernel_of: Subject | None = None  # same dynamics but the plume kernel (robust_to)
        self.timings: dict[str, float] = {}

    @property
    def two_class(self) -> bool:
        return self.model.n_hidden == 2

    @cached_property
    def regions(self) -> ExactRegions:
        t = time.perf_counter()
        er = certify(self.policy)
        self.timings["regions_s"] = time.perf_counter() - t
        return er

    @cached_property
    def groups(self):
        return outcome_groups(self.model)

    def partition(self, splits: Mapping[int, Sequence[float]] | None = None, refine: int = 0) -> Partition:
        """Cells for this run: the budget's grid (spacing halved `refine` times), property
        thresholds cut at every volume, and `splits` from counterexample refinement."""
        key = (tuple(sorted((k, tuple(sorted(v))) for k, v in (splits or {}).items())), refine)
        if key not in self._partitions:
            r = self.budget.resolution
            res = Resolution(r.spacing / 2 ** refine, r.half_width, r.outer_spacing / 2 ** refine,
                             r.outer_limit, r.refine_levels)
            # each threshold cut at the two doubles that bracket its exact log-odds: every other
            # cell lies wholly on one side of it (`properties.confidence.below_threshold_masks`)
            thr = np.array([d for t in self.thresholds if 0 < t < 1 for d in logit_bracket(Fraction(t))])
            sp = {k: np.array(v) for k, v in (splits or {}).items()}
            t = time.perf_counter()
            self._partitions[key] = build_partition(self.policy, self.regions, self.model.prior, res, thr, sp)
            self.timings["partition_s"] = self.timings.get("partition_s", 0.0) + time.perf_counter() - t
        return self._partitions[key]

    @cached_property
    def reset_states(self) -> np.ndarray:
        """Observed states where a new sample can start: every volume level; with resources
        age 0 at every energy level the reserve allows (below it only a breach of the floor
        leads, which `energy_floor` reports; `lifedet.observed`); with a counter, no outcome
        yet."""
        sp = self.model.space
        return np.flatnonzero((sp.age == 0) & (sp.energy >= sp.reserve) & (sp.count == 0))

    @cached_property
    def loop_states(self) -> np.ndarray:
        """Observed states where the loop scopes start: the start state and every reset state.
        Without resources that is every volume; with them a small share of the product (age 0,
        energy at or above the reserve), so the abstraction of the loop scopes is expanded from
        these priors only and not from every observed state's."""
        return np.union1d([self.model.start_state], self.reset_states)

    def abstraction(self, part: Partition, scope: Scope) -> Abstraction:
        """The abstraction of `part` expanded from the loop scopes' prior cells (serves
        `reachable` and `resets`) or from every cell (`all`)."""
        everything = scope == Scope.ALL
        key = (id(part), everything)
        if key not in self._abstractions:
            starts = np.arange(part.n_cells) if everything else part.prior_cell[self.loop_states]
            t = time.perf_counter()
            base = self._kernel_of
            # `with_kernel` needs every prior cell among the starts: accumulation may lead to
            # any of them under another kernel
            if (base is not None and key in base._abstractions
                    and (everything or len(self.loop_states) == len(part.prior_cell))):
                # another plume rate: the parent's abstraction with its accumulation replaced
                self._abstractions[key] = with_kernel(base._abstractions[key], self.model)
            else:
                self._abstractions[key] = build_abstraction(self.model, self.policy, part, starts, self.groups)
            self.timings["abstraction_s"] = self.timings.get("abstraction_s", 0.0) + time.perf_counter() - t
        return self._abstractions[key]

    def starts(self, part: Partition, scope: Scope) -> np.ndarray:
        if scope == Scope.REACHABLE:
            return part.prior_cell[[self.model.start_state]]
        if scope == Scope.RESETS:
            return part.prior_cell[self.reset_states]
        return np.arange(part.n_cells)

    def active(self, ab: Abstraction, scope: Scope) -> np.ndarray:
        """Cells reachable in the scope's closed loop (declarations reset to the prior); computed
        once per abstraction and scope (most properties ask), a fresh copy returned."""
        if scope == Scope.ALL:
            return ab.reached.copy()
        return self.cached(("active", id(ab), scope),
                           lambda: reach_forward(ab, self.starts(ab.partition, scope))).copy()

    def closed_loop(self, scope: Scope, refine: int = 0) -> tuple[Partition, Abstraction, np.ndarray, np.ndarray]:
        """What a quantitative checker starts from at refinement round `refine`: the partition,
        its abstraction, the scope's active cells and its start cells among them."""
        part = self.partition(refine=refine)
        ab = self.abstraction(part, scope)
        active = self.active(ab, scope)
        starts = self.starts(part, scope)
        return part, ab, active, starts[active[starts]]

    def can_reach(self, ab: Abstraction, targets: np.ndarray) -> np.ndarray:
        """Cells of `ab` from which some cell of `targets` is reachable (a fresh copy; shared
        by the checkers that ask for the same targets, e.g. every cell that declares)."""
        return self.cached(("can-reach", id(ab), mask_digest(targets)),
                           lambda: reach_backward(ab, targets)).copy()

    def levels(self, ab: Abstraction, active: np.ndarray, absorbing: np.ndarray, cut: np.ndarray):
        """The sweep order of `unbounded` (`verify.abstraction.iteration.levels`), shared by
        the expected-value checks on the same closed loop."""
        return self.cached(("levels", id(ab), mask_digest(active), mask_digest(absorbing), mask_digest(cut)),
                           lambda: sweep_order(ab, active, absorbing, cut))

    def cached(self, key, compute):
        """A result shared by the checkers of this run (e.g. the probability of one event,
        asked by a qualitative property and its budgeted twin), computed once."""
        if key not in self._results:
            self._results[key] = compute()
        return self._results[key]

    def ahead(self, key, compute: Callable[[], object]) -> None:
        """Start computing `compute()` in a background thread (z3 queries, which run in C
        without the interpreter lock, beside the numpy work of other properties);
        `result_ahead(key)` waits for it. Same answer as computing it on the spot."""
        if key not in self._ahead:
            self._ahead[key] = _Ahead(compute)

    def result_ahead(self, key, compute: Callable[[], object]):
        """The result started by `ahead(key, …)` (its exception re-raised here), else
        `compute()` now."""
        job = self._ahead.pop(key, None)
        return compute() if job is None else job.result()

    def drop_refined(self) -> None:
        """Forget refined partitions and their abstractions (they serve one property only)."""
        base = self._partitions.get(((), 0))
        self._partitions = {} if base is None else {((), 0): base}
        self._abstractions = {k: v for k, v in self._abstractions.items() if base is not None and k[0] == id(base)}
        kept = {id(v) for v in self._abstractions.values()}  # results are keyed by id(abstraction)
        self._results = {k: v for k, v in self._results.items() if k[1] in kept}

    def with_model(self, model: Model, mission=None) -> "Subject":
        """The same policy against another model (robustness checks). The cells depend only on
        the policy, the prior and the thresholds, so the same prior shares this run's
        partitions (and exact regions); abstractions are rebuilt for the new dynamics, or, when
        only the plume kernel differs, derived from this run's (`graph.with_kernel`)."""
        other = Subject(model, self.policy, mission, self.budget, self.thresholds)
        if np.array_equal(model.prior, self.model.prior):
            other._partitions = self._partitions
            if "regions" in self.__dict__:
                other.__dict__["regions"] = self.regions
            if same_but_kernel(self.model, model):  # only the plume rate differs
                other._kernel_of = self
                other.__dict__["groups"] = self.groups
        return other


class _Ahead:
    """One computation in a daemon thread (a daemon: an interrupted run does not wait for it)."""

    def __init__(self, compute: Callable[[], object]):
        self._compute = compute
        self._value: object = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="lifedet-ahead", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            self._value = self._compute()
        except BaseException as e:  # handed to the waiting checker, which raises it
            self._error = e

    def result(self):
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value
