"""On-board resources (battery energy, sample age) against an independent brute force.

The tiny mission has capacity 3, energy 0..4 and sample age 0..3, so the observed states
(v, e, g) number 4·5·4 = 80 (60 in the variant with max_age 2) and every belief reachable from the prior is a finite set: an
instrument consumes volume and ages the sample, the age limit ends the episode, accumulation
returns to the prior. The reference below re-derives the dynamics from the Mission object and
the instruments' likelihood tables alone (the rules of `lifedet.resources`), enumerates that
belief graph and solves it by exact value iteration. It never reads the model's informative /
feasible / next_volume / reward / ends arrays: the point is to check them, and the solvers
that run on them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy import sparse

from lifedet import mission as M
from lifedet import solvers
from lifedet.bayesnet import instrument_likelihoods
from lifedet.kernel import accumulation_kernel
from lifedet.model import Model, build_model

PRECISION = 1e-6
SLACK = 1e-9  # float slack of a bound against the reference value
GRID_RESOLUTION = 1e-5  # the grid's gap at convergence on these missions (default spacing)
DEFAULT_FINGERPRINT = "11e3f9107759f4beb881f2d387f7914757f1481d06caee5f3d47e99217568bee"

# The brief's mission, and a variant where losing the sample matters to the optimum: with
# max_age 3 on a capacity-3 chamber the volume runs out before the age limit on every fresh
# sample, so a run at the limit happens only from the (v, e, 3) roots, and at loss_cost 0.5 it
# is never optimal there; with max_age 2 and no loss cost it is reachable and, at the limit's
# roots, the best action — so a solver that continued after a lost sample would be caught
# (the variants: `tiny_power_text` in tests/conftest.py).
@pytest.fixture(scope="module", params=["brief", "cheap-loss"])
def power_mission(request, tiny_power_text) -> M.Mission:
    return M.loads(tiny_power_text(request.param), source=f"<tiny-power {request.param}>")


@pytest.fixture(scope="module")
def power_model(power_mission: M.Mission) -> Model:
    return build_model(power_mission, cache=False)


# ---------------------------------------------------------------------------------------------
# the reference: dynamics read from the Mission, nothing from lifedet.model


@dataclass(frozen=True)
class Step:
    """One action at one observed state, as the reference reads the rules."""

    feasible: bool
    reward: tuple[float, float]  # R(x, y, a) per hidden class (abiotic, biotic)
    ends: bool  # the episode is over after it (a declaration, a sample lost to age)
    nxt: tuple[int, int, int] | None  # (v', e', g') of a deterministic move, None for accumulate


class Reference:
    """The tiny mission's dynamics from the Mission's numbers and the likelihood tables."""

    def __init__(self, m: M.Mission):
        assert m.choices.declaration == "terminal", "the reference implements terminal declarations"
        assert m.choices.informative == "feasible", "the reference: an instrument informs when it can run"
        assert m.reward.running_cost == "current_volume"
        assert len(m.hidden_states) == 2
        en, age = m.resources.energy, m.resources.sample_age
        assert en is not None and age is not None
        self.V, self.E, self.G = m.capacity, en.capacity, age.max_age
        self.nE, self.nG = self.E + 1, self.G + 1
        self.n_states = (self.V + 1) * self.nE * self.nG
        self.reserve = en.reserve
        self.recharge = math.floor(en.recharge * (1.0 - en.degradation))
        self.e0 = en.initial
        self.loss = age.loss_cost
        self.lam, self.tau, self.gamma = m.reward.lam, m.reward.tau, m.discount
        self.prior = float(m.prior[1]) / float(m.prior[0] + m.prior[1])
        liks = instrument_likelihoods(m)
        # actions by name, in an order of the reference's own: (name, kind, use, draw, table/class)
        self.actions: list[tuple[str, str, int, int, object]] = [
            (i.name, "instrument", int(i.use), int(i.energy), np.asarray(L, dtype=float))
            for i, L in zip(m.instruments, liks)]
        self.actions.append(("accumulate", "accumulate", 0, int(en.accumulate), None))
        self.actions += [(d.name, "declare", 0, int(en.declare), int(d.declares)) for d in m.declarations]
        acc = m.accumulation
        self.kernel = accumulation_kernel(self.V, acc.rate, acc.sd_fraction, acc.kernel, acc.support_sd).dense()

    def encode(self, v: int, e: int, g: int) -> int:
        return (v * self.nE + e) * self.nG + g

    def decode(self, x: int) -> tuple[int, int, int]:
        return x // (self.nE * self.nG), (x // self.nG) % self.nE, x % self.nG

    def step(self, a: int, v: int, e: int, g: int) -> Step:
        name, kind, use, draw, extra = self.actions[a]
        avail = min(e + self.recharge, self.E)
        powered = avail - draw >= self.reserve
        e2 = max(avail - draw, 0)
        run = -(1.0 - self.lam) * v / self.V
        if kind == "instrument":
            feasible = v >= use and powered
            lost = g == self.G
            r = run - (self.loss * self.lam if lost else 0.0)
            return Step(feasible, (r, r), lost, (max(v - use, 0), e2, 0 if lost else g + 1))
        if kind == "accumulate":
            return Step(True, (run, run), False, None)
        d = int(extra)  # declaration of class d
        r = [-self.lam, -self.lam]
        r[d] = -self.tau * self.lam if d == 0 else 0.0
        return Step(powered, (r[0], r[1]), True, (v, e2, 0))

    def accumulate_row(self, v: int, e: int) -> dict[tuple[int, int, int], float]:
        """P(v', e', g') after accumulating at (v, e): the kernel's volume, the energy drawn, age 0."""
        e2 = max(min(e + self.recharge, self.E) - self.actions[self.index("accumulate")][3], 0)
        return {(vp, e2, 0): float(p) for vp, p in enumerate(self.kernel[v]) if p > 0}

    def index(self, name: str) -> int:
        return [n for n, *_ in self.actions].index(name)

    def outcomes(self, a: int, b: float) -> list[tuple[float, float]]:
        """(probability, posterior P(biotic)) of every outcome of instrument a at belief b."""
        L = self.actions[a][4]
        out = []
        for l0, l1 in L:
            p = (1.0 - b) * l0 + b * l1
            if p > 0:
                out.append((p, b * l1 / p))
        return out

    def solve(self, tol: float = 1e-13, min_posterior: float | None = None) -> np.ndarray:
        """V*(x, prior) for every observed state x: value iteration over the belief graph
        reachable from the prior at every x (keys: the state and the belief to 12 digits).
        Infeasible actions are not available; with `min_posterior` T a declaration only where
        the declared class has posterior ≥ T (the flight rule). Vectorised: one sparse matrix
        of the Q rows."""
        key = lambda x, b: (x, round(b, 12))  # noqa: E731
        nodes: dict[tuple[int, float], int] = {}
        beliefs: list[float] = []
        todo: list[tuple[int, float]] = []
        rows: list[tuple[int, float, list[tuple[float, tuple[int, float]]]]] = []  # node, r, succ

        def node(x: int, b: float) -> int:
            k = key(x, b)
            if k not in nodes:
                nodes[k] = len(beliefs)
                beliefs.append(b)
                todo.append((x, b))
            return nodes[k]

        for x in range(self.n_states):
            node(x, self.prior)
        while todo:  # every node is queued once, when node() first meets it
            x, b = todo.pop()
            i = nodes[key(x, b)]
            v, e, g = self.decode(x)
            for a, (_, kind, *_rest) in enumerate(self.actions):
                s = self.step(a, v, e, g)
                if not s.feasible:
                    continue
                if min_posterior is not None and kind == "declare":
                    if (b if int(self.actions[a][4]) == 1 else 1.0 - b) < min_posterior:
                        continue
                r = (1.0 - b) * s.reward[0] + b * s.reward[1]
                succ: list[tuple[float, tuple[int, float]]] = []
                if kind == "accumulate":
                    succ = [(p, (self.encode(*n), self.prior)) for n, p in self.accumulate_row(v, e).items()]
                elif kind == "instrument" and not s.ends:
                    xp = self.encode(*s.nxt)
                    succ = [(p, (xp, bp)) for p, bp in self.outcomes(a, b)]
                rows.append((i, r, succ))
                for _, (xp, bp) in succ:
                    node(xp, bp)
        N = len(beliefs)
        rows.sort(key=lambda t: t[0])
        owner = np.array([i for i, _, _ in rows])
        assert np.array_equal(np.unique(owner), np.arange(N)), "a state without a feasible action"
        R = np.array([r for _, r, _ in rows])
        ii, jj, pp = [], [], []
        for q, (_, _, succ) in enumerate(rows):
            for p, k in succ:
                ii.append(q)
                jj.append(nodes[key(*k)])
                pp.append(self.gamma * p)
        T = sparse.csr_matrix((pp, (ii, jj)), shape=(len(rows), N))
        starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        W = np.zeros(N)
        for _ in range(100_000):
            new = np.maximum.reduceat(R + T @ W, starts)
            delta = float(np.max(np.abs(new - W)))
            W = new
            if delta < tol:
                break
        else:  # pragma: no cover
            raise AssertionError("value iteration did not converge")
        self.n_nodes = N
        return np.array([W[nodes[key(x, self.prior)]] for x in range(self.n_states)])


@pytest.fixture(scope="module")
def reference(power_mission: M.Mission) -> Reference:
    return Reference(power_mission)


@pytest.fixture(scope="module")
def optimum(reference: Reference) -> np.ndarray:
    return reference.solve()


# ---------------------------------------------------------------------------------------------
# tests


def test_the_reference_is_not_trivial(reference: Reference, optimum: np.ndarray):
    """Guards the reference itself: the resources must bind (otherwise every comparison below
    would pass on a model that ignores them). With a full battery at v = 3 measuring pays; with
    an empty one it does not (only accumulation or nothing), and the age limit is reachable."""
    r = reference
    assert r.n_states == 4 * 5 * (r.G + 1) and r.n_nodes > r.n_states
    full, empty = optimum[r.encode(3, 4, 0)], optimum[r.encode(3, 0, 0)]
    assert full > empty + 1e-3, (full, empty)
    # a lost sample is a real outcome: at age G a feasible run ends the episode; without a
    # loss cost that is the best action at the limit's roots (the variant's reason to exist)
    lose = r.step(r.index("Nanopore"), 3, 4, r.G)
    assert lose.feasible and lose.ends
    if r.loss == 0.0:
        assert optimum[r.encode(3, 4, r.G)] == pytest.approx(lose.reward[0], abs=1e-12)
    else:
        assert optimum[r.encode(3, 4, r.G)] > lose.reward[0] + 1e-3


def _bracket(model: Model, sol, optimum: np.ndarray, reference: Reference, precision: float) -> None:
    assert sol.root_lower.shape == (model.n_volumes,) == optimum.shape
    bad = []
    for x in range(model.n_volumes):
        lo, up, v = float(sol.root_lower[x]), float(sol.root_upper[x]), float(optimum[x])
        if not (lo <= v + SLACK and v <= up + SLACK and up - lo <= precision + SLACK):
            bad.append((x, reference.decode(x), lo, v, up))
    assert not bad, f"{len(bad)} roots not bracketed, (x, (v, e, g), lower, V*, upper): {bad[:8]}"


def test_sarsop_brackets_the_brute_force_optimum_at_every_root(power_model, optimum, reference):
    """SARSOP's per-root interval at the prior (`root_lower`/`root_upper`, its cL/cU) holds V*
    at every (v, e, g) and is at most the precision wide."""
    sol = solvers.run(power_model, "sarsop", precision=PRECISION, timeout=30)
    assert sol.stop_reason == "precision"
    _bracket(power_model, sol, optimum, reference, PRECISION)


def test_grid_brackets_the_brute_force_optimum_at_every_root(power_model, optimum, reference):
    """The certified grid reports the same kind of interval (root_lower/root_upper at the
    prior of every x), so it must hold V* too. Its width is limited by the log-odds spacing
    (chords between grid points): on the brief's mission it converges at a gap of 7.1e-6 at
    (v, e, g) = (3, 1, 1) with the default spacing 1/64 (1.2e-6 at 1/256), its lower bound
    equal to V* there; so the width is held to the grid's resolution when it converges
    instead of reaching the precision. The bracket itself is never relaxed."""
    sol = solvers.run(power_model, "grid", precision=PRECISION, timeout=30)
    assert sol.stop_reason in ("precision", "converged")
    _bracket(power_model, sol, optimum, reference, PRECISION if sol.stop_reason == "precision" else GRID_RESOLUTION)


def test_the_model_arrays_are_the_reference_dynamics(power_model: Model, reference: Reference):
    """The direct test of the build: at every (a, x), feasibility, the successor index, where
    the episode ends, the reward per class, and the accumulation kernel's row over (v, e, g)."""
    m, r = power_model, reference
    assert m.n_volumes == r.n_states
    assert m.start_state == r.encode(0, r.e0, 0)
    sp = m.space
    for x in range(r.n_states):
        assert (int(sp.volume[x]), int(sp.energy[x]), int(sp.age[x])) == r.decode(x)
    assert sorted(m.action_names) == sorted(n for n, *_ in r.actions)
    penalty = m.reward.min()
    diffs: list[tuple] = []
    for ra, (name, kind, *_rest) in enumerate(r.actions):
        a = m.action_index(name)
        for x in range(r.n_states):
            v, e, g = r.decode(x)
            s = r.step(ra, v, e, g)
            where = (name, x, (v, e, g))
            if bool(m.feasible[a, x]) != s.feasible:
                diffs.append(where + ("feasible", bool(m.feasible[a, x]), s.feasible))
                continue
            if kind == "instrument" and bool(m.informative[a, x]) != s.feasible:
                diffs.append(where + ("informative", bool(m.informative[a, x]), s.feasible))
            if not s.feasible:
                if not np.all(m.reward[a, x] == penalty):
                    diffs.append(where + ("infeasible reward", m.reward[a, x].tolist(), penalty))
                continue
            if not np.allclose(m.reward[a, x], s.reward, rtol=0, atol=1e-12):
                diffs.append(where + ("reward", m.reward[a, x].tolist(), s.reward))
            if kind == "instrument" and m.ends_at(a, x) != s.ends:
                diffs.append(where + ("ends", m.ends_at(a, x), s.ends))
            if kind == "declare" and m.ends_at(a, x):  # a declaration ends by its kind, not by the mask
                diffs.append(where + ("ends mask on a declaration", True, False))
            if kind == "accumulate":
                if int(m.next_volume[a, x]) != -1 or m.ends_at(a, x):
                    diffs.append(where + ("accumulate next/ends", int(m.next_volume[a, x]), m.ends_at(a, x)))
                nxt, p = m.acc_kernel.row(x)
                got = {r.decode(int(xp)): float(q) for xp, q in zip(nxt, p) if q > 0}
                want = r.accumulate_row(v, e)
                if got.keys() != want.keys() or any(abs(got[k] - want[k]) > 1e-12 for k in want):
                    diffs.append(where + ("accumulate row", got, want))
            elif not s.ends or kind == "declare":
                # the successor of a run that keeps the sample; a declaration's is documented
                # as a new sample at the same volume (age 0, energy drawn), unused when terminal
                want_x = r.encode(*s.nxt)
                if int(m.next_volume[a, x]) != want_x:
                    got_x = int(m.next_volume[a, x])
                    diffs.append(where + ("next", got_x, r.decode(got_x) if got_x >= 0 else None,
                                          want_x, s.nxt))
    assert not diffs, f"{len(diffs)} differences (action, x, (v, e, g), what, model, reference): {diffs[:10]}"


def test_the_default_mission_without_resources_is_unchanged():
    """No `[resources]` table: the model is bit-identical to before (same fingerprint, x is the
    volume)."""
    model = build_model(M.load(), cache=False)
    assert model.n_volumes == 101
    assert model.states is None and model.ends is None
    assert model.fingerprint == DEFAULT_FINGERPRINT


def test_planning_inside_a_confidence_rule_brackets_the_constrained_optimum(power_mission, reference):
    """Flight rules and resources compose: the rule-constrained SARSOP on the power mission
    with `min_posterior = 0.99` for both declarations brackets the brute-force optimum over
    the constrained belief MDP (declarations only at posterior ≥ 0.99) at every root, and the
    rule changes the optimum (so the comparison can fail)."""
    text = power_mission.text.rstrip() + (
        "\n\n[rules.declare-abiotic]\nmin_posterior = 0.99\n\n[rules.declare-biotic]\nmin_posterior = 0.99\n")
    ruled = M.loads(text, source="<tiny-power with rules>")
    model = build_model(ruled, cache=False)
    sol = solvers.run(model, precision=1e-6, timeout=60)
    want = reference.solve(min_posterior=0.99)
    assert np.max(np.abs(want - reference.solve())) > 1e-3  # the rule binds
    _bracket(model, sol, want, reference, 1e-6)
