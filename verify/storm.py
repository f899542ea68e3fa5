"""A second engine for every probability: Storm re-computes what the interval iteration proves.

Every quantitative verdict comes from one engine we wrote (`verify.abstraction.iteration` on
the abstraction of `verify.abstraction.graph`). This module hands the *same* abstraction to
the probabilistic model checker Storm (through stormpy, an optional extra) and checks that our
proved interval contains Storm's value, property by property (`lifedet verify
--second-opinion storm`).

**What is exported** (`export`). A check bounds V(v) on the nodes v of a graph (the cells of an
abstraction, or the nodes of its counter product): absorbing nodes have a fixed value between
`absorb_lo` and `absorb_hi`, an active non-absorbing node v has the value
r(v) + Σ_h p_h(b) V(successor_h(b)) for its belief b. Storm gets the Markov decision process

* a state per active non-absorbing node v, with one choice per end e of its cell (one choice
  when both ends give the same probabilities): hyperedge h leads with probability p_h(e)
  (`p_lo`, `p_hi`) to the state of its target run, collecting the reward r(v);
* a state per target run T (a contiguous run of cells, shared by every hyperedge with that run),
  with one choice per cell t ∈ T, to t with probability 1;
* a state per absorbing node, with one choice per end value a ∈ {absorb_lo, absorb_hi}: to the
  sink "bad" with probability a and to the sink "done" with 1 − a (for an expected reward: to
  "done", collecting a);
* nodes outside the active set that are not absorbing have value 0 in the iteration: they are
  the sink "done".

The property is `Pmin=? / Pmax=? [F<=2N−1 "bad"]` for "within N steps" (two Storm steps per
step of the closed loop, one more into the sink; t = 1 at the start, as in `IV.bounded`),
`Pmin=? / Pmax=? [F "bad"]` for an unbounded probability, `R{"r"}min=? / max=? [F "done"]` for
an expected reward.

**Why our interval must contain Storm's.** One application of our lower operator is
L(v) = r(v) + min_e Σ_h p_h(e) · min_{t ∈ T(h)} L(t) — exactly the Bellman operator of this
MDP for a minimising scheduler, taken two Storm steps at a time (cell → run → cell); the upper
operator is its maximising twin. The choices are not a relaxation of the abstraction: P(group | b)
is linear in the belief, so its values over a cell form the segment between the two ends (the
two choices and their mixtures), and the successor inside a run is a choice of the abstraction
itself. (A box of per-hyperedge intervals [min(p_lo, p_hi), max(p_lo, p_hi)] — an interval
MDP — would be a looser relaxation; Storm's interval models, robust or cooperative, are not
needed.) So Storm's Pmin and Pmax (Rmin, Rmax) are the least fixpoints (for N steps: the N-step
values) of the very operators our iteration applies, in exact arithmetic and without our
outward rounding: lower ≤ Pmin ≤ Pmax ≤ upper, start by start (our lower iterate rises from 0
to the least fixpoint, our upper one falls from a sound overestimate; both operators are
monotone). So ours contains Storm's, and equals it up to our rounding where our iteration
converged: not the direction of a relaxation (where Storm's would contain ours and could hide
an error), so a lower bound too high or an upper bound too low shows, by any margin above the
tolerance. Our rounding widens every sum by at least the relative error p_rel of the float p_h
(`Abstraction.p_rel`), and Storm is given those floats, so the containment holds for Storm's
model as well as for the real probabilities.
Both engines read the same abstraction: agreement checks the iteration (and its rounding,
sweep order, stopping rule, the checkers' inputs), not the abstraction's soundness — the exact
closed loops of small models (`exact_closed_loop`) check that.

**Tolerance.** In exact mode (`exact=True`: rational numbers, Storm's exact environment; small
models only: the rationals of 400 steps grow too long for the full abstraction) there is none.
In floating point Storm does not round outward; what it computes carries:

* "within N steps": K = 2N − 1 passes of one multiply-and-add per row; a row's value is a sum
  of at most m non-negative products (m: the longest row plus the hyperedges merged into one
  of its entries), so each pass errs by at most the relative γ = (m + 1)·2⁻⁵³ and K passes by
  (1 + γ)^K − 1 — a bound derived, not estimated, and relative (all terms are non-negative), so
  it holds at 1e-31 too — plus K·m·2⁻¹⁰⁷⁴ for underflow;
* unbounded values: Storm's sound environment (topological solver, sound iterations) returns
  an interval at relative precision `PRECISION` that holds in exact arithmetic; it is widened by
  the float error of `FLOAT_UPDATES` updates on a path, FLOAT_UPDATES·(m + 1)·2⁻⁵³ relative. That
  is an allowance, not a derivation (Storm reports no iteration count): the closed loop is
  nearly acyclic (at λ = 0.935 Storm finds 1.05 states per strongly connected component and
  chains of 35 components), so far fewer updates lie on any path.

Our lower bound above Storm's minimum (or our upper bound below Storm's maximum) beyond that
tolerance is a disagreement; so is a verdict interval that is not the one re-derived here. How
much wider ours is than Storm's (our outward rounding, and the stopping rule of `IV.unbounded`)
is reported, not judged: a looser interval is still a true one.
"""
from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np

from lifedet.errors import InputError
from lifedet.model import ActionKind, Model
from lifedet.policy import AlphaVectorPolicy
from verify.abstraction import iteration as IV
from verify.abstraction.counter import counter_product
from verify.abstraction.graph import _ranges
from verify.subject import Scope, Subject, mask_digest

