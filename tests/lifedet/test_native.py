"""lifedet's compiled kernels (`lifedet/native/kernels.c`) against their numpy twins, array for
array: the valid envelope, the dense instrument backup, the window plans, and whole ruled
solves; the environment switch and the digest check."""
from __future__ import annotations

import numpy as np
import pytest

from lifedet import native, solvers
from lifedet import policy as P
from lifedet.model import build_model
from lifedet.rules import from_dict
from lifedet.solvers import ruled
from tests.lifedet.solvers.test_rules import with_rules

pytestmark = pytest.mark.skipif(native.function("valid_envelope") is None,
                                reason="lifedet's compiled kernels are not built (no C compiler at install)")


def _random_case(rng, t: int):
    n = int(rng.integers(1, 30))
    alpha = rng.normal(size=(n, 2))
    if t % 3 == 0:
        alpha = np.round(alpha, 1)  # exact ties
    if t % 5 == 0:  # lines a few ulps apart (robust plans and their sources)
        alpha[1:] = alpha[:1] + rng.integers(-4, 5, size=(n - 1, 2)) * np.spacing(np.abs(alpha[:1]))
    digits = 2 if t % 2 else 8
    lo = np.where(rng.random(n) < 0.5, 0.0, np.round(rng.random(n), digits))
    hi = np.where(rng.random(n) < 0.5, 1.0, np.minimum(1.0, lo + np.round(rng.random(n), digits)))
    lo[0], hi[0] = 0.0, 1.0  # every belief has a valid vector
    return alpha, lo, hi


def _equal(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b))


def test_the_valid_envelope_equals_its_python_twin_on_random_lines():
    fn = native.function("valid_envelope")
    rng = np.random.default_rng(20)
    for t in range(1500):
        alpha, lo, hi = _random_case(rng, t)
        rows = np.arange(len(alpha))
        assert _equal(P._valid_envelope_py(alpha, rows, lo, hi), P._valid_envelope_native(fn, alpha, rows, lo, hi)), t


def test_the_valid_envelope_equals_its_python_twin_on_a_ruled_policy(tiny_mission):
    model = build_model(with_rules(tiny_mission, 0.95, 2))
    sol = solvers.run(model, precision=1e-6, timeout=60)
    fn = native.function("valid_envelope")
    for x in np.unique(sol.volume):
        rows = np.flatnonzero(sol.volume == x)
        assert _equal(P._valid_envelope_py(sol.alpha, rows, sol.valid_lo, sol.valid_hi),
                      P._valid_envelope_native(fn, sol.alpha, rows, sol.valid_lo, sol.valid_hi)), x


def test_a_belief_without_a_valid_vector_is_left_to_the_python_twin():
    fn = native.function("valid_envelope")
    alpha = np.array([[0.0, 1.0], [1.0, 0.0]])
    lo, hi = np.array([0.0, 0.6]), np.array([0.4, 1.0])
    with pytest.raises(ValueError):  # the Python twin's own error (no valid vector on (0.4, 0.6))
        P._valid_envelope_native(fn, alpha, np.arange(2), lo, hi)


@pytest.fixture
def numpy_only(monkeypatch):
    """The numpy paths: `native.function` finds nothing (as without a compiler)."""
    def use(on: bool) -> None:
        monkeypatch.setattr(native, "function", (lambda name: None) if on else _function)
    _function = native.function
    return use


@pytest.mark.parametrize("t, k", [(0.999, 0), (0.95, 2)])
def test_a_ruled_solve_is_the_same_with_and_without_the_kernels(tiny_mission, numpy_only, t, k):
    model = build_model(with_rules(tiny_mission, t, k))
    runs = []
    for off in (False, True):
        numpy_only(off)
        sol = solvers.run(model, precision=1e-9, timeout=60)
        runs.append((sol.alpha, sol.action, sol.volume, sol.valid_lo, sol.valid_hi, sol.root_lower, sol.root_upper))
    assert _equal(*runs)


def test_the_default_missions_backups_are_the_same_with_and_without_the_kernels(default_mission, numpy_only):
    """One round of sweeps on the default mission inside the shipped rules, then every
    informative instrument's dense backup and window plans of a spread of states, both ways."""
    from verify.specs import open_specs, rules_from_specs

    d = rules_from_specs(open_specs(), {x.name: x.declares for x in default_mission.declarations},
                         default_mission.hidden_states)
    model = build_model(default_mission.with_rules(from_dict(d.table)))
    s = ruled.RuledSarsop(model, ruled.planning_allowed(model))
    s.sweep_upper()
    s.sweep_lower()
    lb = np.linspace(-12.0, 12.0, 97)
    checked = 0
    for x in (7, 30, 64, 100):
        for a in model.instruments:
            if not (model.feasible[a, x] and model.informative[a, x]) or model.ends_at(int(a), x):
                continue
            sp, g, R = s._child(int(a), x), s.groups[int(a)], model.reward[a, x]
            out = []
            for off in (False, True):
                numpy_only(off)
                out.append(s._dense_instrument(sp, g, lb, R) + s.windows._after_outcomes(sp, g.llr, g.S, g.finite, R))
            assert _equal(*out), (x, a)
            checked += 1
    assert checked >= 8


def test_disabled_by_the_environment(monkeypatch):
    native.reset()
    monkeypatch.setenv("LIFEDET_NO_NATIVE", "1")
    try:
        assert native.function("valid_envelope") is None and native.function("window_plans") is None
    finally:
        monkeypatch.delenv("LIFEDET_NO_NATIVE")
        native.reset()
    assert native.function("valid_envelope") is not None


def test_a_library_built_from_another_source_is_not_loaded(monkeypatch):
    native.reset()
    monkeypatch.setattr(native, "source_digest", lambda: "0" * 64)
    try:
        with pytest.warns(native.StaleKernels, match="built from another kernels.c"):
            assert native.function("dense_instrument") is None
    finally:
        native.reset()
