"""verify.regions: exact envelope vs lifedet.policy's float regions vs brute-force exact argmax."""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lifedet.policy import assemble
from verify.regions import exact as RG


def _policy(model, mission, alpha, action, volume):
    return assemble(alpha, action, volume, model=model, mission_toml=mission.text, solver={"name": "hand"})


def _brute(alpha, b: Fraction) -> int:
    """Exact argmax of α·(1 − b, b), lowest row among ties: the onboard rule, no sweep."""
    vals = [Fraction(float(a0)) * (1 - b) + Fraction(float(a1)) * b for a0, a1 in alpha]
    m = max(vals)
    return vals.index(m)


@pytest.mark.parametrize("fixture", ["solved_072", "solved_0935"])
def test_solver_policies_certify_without_mismatch(fixture, request):
    _, model, _, policy = request.getfixturevalue(fixture)
    er = RG.certify(policy)
    assert er.mismatches == ()
    assert len(er.volumes) == model.n_volumes
    # the exact breakpoints are where the float ones are, and every breakpoint is an exact tie
    fl = policy.regions
    for x in (0, 1, 5, 20, 50, 100):
        vr = er.volumes[x]
        assert np.allclose([float(p) for p in vr.points], fl.points[fl.start[x]:fl.start[x + 1]], atol=1e-9)
        for k in range(1, len(vr.points) - 1):
            t = vr.points[k]
            left, right = vr.open_row[k - 1], vr.open_row[k]
            assert RG._value(policy, left, t) == RG._value(policy, right, t)


@pytest.mark.parametrize("fixture", ["solved_072", "solved_0935"])
def test_regions_agree_with_brute_force_on_dense_beliefs(fixture, request):
    _, model, _, policy = request.getfixturevalue(fixture)
    er = RG.certify(policy)
    bs = [Fraction(i, 400) for i in range(401)]
    for x in range(0, model.n_volumes, 7):
        s, e = policy.start[x], policy.start[x + 1]
        A = policy.alpha[s:e]
        vr = er.volumes[x]
        # dense grid plus every breakpoint and a rational just either side of it
        pts = bs + [p for p in vr.points] + [p + d for p in vr.points[1:-1] for d in (Fraction(1, 10**9), -Fraction(1, 10**9))]
        for b in pts:
            assert vr.row_at(b) == s + _brute(A, b), (x, b)
        # the float lookup of lifedet.policy agrees away from breakpoints
        fb = np.linspace(0, 1, 2001)
        far = np.min(np.abs(fb[:, None] - np.array([float(p) for p in vr.points])[None, :]), axis=1) > 1e-9
        rows = policy.regions.rows(np.full(far.sum(), x), fb[far])
        assert all(r == vr.row_at(Fraction(float(b))) for r, b in zip(rows, fb[far]))


coef = st.one_of(st.integers(-4, 4).map(float), st.floats(-5, 5, allow_nan=False, allow_infinity=False),
                 st.sampled_from([0.5, -0.5, 0.25, 1.0 / 3.0]))


@settings(max_examples=60, deadline=None)
@given(vectors=st.lists(st.tuples(coef, coef, st.integers(0, 8)), min_size=1, max_size=9))
def test_exact_envelope_matches_brute_force(vectors, default_model, default_mission):
    """Random vector sets with many exact ties (small integers, duplicates, parallel lines)."""
    alpha = np.array([[a, b] for a, b, _ in vectors])
    act = np.array([a for _, _, a in vectors])
    # one volume level: put everything at volume 0 and one dummy vector at every other level
    X = default_model.n_volumes
    al = np.vstack([alpha, np.zeros((X - 1, 2))])
    ac = np.concatenate([act, np.full(X - 1, 7)])
    vol = np.concatenate([np.zeros(len(alpha), dtype=int), np.arange(1, X)])
    pol = _policy(default_model, default_mission, al, ac, vol)
    er = RG.certify(pol)
    vr = er.volumes[0]
    pts = [Fraction(i, 97) for i in range(98)] + list(vr.points)
    pts += [p + d for p in vr.points for d in (Fraction(1, 10**6), -Fraction(1, 10**6)) if 0 <= p + d <= 1]
    for b in pts:
        assert vr.row_at(b) == _brute(alpha, b)
    for p in er.pieces(0):
        assert RG.recheck_piece(pol, 0, p)


def test_region_queries_on_a_hand_built_volume(default_model, default_mission):
    """Volume 26 of a hand policy: abiotic [0, .28), biotic island (.28, .32), abiotic, biotic."""
    X = default_model.n_volumes
    base_a = np.array([[0.0, -1.0], [-0.3, -0.3], [-1.0, 0.0], [-0.14, -0.64]])
    base_act = np.array([7, 7, 8, 8])
    al = [np.array([[0.0, -1.0], [-1.0, 0.0]])] * X
    ac = [np.array([7, 8])] * X
    al[26], ac[26] = base_a, base_act
    vol = np.concatenate([np.full(len(a), x) for x, a in enumerate(al)])
    pol = _policy(default_model, default_mission, np.vstack(al), np.concatenate(ac), vol)
    er = RG.certify(pol)
    pieces = [p for p in er.pieces(26) if not p.is_point]
    assert [p.action for p in pieces] == [7, 8, 7, 8]
    assert [float(p.hi) for p in pieces[:-1]] == pytest.approx([0.28, 0.32, 0.7])
    defects = RG.threshold_defects(er, 26, default_model.declares)
    # biotic is not an upper interval, abiotic not a lower one: each witnessed by (island, above)
    assert len(defects) == 2 and all(tuple(w.actions) == (8, 7) for w in defects)
    for w in defects:
        assert RG.recheck_witness(pol, w)
        assert w.beliefs[0] < w.beliefs[1]
    assert RG.threshold_defects(er, 25, default_model.declares) == []
    conf = RG.confidence_defects(er, 26, default_model.declares, {1: 0.95, 0: 0.95})
    assert conf and all(RG.recheck_witness(pol, w) for w in conf)
    # exact tie at the island's ends: the lower row (abiotic) wins exactly there
    t = [p for p in er.pieces(26) if p.is_point][1]
    assert t.action == 7 and RG.exact_action(pol, 26, RG.two_class(t.lo))[1] == 7


def test_logit_of_exact_rationals():
    assert RG.logit(Fraction(1, 2)) == 0.0
    assert RG.logit(Fraction(0)) == -np.inf and RG.logit(Fraction(1)) == np.inf
    big = Fraction(1, 10**400)
    assert RG.logit(big) == pytest.approx(-400 * np.log(10))