INSTALL = "pip install 'lifedet[storm]'  (or: pip install 'stormpy>=2.0,<2.1')"
PRECISION = 1e-12  # relative precision of Storm's sound value iteration (unbounded values)
FLOAT_UPDATES = 100_000  # float updates on one path the unbounded tolerance allows for
U53 = 2.0 ** -53
TINY = 2.0 ** -1074
EVENT_KINDS = ("feasible_actions", "declaration_confidence", "evidence_before_declaration",
               "threshold_structure", "energy_floor", "sample_loss")


class StormMissing(InputError):
    """stormpy is not installed (the optional extra `storm`)."""


def load_stormpy():
    """The stormpy module, or `StormMissing` with the install command."""
    try:
        import stormpy
    except ImportError as e:
        raise StormMissing(f"Storm's Python bindings (stormpy) are not installed: {INSTALL}") from e
    return stormpy


def version() -> str:
    st = load_stormpy()
    import stormpy.info

    return f"Storm {stormpy.info.storm_version()} (stormpy {st.__version__})"


# ---------------------------------------------------------------------------------------------
# the quantity a checker bounded


@dataclass(frozen=True)
class Query:
    """One quantity a checker bounded by interval iteration: the inputs of that iteration
    (`IV.bounded` with `steps`, else `IV.unbounded`; `reward` None for a probability) and its
    result at the start nodes, clipped as the checker reports it."""

    prop_id: str
    quantity: str
    worst: str  # "min" or "max": the verdict gives the worst start point's bounds
    graph: Any  # an Abstraction or a CounterProduct
    active: np.ndarray
    absorbing: np.ndarray
    absorb_lo: np.ndarray
    absorb_hi: np.ndarray
    starts: np.ndarray
    steps: int | None
    reward: np.ndarray | None
    lower: np.ndarray  # ours, at `starts`
    upper: np.ndarray
    reported: tuple[float | None, float | None] | None = None  # the verdict's [lower, upper]
    trace_lower: bool = False  # the verdict's lower bound may be a replayed trace's probability
    describe: Callable[[int], dict] | None = None  # a start node, for messages

    def interval(self) -> tuple[float, float]:
        """Our interval for the verdict: the worst start point's bounds."""
        if self.worst == "min":
            return float(self.lower.min(initial=np.inf)), float(self.upper.min(initial=np.inf))
        return float(self.lower.max(initial=0.0)), float(self.upper.max(initial=0.0))


# ---------------------------------------------------------------------------------------------
# export


@dataclass(frozen=True)
class Export:
    """The MDP handed to Storm for one query."""

    model: Any  # a stormpy SparseMdp (float or Rational)
    state: np.ndarray  # Storm state of each graph node (the sink "done" where the iteration holds 0)
    formulas: tuple[str, str]  # (minimum, maximum)
    exact: bool
    steps: int | None  # Storm's step bound
    n_states: int
    n_choices: int
    n_transitions: int
    row_terms: int  # m: most float terms behind one row's value (module docstring)
    seconds: float

    def tolerance(self) -> tuple[float, float]:
        """(relative, absolute) allowance for Storm's float arithmetic (module docstring)."""
        if self.exact:
            return 0.0, 0.0
        gamma = (self.row_terms + 1) * U53
        if self.steps is not None:
            return math.expm1(self.steps * math.log1p(gamma)) * (1 + 1e-9), self.steps * self.row_terms * TINY * 2
        return FLOAT_UPDATES * gamma, FLOAT_UPDATES * self.row_terms * TINY * 2


