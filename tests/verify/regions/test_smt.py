"""verify.smt (z3) against the exact envelope: they must agree on every test policy."""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from verify.regions import exact as RG
from verify.regions import smt

DECLARES = np.array([-1] * 7 + [0, 1])


def _er_of(alpha, act):
    """Exact regions of one volume's vectors, without a policy object."""
    a0 = [Fraction(float(a)) for a in alpha[:, 0]]
    sl = [Fraction(float(b)) - a for b, a in zip(alpha[:, 1], a0)]
    pts, prow, orow = RG.exact_envelope(a0, sl, list(range(len(alpha))))
    vr = RG.VolumeRegions(0, tuple(pts), tuple(prow), tuple(orow))
    return RG.ExactRegions((vr,), np.asarray(act), ())


def _agree(alpha, act):
    er = _er_of(alpha, act)
    present = er.actions(0)
    for a in range(9):
        w = smt.find_action(alpha, act, a)
        assert (w is not None) == (a in present), (a, present)
        if w is not None:  # the witness is re-checked exactly, with the tie rule
            assert smt.exact_winner(alpha, act, w.beliefs[0])[1] == a
    for d, y in ((7, 0), (8, 1)):
        mine = [w for w in RG.threshold_defects(er, 0, DECLARES) if w.action == d]
        z = smt.threshold_defect(alpha, act, d, y)
        assert (z is not None) == bool(mine), (d, y, mine, z)


@pytest.mark.parametrize("fixture", ["solved_072", "solved_0935"])
def test_z3_agrees_with_regions_on_solver_policies(fixture, request):
    _, model, _, policy = request.getfixturevalue(fixture)
    for x in range(0, model.n_volumes, 3):
        s, e = policy.start[x], policy.start[x + 1]
        _agree(policy.alpha[s:e], policy.action[s:e])


coef = st.one_of(st.integers(-3, 3).map(float), st.floats(-4, 4, allow_nan=False, allow_infinity=False))


@settings(max_examples=40, deadline=None)
@given(vectors=st.lists(st.tuples(coef, coef, st.sampled_from([0, 1, 6, 7, 8])), min_size=1, max_size=7))
def test_z3_agrees_with_regions_on_random_vectors(vectors):
    alpha = np.array([[a, b] for a, b, _ in vectors])
    act = np.array([a for _, _, a in vectors])
    _agree(alpha, act)


def test_island_and_confidence_witnesses():
    alpha = np.array([[0.0, -1.0], [-0.3, -0.3], [-1.0, 0.0], [-0.14, -0.64]])
    act = np.array([7, 7, 8, 8])
    w = smt.threshold_defect(alpha, act, 8, 1)
    assert w is not None
    b_on, b_off = w.beliefs
    assert smt.exact_winner(alpha, act, b_on)[1] == 8 and smt.exact_winner(alpha, act, b_off)[1] != 8
    assert b_on[1] < b_off[1]
    # declare biotic below 0.95: the island
    c = smt.find_action(alpha, act, 8, below=(1, Fraction(95, 100)))
    assert c is not None and c.beliefs[0][1] < Fraction(95, 100)
    assert smt.find_action(alpha, act, 8, below=(1, Fraction(27, 100))) is None


def test_tie_point_only_action_is_absent_exactly():
    """Action 6 only ties at b = 1/2, where the lower row (action 7) wins: conservative z3
    says "maybe", the exact tier says no — as the regions do."""
    alpha = np.array([[0.0, -1.0], [-1.0, 0.0], [-0.5, -0.5]])
    act = np.array([7, 8, 6])
    assert 6 not in _er_of(alpha, act).actions(0)
    assert smt.find_action(alpha, act, 6) is None
    # with the tied vector first it wins the tie point, an isolated point region
    alpha2, act2 = alpha[[2, 0, 1]], act[[2, 0, 1]]
    assert 6 in _er_of(alpha2, act2).actions(0)
    w = smt.find_action(alpha2, act2, 6)
    assert w is not None and w.beliefs[0][1] == Fraction(1, 2)


def test_three_hidden_classes():
    """General simplex: action regions and convexity for three classes (z3 is the engine)."""
    e = np.eye(3)
    alpha = np.vstack([-(1 - e[i]) for i in range(3)] + [[-0.4, -0.4, -0.4]])
    act = np.array([7, 8, 9, 0])
    for a in (7, 8, 9, 0):
        w = smt.find_action(alpha, act, a)
        assert w is not None and smt.exact_winner(alpha, act, w.beliefs[0])[1] == a
        assert sum(w.beliefs[0]) == 1
    assert smt.find_action(alpha, act, 5) is None
    # each region is convex (one vector each) and contains its vertex
    for d, y in ((7, 0), (8, 1), (9, 2)):
        assert smt.threshold_defect(alpha, act, d, y) is None
    # two vectors of one declaration with a gap between them: not convex
    alpha3 = np.vstack([alpha, [[-0.9, -0.9, 0.2]]])
    act3 = np.append(act, 7)
    w = smt.find_nonconvex(alpha3, act3, 7)
    assert w is not None
    b1, b2, b3 = w.beliefs
    assert [smt.exact_winner(alpha3, act3, b)[1] == 7 for b in (b1, b2, b3)] == [True, False, True]