def export(q: Query, exact: bool = False) -> Export:
    """The MDP of `q` (module docstring) as a stormpy model, floats or exact rationals."""
    st = load_stormpy()
    t0 = time.perf_counter()
    g = q.graph
    n = g.n_cells
    hstart = np.asarray(g.hstart, dtype=np.int64)
    tstart = np.asarray(g.tstart, dtype=np.int64)
    tgt = np.asarray(g.tgt, dtype=np.int64)
    inner = np.flatnonzero(q.active & ~q.absorbing)
    h = _ranges(hstart[inner], hstart[inner + 1] - 1)
    src = np.asarray(g.src, dtype=np.int64)[h]
    p_lo, p_hi = np.asarray(g.p_lo, dtype=np.float64)[h], np.asarray(g.p_hi, dtype=np.float64)[h]
    first, last = tgt[tstart[h]], tgt[tstart[h + 1] - 1]
    if np.any(last - first + 1 != tstart[h + 1] - tstart[h]):
        raise ValueError("a hyperedge's targets are not a contiguous run of cells")
    keys, rid = np.unique(first * n + last, return_inverse=True)
    rid = rid.ravel()
    r_first, r_last = keys // n, keys % n
    del first, last, keys
    R = len(r_first)
    seen = np.zeros(n, dtype=bool)
    seen[_ranges(r_first, r_last)] = True
    absn = np.flatnonzero(q.absorbing & (seen | q.active))
    # states: inner nodes, absorbing nodes, runs, then the sinks done and bad
    I, A = len(inner), len(absn)
    run0, done, bad = I + A, I + A + R, I + A + R + 1
    ns = bad + 1
    state = np.full(n, done, dtype=np.int64)
    state[inner] = np.arange(I)
    state[absn] = I + np.arange(A)
    two = np.zeros(n, dtype=bool)
    two[src[p_lo != p_hi]] = True
    two_a = q.absorb_lo[absn] != q.absorb_hi[absn]
    has_h = np.zeros(n, dtype=bool)
    has_h[src] = True
    run_len = r_last - r_first + 1
    n_choice = np.concatenate([1 + two[inner], 1 + two_a, run_len, [1, 1]])
    gstart = np.zeros(ns + 1, dtype=np.int64)
    np.cumsum(n_choice, out=gstart[1:])
    # entries (choice row, column, value); values as floats, or as exact rationals
    a_lo, a_hi = q.absorb_lo[absn], q.absorb_hi[absn]
    row0 = gstart[state[src]]
    lone = inner[~has_h[inner]]
    arow = gstart[state[absn]]
    a_rows = np.concatenate([arow, arow[two_a] + 1])
    a_val = np.concatenate([a_lo, a_hi[two_a]])
    rrow = np.repeat(gstart[run0:run0 + R], run_len) + _ranges(np.zeros(R, dtype=np.int64), run_len - 1)
    rcol = state[_ranges(r_first, r_last)]
    reward_mode = q.reward is not None
    rows = [row0, row0[two[src]] + 1, gstart[state[lone]], rrow, gstart[[done, bad]]]
    cols = [run0 + rid, run0 + rid[two[src]], np.full(len(lone), done), rcol, np.array([done, bad])]
    vals: list[np.ndarray] = [p_lo, p_hi[two[src]], np.ones(len(lone)), np.ones(len(rrow)), np.ones(2)]
    if reward_mode:
        rows.append(a_rows)
        cols.append(np.full(len(a_rows), done))
        vals.append(np.ones(len(a_rows)))
    else:
        rows += [a_rows, a_rows]
        cols += [np.full(len(a_rows), bad), np.full(len(a_rows), done)]
        vals += [a_val, a_val]
    r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    del rows, cols, vals, row0, rid, src, p_lo, p_hi
    complement = np.zeros(len(v), dtype=bool)  # entries whose value is 1 − v (to "done")
    if not reward_mode:
        complement[len(v) - len(a_rows):] = True
    order = np.argsort(r * ns + c, kind="stable")  # rows, then columns (Storm's order)
    r, c, v, complement = r[order], c[order], v[order], complement[order]
    del order
    new = np.ones(len(r), dtype=bool)
    new[1:] = (r[1:] != r[:-1]) | (c[1:] != c[:-1])
    slot = np.cumsum(new) - 1
    merged = np.bincount(slot)  # terms behind each entry
    per_row = np.bincount(r[new], minlength=int(gstart[-1]))
    row_terms = int(per_row.max(initial=1) + merged.max(initial=1) - 1)
    del merged, per_row
    if exact:
        ent = [Fraction(0)] * (int(slot[-1]) + 1 if len(slot) else 0)
        for s_, x, comp in zip(slot.tolist(), v.tolist(), complement.tolist()):
            ent[s_] += 1 - Fraction(x) if comp else Fraction(x)
        keep = np.array([x != 0 for x in ent], dtype=bool)
        values: Any = [st.Rational(x) for x, k in zip(ent, keep) if k]
    else:
        merged_v = np.bincount(slot, weights=np.where(complement, 1.0 - v, v))
        keep = merged_v != 0
        values = merged_v[keep]
    r, c = r[new][keep], c[new][keep]
    rewards = None
    if reward_mode:
        rewards = np.zeros(int(gstart[-1]))
        for k in range(2):  # both end choices of an inner node collect its reward
            sel = inner if k == 0 else inner[two[inner]]
            rewards[gstart[state[sel]] + k] = q.reward[sel]
        rewards[a_rows] = a_val
    build = _build_exact if exact else _build_umb
    mdp = build(st, gstart, r, c, values, {"bad": [bad], "done": [done], "init": state[q.starts].tolist()}, rewards)
    if reward_mode:
        formulas = ('R{"r"}min=? [F "done"]', 'R{"r"}max=? [F "done"]')
        steps = None
    elif q.steps is not None:
        steps = 2 * int(q.steps) - 1
        formulas = (f'Pmin=? [F<={steps} "bad"]', f'Pmax=? [F<={steps} "bad"]')
    else:
        steps = None
        formulas = ('Pmin=? [F "bad"]', 'Pmax=? [F "bad"]')
    return Export(model=mdp, state=state, formulas=formulas, exact=exact, steps=steps,
                  n_states=int(ns), n_choices=int(gstart[-1]), n_transitions=int(len(r)),
                  row_terms=row_terms, seconds=time.perf_counter() - t0)


def _build_exact(st, gstart, r, c, values, labels: dict[str, list[int]], rewards):
    """A Rational MDP through stormpy's matrix builder (small models: entries one by one)."""
    ns = len(gstart) - 1
    b = st.datastructures.SparseMatrixBuilder[st.Rational](
        rows=int(gstart[-1]), columns=ns, entries=len(r), force_dimensions=True,
        has_custom_row_grouping=True, row_groups=ns)
    b.add_next_values(r, c, values, gstart[:-1])
    lab = st.models.StateLabeling(ns)
    for name, where in labels.items():
        lab.add_label(name)
        for s_ in where:
            lab.add_label_to_state(name, int(s_))
    rw = {} if rewards is None else {"r": st.models.SparseRewardModel[st.Rational](
        optional_state_action_reward_vector=[st.Rational(Fraction(float(x))) for x in rewards])}
    comp = st.models.SparseModelComponents[st.Rational](transition_matrix=b.build(), state_labeling=lab,
                                                        reward_models=rw)
    return st.models.SparseMdp[st.Rational](comp)


def _build_umb(st, gstart, r, c, values, labels: dict[str, list[int]], rewards):
    """A float MDP through Storm's own binary format (UMB: the arrays as little-endian files
    in a tar archive, read by Storm's C++ importer) — a million entries in a fraction of a
    second, where the matrix builder takes a microsecond per entry."""
    import io
    import json
    import tarfile
    import tempfile

    ns, nc = len(gstart) - 1, int(gstart[-1])
    choice_ptr = np.searchsorted(r, np.arange(nc + 1), side="left")

    def bits(idx) -> bytes:
        m = np.zeros(((ns + 63) // 64) * 64, dtype=bool)
        m[idx] = True
        return np.packbits(m, bitorder="little").tobytes()

    double = {"size": 64, "type": "double"}
    index: dict[str, Any] = {
        "format-version": 1, "format-revision": 0, "file-data": {"tool": "lifedet"},
        "transition-system": {"time": "discrete", "#players": 1, "#states": ns, "#initial-states": len(set(labels["init"])),
                              "#choices": nc, "#choice-actions": 0, "#branches": int(len(c)),
                              "#branch-actions": 0, "#observations": 0, "branch-probability-type": double},
        "annotations": {"aps": {k: {"alias": k, "applies-to": ["states"], "type": {"size": 1, "type": "bool"}}
                                for k in labels if k != "init"}}}
    files = {"state-to-choices.bin": np.asarray(gstart, dtype="<u8").tobytes(),
             "choice-to-branches.bin": np.asarray(choice_ptr, dtype="<u8").tobytes(),
             "branch-to-target.bin": np.asarray(c, dtype="<u8").tobytes(),
             "branch-to-probability.bin": np.asarray(values, dtype="<f8").tobytes()}
    files["state-is-initial.bin"] = bits(labels["init"])
    for k, where in labels.items():
        if k != "init":  # Storm labels the initial states "init" itself
            files[f"annotations/aps/{k}/states/values.bin"] = bits(where)
    if rewards is not None:
        index["annotations"]["rewards"] = {"r": {"alias": "r", "applies-to": ["choices"], "type": double}}
        files["annotations/rewards/r/choices/values.bin"] = np.asarray(rewards, dtype="<f8").tobytes()
    with tempfile.TemporaryDirectory(prefix="lifedet-storm-") as d:
        path = f"{d}/model.umb"
        with tarfile.open(path, "w") as tar:
            for name, data in [("index.json", json.dumps(index).encode())] + list(files.items()):
                info = tarfile.TarInfo(name)
                info.size = len(data)
                tar.addfile(info, io.BytesIO(data))
            del files
        opts = st.developer.storage.UmbImportOptions()
        opts.build_state_valuations = False
        return st.developer.storage.sparse_model_from_umb(st.developer.storage.import_umb(path, opts), opts)


# ---------------------------------------------------------------------------------------------
# Storm's values and the comparison


@dataclass(frozen=True)
class StormValues:
    """Storm's minimum and maximum at the query's start nodes, each as a sound interval
    [lo, hi] (equal for bounded and exact values), before our float tolerance."""

    min_lo: list
    min_hi: list
    max_lo: list
    max_hi: list
    min_value: list  # Storm's value (inside [lo, hi])
    max_value: list
    exported: Export
    seconds: float
    method: str


def _key(q: Query, exact: bool) -> str:
    """What determines the exported MDP of a query (not its start nodes)."""
    import hashlib

    h = hashlib.sha256()
    for arr in (q.active, q.absorbing):
        h.update(np.packbits(arr).tobytes())
    for arr in (q.absorb_lo, q.absorb_hi) + (() if q.reward is None else (q.reward,)):
        h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    h.update(repr((q.steps, q.reward is None, exact, len(q.active))).encode())
    return h.hexdigest()


def check(q: Query, exact: bool = False, cache: dict | None = None) -> StormValues:
    """Storm's Pmin/Pmax (Rmin/Rmax) of the exported query at its start nodes. `cache` (a
    dict kept for one run) shares the export and Storm's results between queries that differ
    only in their start nodes (e.g. one quantity in the scopes reachable and resets)."""
    st = load_stormpy()
    cache = {} if cache is None else cache
    key = _key(q, exact)
    hit = cache.get(key)
    if hit is None or hit[0] is not q.graph:  # the graph is held by the entry: its id stays unique
        cache.clear()  # one model at a time (queries sharing one come one after the other)
        hit = (q.graph, export(q, exact), {})
        cache[key] = hit
    _g, ex, results = hit
    t = time.perf_counter()
    env = st.environments.exact() if exact else st.environments.sound()
    if not exact:
        env.solver().min_max().precision = st.Rational(PRECISION)
    idx = ex.state[q.starts].tolist()
    out = []
    for f in ex.formulas:
        if f not in results:
            results[f] = st.model_checking(ex.model, st.parse_properties(f)[0], environment=env)
        res = results[f]
        vals = [res[i] for i in idx]
        conv = _fraction if exact else float
        out.append(([conv(x.lower if x.has_lower else x.value) for x in vals],
                    [conv(x.upper if x.has_upper else x.value) for x in vals],
                    [conv(x.value) for x in vals]))
    bound = f"bounded: {ex.steps} Storm steps" if ex.steps is not None else \
        f"sound value iteration, relative precision {PRECISION:g}"
    method = "exact (rational arithmetic, Storm's exact environment)" if exact else f"floating point, {bound}"
    return StormValues(out[0][0], out[0][1], out[1][0], out[1][1], out[0][2], out[1][2], ex,
                       time.perf_counter() - t, method)


def _fraction(x) -> Fraction | float:
    s = str(x)
    return math.inf if s in ("inf", "infinity") else Fraction(s)


@dataclass(frozen=True)
class Comparison:
    """Our interval beside Storm's for one query, and whether they agree."""

    query: Query
    storm: StormValues
    problems: tuple[str, ...]

    @property
    def agree(self) -> bool:
        return not self.problems

    def storm_interval(self) -> tuple[float, float]:
        """Storm's [minimum, maximum] at the worst start point (the verdict's convention)."""
        lo = [float(x) for x in self.storm.min_value]
        hi = [float(x) for x in self.storm.max_value]
        if not lo:
            return (math.inf, math.inf) if self.query.worst == "min" else (0.0, 0.0)
        return (min(lo), min(hi)) if self.query.worst == "min" else (max(lo), max(hi))

    def as_dict(self) -> dict:
        q, sv, ex = self.query, self.storm, self.storm.exported
        ours = q.interval()
        rel, ab = ex.tolerance()
        smin, smax = self.storm_interval()
        return {"id": q.prop_id, "quantity": q.quantity, "worst": q.worst,
                "ours": {"lower": ours[0], "upper": ours[1]},
                "storm": {"min": smin, "max": smax, "method": sv.method,
                          "formulas": list(ex.formulas)},
                "start_points": int(len(q.starts)), "agree": self.agree, "problems": list(self.problems),
                "tolerance": {"relative": rel, "absolute": ab},
                "ours_wider_by": {"lower": _gap(smin, ours[0]), "upper": _gap(ours[1], smax)},
                "model": {"states": ex.n_states, "choices": ex.n_choices, "transitions": ex.n_transitions},
                "seconds": {"export": round(ex.seconds, 3), "storm": round(sv.seconds, 3)}}


def _gap(a: float, b: float) -> float:
    return a - b if math.isfinite(a) and math.isfinite(b) else (0.0 if a == b else math.inf)


def compare(q: Query, sv: StormValues, limit: int = 5) -> Comparison:
    """Containment start by start (module docstring), and the verdict's interval against ours."""
    ex = sv.exported
    rel, ab = ex.tolerance()
    problems: list[str] = []
    if ex.exact:
        L = [Fraction(float(x)) for x in q.lower]
        U = [Fraction(float(x)) if math.isfinite(x) else math.inf for x in q.upper]
    else:
        L, U = q.lower.tolist(), q.upper.tolist()
    where = q.describe or (lambda c: {"node": int(c)})
    def widen(x, sign: int):  # Storm's bound moved out by the float tolerance (exact: unchanged)
        return x if ex.exact or x == math.inf else x * (1 + sign * rel) + sign * ab

    for i, c in enumerate(q.starts.tolist()):
        top_min, low_max = widen(sv.min_hi[i], 1), widen(sv.max_lo[i], -1)
        if L[i] > top_min:
            problems.append(f"start {_where(where(c))}: our lower bound {float(L[i]):.17g} exceeds Storm's "
                            f"minimum {float(sv.min_hi[i]):.17g}")
        if U[i] < low_max:
            problems.append(f"start {_where(where(c))}: our upper bound {float(U[i]):.17g} is below Storm's "
                            f"maximum {float(sv.max_lo[i]):.17g}")
    if len(problems) > limit:
        problems = problems[:limit] + [f"… and {len(problems) - limit} more start points"]
    if q.reported is not None:
        lo, hi = q.interval()
        rlo, rhi = q.reported
        if not (rhi == hi and (rlo == lo or (q.trace_lower and rlo >= lo))):
            problems.append(f"the verdict's interval [{rlo!r}, {rhi!r}] is not the re-derived iteration's "
                            f"[{lo!r}, {hi!r}]: the second opinion did not check the verdict's quantity")
        if q.trace_lower and rlo > lo:
            smax = max((float(x) for x in sv.max_hi), default=0.0)
            if rlo > widen(smax, 1):
                problems.append(f"the verdict's lower bound {rlo!r} (a replayed trace) exceeds Storm's maximum {smax!r}")
    return Comparison(q, sv, tuple(problems))


def _where(d: dict) -> str:
    if "volume" in d:
        return f"cell {d.get('cell')} (volume {d['volume']}, b in {d.get('belief')})"
    return str(d)


# ---------------------------------------------------------------------------------------------
# what each checker computed: the queries of a verdict


@dataclass(frozen=True)
class Reported:
    """What a verdict says about its quantity (a Verdict, or its dict inside robust_to)."""

    lower: float | None
    upper: float | None
    evidence: dict

    @classmethod
    def of(cls, v) -> "Reported":
        if isinstance(v, dict):
            b = v.get("bounds") or {}
            return cls(b.get("lower"), b.get("upper"), dict(v.get("evidence") or {}))
        return cls(v.lower, v.upper, dict(v.evidence))


def queries(s: Subject, prop, verdict, siblings: dict | None = None) -> list[Query]:
    """The quantities behind a verdict's interval, re-derived from the subject as the checker
    derived them (same closed loop, refinement round and inputs; results from the run's cache
    where the checker left them). Kinds without an interval give none."""
    rep = Reported.of(verdict)
    if prop.kind == "robust_to":
        return _robust_queries(s, prop, rep, siblings or {})
    if rep.lower is None or not s.two_class:
        return []
    if prop.kind == "misclassification_bound":
        return [_misclassification(s, prop, rep)]
    if prop.kind == "declares_within":
        return [_declares_within(s, prop, rep)]
    if prop.kind == "mean_steps_to_declaration":
        return _mean_steps(s, prop, rep)
    if prop.kind in EVENT_KINDS and prop.scope != Scope.ALL:
        return [_event_query(s, prop, rep)]
    return []


def _round(ev: dict) -> int:
    return int(ev.get("refinements") or 0)


def _misclassification(s: Subject, prop, rep: Reported) -> Query:
    m = s.model
    part, ab, active, starts = s.closed_loop(prop.scope, _round(rep.evidence))
    if prop.scope in (Scope.REACHABLE, Scope.RESETS):
        active = s.active(ab, Scope.RESETS)
    dec = active & (m.kind[part.action] == ActionKind.DECLARE)
    y = m.declares[part.action]
    bmin, bmax = part.belief_range()
    nmin, nmax = part.nonbelief_range()
    wl = np.where(y == 1, nmin, bmin)
    wh = np.where(y == 1, nmax, bmax)
    cut = np.zeros(part.n_cells, dtype=bool)
    cut[part.prior_cell] = True

    def compute():
        can = s.can_reach(ab, dec)
        return IV.unbounded(ab, active, dec, wl, wh, can.astype(float), cut,
                            max_sweeps=s.budget.max_sweeps, order=s.levels(ab, active, dec, cut))

    bd = s.cached(("misclassification", id(ab)), compute) if prop.scope != Scope.ALL else compute()
    return Query(prop.id, "P(the first declaration after a sample starts is wrong)", "max", ab, active, dec,
                 wl, wh, starts, None, None, np.clip(bd.lower[starts], 0, 1), np.clip(bd.upper[starts], 0, 1),
                 (rep.lower, rep.upper), describe=part.describe)


def _declares_within(s: Subject, prop, rep: Reported) -> Query:
    m, N = s.model, int(prop.params["steps"])
    part, ab, active, starts = s.closed_loop(prop.scope, _round(rep.evidence))
    dec = active & (m.kind[part.action] == ActionKind.DECLARE)
    one = np.ones(part.n_cells)
    bd = s.cached(("declares-within", id(ab), mask_digest(active), mask_digest(dec), N),
                  lambda: IV.bounded(ab, active, dec, one, one, N, cap=1.0))
    return Query(prop.id, f"P(a declaration within {N} steps)", "min", ab, active, dec, one, one, starts, N,
                 None, np.clip(bd.lower[starts], 0, 1), np.clip(bd.upper[starts], 0, 1), (rep.lower, rep.upper),
                 describe=part.describe)


def _mean_steps(s: Subject, prop, rep: Reported) -> list[Query]:
    """E[steps] (and E[volume]) as `check_mean_steps_to_declaration` bounds them."""
    m = s.model
    part, ab, active, starts = s.closed_loop(prop.scope, _round(rep.evidence))
    dec = active & (m.kind[part.action] == ActionKind.DECLARE)
    one, zero = np.ones(part.n_cells), np.zeros(part.n_cells)
    rounds_n = 200
    reach = s.cached(("declares-within", id(ab), mask_digest(active), mask_digest(dec), rounds_n),
                     lambda: IV.bounded(ab, active, dec, one, one, rounds_n, cap=1.0))
    rest = active & ~dec
    qmin = float(reach.lower[rest].min()) if rest.any() else 1.0
    cap = np.inf if qmin <= 0 else rounds_n / qmin * (1 + 1e-9)
    cut = np.zeros(part.n_cells, dtype=bool)
    cut[part.prior_cell] = True
    order = s.levels(ab, active, dec, cut)
    rows = rep.evidence.get("quantities") or []
    out = []
    steps = IV.unbounded(ab, active, dec, one, one, np.full(part.n_cells, cap), cut,
                         max_sweeps=s.budget.max_sweeps, reward=one, order=order)
    out.append(Query(prop.id, "E[steps to a declaration]", "max", ab, active, dec, one, one, starts, None, one,
                     steps.lower[starts], steps.upper[starts], (rep.lower, rep.upper), describe=part.describe))
    if prop.params.get("max_volume") is not None:
        use = np.where(m.kind[part.action] == ActionKind.INSTRUMENT, m.use[part.action], 0).astype(float)
        vol = IV.unbounded(ab, active, dec, zero, zero, np.full(part.n_cells, cap * float(use.max(initial=0))),
                           cut, max_sweeps=s.budget.max_sweeps, reward=use, order=order)
        r = rows[1] if len(rows) > 1 else {}
        out.append(Query(prop.id, "E[volume used until a declaration]", "max", ab, active, dec, zero, zero, starts,
                         None, use, vol.lower[starts], vol.upper[starts],
                         (r.get("lower"), r.get("upper")) if r else None, describe=part.describe))
    return out


def _event_query(s: Subject, prop, rep: Reported) -> Query:
    """The bad event's probability as `risk.check_event` bounds it."""
    from verify.properties.risk import SAMPLE, Risk, event_bounds

    risk = Risk.of(prop)
    ev_info = rep.evidence.get("probability") or {}
    rnd = int(ev_info.get("refinements", rep.evidence.get("refinements")) or 0)
    part, ab, active, starts = s.closed_loop(prop.scope, rnd)
    ev = _event(s, prop)(ab, active, starts)
    key = ("event", id(ab), prop.scope, risk.horizon, mask_digest(ev.surely), mask_digest(ev.possibly))
    bd = s.cached(key, lambda: event_bounds(ev, risk.horizon, s.budget.max_sweeps))
    n = len(ev.active)
    if risk.horizon == SAMPLE:
        absorbing = ev.possibly | (ev.declaring & ev.active)
        steps, alo, ahi = None, ev.surely.astype(float), ev.possibly.astype(float)
    else:
        absorbing, steps = ev.possibly, int(risk.horizon)
        alo, ahi = ev.surely.astype(float), np.ones(n)
    C = part.n_cells

    def describe(c: int) -> dict:
        return {**part.describe(c % C), "counter": c // C} if n > C else part.describe(c)

    return Query(prop.id, risk.describe(), "max", ev.graph, ev.active, absorbing, alo, ahi, ev.starts, steps,
                 None, np.clip(bd.lower[ev.starts], 0, 1), np.clip(bd.upper[ev.starts], 0, 1),
                 (rep.lower, rep.upper), trace_lower=risk.delta is None, describe=describe)


def _event(s: Subject, prop):
    """`event_of` of an event kind, as its checker builds it (the bad cells, surely and
    possibly; the counter product for evidence). Kept beside the checkers' own: a divergence
    shows as a verdict interval the second opinion does not reproduce."""
    from verify.properties.risk import Event, plain_event

    m = s.model
    if prop.kind == "feasible_actions":
        return plain_event(m, lambda ab, active: ~m.feasible[ab.partition.action, ab.partition.volume])
    if prop.kind in ("energy_floor", "sample_loss"):  # the checkers' own masks
        from verify.properties.resources import floor_cells, loss_cells

        return plain_event(m, (floor_cells if prop.kind == "energy_floor" else loss_cells)(m))
    if prop.kind == "declaration_confidence":
        from verify.properties.confidence import min_posterior

        mp = min_posterior(s, prop)

        def below(ab, active, surely: bool):  # the checker's own masks (exact)
            from verify.properties.confidence import below_threshold_masks

            return below_threshold_masks(ab.partition, m.declares, mp)[0 if surely else 1]

        return plain_event(m, lambda ab, active: below(ab, active, True),
                           lambda ab, active: below(ab, active, False))
    if prop.kind == "threshold_structure":
        from verify.regions import exact as RG

        limits: dict[int, list] = {}
        for x in range(m.n_volumes):
            if not RG.threshold_defects(s.regions, x, m.declares):
                continue
            pieces = s.regions.pieces(x)
            for d in np.flatnonzero(m.declares >= 0):
                y = int(m.declares[d])
                other = [p for p in pieces if p.action != d]
                if other and y in (0, 1):
                    limits.setdefault(x, []).append((int(d), y, max(p.hi for p in other) if y == 1
                                                     else min(p.lo for p in other)))

        def island(ab, active):
            part = ab.partition
            out = np.zeros(part.n_cells, dtype=bool)
            for x, rs in limits.items():
                a, e = int(part.start[x]), int(part.start[x + 1])
                for d, y, lim in rs:
                    ll = RG.logit(lim)
                    on = part.action[a:e] == d
                    out[a:e] |= on & ((part.lo[a:e] < ll) if y == 1 else (part.hi[a:e] > ll))
            return out

        return plain_event(m, island)
    k = int(prop.params["min_outcomes"])  # evidence_before_declaration

    def event(ab, active, starts):
        prod = counter_product(ab, k)
        dec = m.kind[ab.partition.action] == ActionKind.DECLARE
        reach = prod.reach(starts)
        bad = prod.lift(dec & active, range(k)) & reach
        return Event(prod, reach, bad, bad, prod.lift(dec), starts)

    return event


def _robust_queries(s: Subject, prop, rep: Reported, siblings: dict) -> list[Query]:
    """The re-checked properties of `robust_to`, on the changed model (as its checker builds it)."""
    from verify.properties.robustness import changed_environment

    if s.mission is None:
        return []
    mission, model, _ = changed_environment(s, prop)
    sub = s.with_model(model, mission)
    out = []
    for v in rep.evidence.get("verdicts") or []:
        q = siblings.get(v["id"])
        if q is None:
            continue
        for item in queries(sub, q, v, siblings):
            out.append(_renamed(item, f"{prop.id}/{item.prop_id}"))
    return out


def _renamed(q: Query, prop_id: str) -> Query:
    from dataclasses import replace

    return replace(q, prop_id=prop_id)


# ---------------------------------------------------------------------------------------------
# the run


def check_verdict(s: Subject, prop, verdict, siblings: dict | None = None, exact: bool = False,
                  cache: dict | None = None) -> list[Comparison]:
    """Storm beside our interval for every quantity behind one verdict."""
    return [compare(q, check(q, exact, cache)) for q in queries(s, prop, verdict, siblings)]


def second_opinion(s: Subject, results, exact: bool = False,
                   on_done: Callable[[Comparison], None] | None = None) -> dict:
    """Storm's second opinion on a run (`verify.properties.run`'s results): one row per
    quantity with an interval, `agree` False if any disagrees (the CLI exits 3)."""
    t0 = time.perf_counter()
    siblings = {p.id: p for p, _v, _dt in results}
    rows: list = []
    cache: dict = {}
    for prop, verdict, _dt in results:
        for c in check_verdict(s, prop, verdict, siblings, exact, cache):
            rows.append(c.as_dict())
            if on_done is not None:
                on_done(c)
        s.drop_refined()
    from lifedet.jsonsafe import encode

    return {"engine": version(), "mode": "exact" if exact else "floating point (tolerance per row)",
            "agree": all(r["agree"] for r in rows), "rows": encode(rows),
            "disagreements": [r["id"] for r in rows if not r["agree"]],
            "seconds": round(time.perf_counter() - t0, 3)}


# ---------------------------------------------------------------------------------------------
# exact small models: the induced Markov chain of the closed loop, no abstraction


@dataclass(frozen=True)
class ExactChain:
    """The closed loop of a small model as an exact Markov chain: states (volume, belief,
    outcomes since the sample started, saturating at `counter`) reachable from the starts,
    with stormpy's Rational probabilities; the sinks "wrong"/"right" end a sample when
    `declarations` is "end"."""

    model: Any  # a stormpy SparseDtmc over Rationals
    states: list[tuple[int, Fraction, int]]
    index: dict
    starts: list[int]

    def check(self, formula: str) -> list[Fraction]:
        """Storm's exact value of `formula` at each start state."""
        st = load_stormpy()
        res = st.model_checking(self.model, st.parse_properties(formula)[0], environment=st.environments.exact())
        return [_fraction(res.get_value(i)) for i in self.starts]


def exact_closed_loop(model: Model, policy: AlphaVectorPolicy, start_volumes: Sequence[int], *,
                      labels: dict[str, Callable[[int, Fraction, int, int], bool]] | None = None,
                      counter: int = 0, declarations: str = "reset",
                      max_states: int = 200_000) -> ExactChain:
    """The exact closed loop from the prior at `start_volumes` (exact beliefs from
    `verify.arithmetic`, the tie rule of `verify.regions.exact.exact_action`, the model's float
    tables as exact rationals, as in the tests' exact enumerations). `labels[name](x, b, a, n)`
    marks states; with declarations "reset" a declaration restarts the sample at the prior of
    the same volume, with "end" it goes to the sink "wrong" with probability P(wrong | b) and
    to "right" otherwise (both labelled "end"); reward "steps" is 1 in every state but the
    sinks. Raises ValueError beyond `max_states` (the model is not small)."""
    from verify.arithmetic import outcome_probability, posterior, prior_belief
    from verify.regions.exact import exact_action

    st = load_stormpy()
    labels = labels or {}
    if model.n_hidden != 2:
        raise ValueError("the exact closed loop needs two hidden classes")
    prior = prior_belief(model.prior)
    kern = model.acc_kernel.dense() if model.accumulate >= 0 else None
    states: list[tuple[int, Fraction, int]] = []
    index: dict = {}
    todo: list[int] = []

    def sid(key) -> int:
        if key not in index:
            if len(states) >= max_states:
                raise ValueError(f"the exact closed loop has more than {max_states} states")
            index[key] = len(states)
            states.append(key)
            todo.append(index[key])
        return index[key]

    starts = [sid((int(x), prior, 0)) for x in start_volumes]
    rows: list[dict[int, Fraction]] = []
    acts: list[int] = []
    ends = declarations == "end"
    while todo:
        i = todo.pop(0)
        x, b, n = states[i]
        a = exact_action(policy, x, (1 - b, b))[1]
        acts.append(a)
        row: dict[Any, Fraction] = {}
        kind = model.kind[a]
        if kind == ActionKind.DECLARE:
            if ends:
                wrong = b if model.declares[a] == 0 else 1 - b
                row = {"wrong": wrong, "right": 1 - wrong}
            else:  # a new sample at the next state (the same volume; energy drawn, age 0)
                row = {sid((int(model.next_volume[a, x]), prior, 0)): Fraction(1)}
        elif model.ends_at(a, x):  # a run that loses the sample to age: a new one at the prior
            row = {sid((int(model.next_volume[a, x]), prior, 0)): Fraction(1)}
        elif kind == ActionKind.ACCUMULATE:
            for xp in np.flatnonzero(kern[x] > 0):
                j = sid((int(xp), prior, 0))
                row[j] = row.get(j, Fraction(0)) + Fraction(float(kern[x, xp]))
        else:
            xn = int(model.next_volume[a, x])
            if not model.informative[a, x]:
                row = {sid((xn, b, n)): Fraction(1)}
            else:
                for l0, l1 in model.obs[a]:
                    po = outcome_probability(b, l0, l1)
                    if po:
                        j = sid((xn, posterior(b, l0, l1), min(n + 1, counter)))
                        row[j] = row.get(j, Fraction(0)) + po
        rows.append(row)
    # states in discovery order; the sinks after them
    S = len(states)
    wrong_s, right_s = S, S + 1
    builder = st.datastructures.SparseMatrixBuilder[st.Rational](
        rows=S + 2, columns=S + 2, entries=0, force_dimensions=True)
    for i in range(S):
        row = rows[i]
        items = sorted(((wrong_s if k == "wrong" else right_s if k == "right" else k), p)
                       for k, p in row.items() if p != 0)
        for j, p in items:
            builder.add_next_value(i, j, st.Rational(p))
    builder.add_next_value(wrong_s, wrong_s, st.Rational(1))
    builder.add_next_value(right_s, right_s, st.Rational(1))
    lab = st.models.StateLabeling(S + 2)
    for name, pred in labels.items():
        lab.add_label(name)
        for i, (x, b, n) in enumerate(states):
            if pred(x, b, acts[i], n):
                lab.add_label_to_state(name, i)
    for name, s_ in (("wrong", [wrong_s]), ("end", [wrong_s, right_s])):
        lab.add_label(name)
        for k in s_:
            lab.add_label_to_state(name, k)
    steps = st.models.SparseRewardModel[st.Rational](
        optional_state_reward_vector=[st.Rational(1)] * S + [st.Rational(0)] * 2)
    comp = st.models.SparseModelComponents[st.Rational](transition_matrix=builder.build(), state_labeling=lab,
                                                        reward_models={"steps": steps})
    return ExactChain(st.models.SparseDtmc[st.Rational](comp), states, index, starts)
