"""policy.npz format, validation of bad files, exact regions and the onboard executor."""
from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lifedet.errors import InputError
from lifedet.policy import AlphaVectorPolicy, assemble, compute_regions, envelope, execute


def _toy_policy(model) -> AlphaVectorPolicy:
    X = model.n_volumes
    alpha = np.tile([[0.0, -1.0], [-1.0, 0.0]], (X, 1))
    action = np.tile([7, 8], X)
    volume = np.repeat(np.arange(X), 2)
    return assemble(alpha, action, volume, model=model, mission_toml="x", solver={"name": "toy"})


# -- file round trip and validation ---------------------------------------------------------


def test_round_trip_is_exact_and_deterministic(tmp_path, solved_072):
    _, model, _, policy = solved_072
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    policy.save(a)
    policy.save(b)
    assert a.read_bytes() == b.read_bytes()
    back = AlphaVectorPolicy.load(a)
    np.testing.assert_array_equal(back.alpha, policy.alpha)
    np.testing.assert_array_equal(back.action, policy.action)
    np.testing.assert_array_equal(back.volume, policy.volume)
    assert back.model_fingerprint == model.fingerprint
    assert back.solver == policy.solver
    assert back.action_names == model.action_names
    with np.load(a, allow_pickle=False) as z:  # the documented layout, readable without lifedet
        assert z["alpha"].dtype == np.float64 and z["action"].dtype == np.int64
        assert int(z["format_version"]) == 1
        assert np.all(np.diff(z["volume"]) >= 0)
        assert set(np.unique(z["volume"])) == set(range(model.n_volumes))
        assert json.loads(str(z["solver"]))["name"] == "sarsop"


def _arrays(policy) -> dict:
    return {
        "format_version": np.array(1, dtype=np.int64), "alpha": policy.alpha.copy(),
        "action": policy.action.copy(), "volume": policy.volume.copy(),
        "action_names": np.array(policy.action_names), "model_fingerprint": np.array("f" * 64),
        "mission_toml": np.array("x"), "solver": np.array("{}"),
    }


BAD = {
    "missing alpha": (lambda d: d.pop("alpha"), "missing array"),
    "float32 alpha": (lambda d: d.update(alpha=d["alpha"].astype(np.float32)), "'alpha'"),
    "1-d alpha": (lambda d: d.update(alpha=d["alpha"][:, 0].copy()), "'alpha'"),
    "nan alpha": (lambda d: d["alpha"].__setitem__((3, 1), np.nan), "NaN"),
    "inf alpha": (lambda d: d["alpha"].__setitem__((0, 0), np.inf), "NaN or inf"),
    "int32 action": (lambda d: d.update(action=d["action"].astype(np.int32)), "'action'"),
    "action out of range": (lambda d: d["action"].__setitem__(0, 42), "'action'"),
    "unsorted volume": (lambda d: d.update(volume=d["volume"][::-1].copy()), "'volume'"),
    "missing volume level": (lambda d: d.update(volume=np.where(d["volume"] == 5, 6, d["volume"])), "'volume'"),
    "bad format version": (lambda d: d.update(format_version=np.array(7, dtype=np.int64)), "format_version"),
    "solver not json": (lambda d: d.update(solver=np.array("{oops")), "'solver'"),
    "object array": (lambda d: d.update(mission_toml=np.array([{"a": 1}], dtype=object)), "pickle"),
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_policy_files_are_refused_with_a_clear_message(tmp_path, default_model, kind):
    edit, needle = BAD[kind]
    d = _arrays(_toy_policy(default_model))
    edit(d)
    path = tmp_path / "bad.npz"
    np.savez(path, **d)
    with pytest.raises(InputError) as e:
        AlphaVectorPolicy.load(path)
    assert str(path) in str(e.value) and needle in str(e.value)


def test_truncated_foreign_and_missing_files(tmp_path, default_model):
    good = tmp_path / "good.npz"
    _toy_policy(default_model).save(good)
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(good.read_bytes()[:300])
    text = tmp_path / "text.npz"
    text.write_text("not a zip")
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, weights=np.ones(3))
    for path, needle in ((trunc, "not a readable"), (text, "not an .npz archive"),
                         (foreign, "not a lifedet policy"), (tmp_path / "nope.npz", "not found")):
        with pytest.raises(InputError) as e:
            AlphaVectorPolicy.load(path)
        assert str(path) in str(e.value) and needle in str(e.value), str(e.value)


def test_save_is_atomic_and_keeps_the_old_file_on_failure(tmp_path, default_model, monkeypatch):
    path = tmp_path / "p.npz"
    _toy_policy(default_model).save(path)
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr("pathlib.Path.write_bytes", boom)
    with pytest.raises(OSError):
        _toy_policy(default_model).save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["p.npz"]  # no temporary file left behind


# -- regions and the executor ----------------------------------------------------------------


def test_executor_agrees_with_regions_in_every_region(solved_072, solved_0935):
    for _, model, _, policy in (solved_072, solved_0935):
        reg = policy.regions
        xs, bs = [], []
        for x in range(model.n_volumes):
            for lo, hi, row, _ in reg.volume(x):
                if hi - lo > 1e-9:
                    for t in (0.5, 1e-3, 1 - 1e-3):
                        xs.append(x), bs.append(lo + t * (hi - lo))
        got = reg.actions(np.array(xs), np.array(bs))
        for x, b, a in zip(xs, bs, got):
            assert policy.act(x, [1.0 - b, b]) == a


def test_regions_match_brute_force_argmax_on_dense_beliefs(solved_0935):
    _, model, _, policy = solved_0935
    b = np.linspace(0, 1, 2001)
    for x in (0, 3, 10, 20, 60, 100):
        vals = policy.values(x, np.stack([1 - b, b], axis=1))
        best = vals.max(axis=1)
        rows = policy.regions.rows(np.full(len(b), x), b) - policy.start[x]
        np.testing.assert_allclose(vals[np.arange(len(b)), rows], best, rtol=0, atol=1e-15)


def _exact_rows(alpha, b: Fraction) -> int:
    vals = [Fraction(a0) * (1 - b) + Fraction(a1) * b for a0, a1 in alpha]
    return vals.index(max(vals))  # first maximum = lowest row


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(-6, 6), st.integers(-6, 6)), min_size=1, max_size=9),
       st.lists(st.fractions(0, 1, max_denominator=12), min_size=1, max_size=20))
def test_regions_exact_on_integer_lines_including_ties(lines, probes):
    """Integer lines cross at rationals with small denominators, so probes hit breakpoints and
    ties exactly; the region lookup must follow the lowest-row tie rule there too."""
    alpha = np.array(lines, dtype=float)
    n = len(alpha)
    reg = compute_regions(alpha, np.arange(n), np.zeros(n, dtype=np.int64), 1)
    for q in probes:
        bf = float(q)
        if Fraction(bf) != q:  # only probes exactly representable as floats
            continue
        assert reg.rows(np.array([0]), np.array([bf]))[0] == _exact_rows(lines, q)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=1, max_size=30),
       st.lists(st.floats(0, 1), min_size=1, max_size=50))
def test_envelope_value_equals_max_on_random_lines(lines, probes):
    alpha = np.array(lines)
    pts, prow, orow = envelope(alpha)
    assert pts[0] == 0.0 and pts[-1] == 1.0 and np.all(np.diff(pts) > 0)
    b = np.array(probes)
    reg = compute_regions(alpha, np.arange(len(alpha)), np.zeros(len(alpha), dtype=np.int64), 1)
    rows = reg.rows(np.zeros(len(b), dtype=np.int64), b)
    vals = alpha[:, 0][None] * (1 - b[:, None]) + alpha[:, 1][None] * b[:, None]
    np.testing.assert_allclose(vals[np.arange(len(b)), rows], vals.max(axis=1), atol=1e-9)


def test_execute_is_plain_python():
    assert execute([[0.0, -1.0], [-1.0, 0.0]], [7, 8], [0.9, 0.1]) == 7
    assert execute([[0.0, -1.0], [-1.0, 0.0]], [7, 8], [0.5, 0.5]) == 7  # tie: lowest row
    assert execute([[0.0, -1.0], [-1.0, 0.0]], [7, 8], [0.1, 0.9]) == 8
    assert execute([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]], [0, 1], [0.5, 0.3, 0.2]) == 1  # 3 classes


def test_valid_envelope_ranks_vectors_a_few_ulps_apart_as_the_exact_regions_do():
    """Two plans that differ only in the last bits of α0 (a robust plan and the plan it came
    from: same α1) cross a third line a fraction of an ulp apart; to the right the one with the
    larger α0 is above everywhere below b = 1, although the other is steeper. The float
    regions of a rule-compliant policy act by the one above, as the exact regions (rationals)
    do; before, the other one could act on the whole interval (once rounded, its crossing came
    first or tied): found on a k = 2 policy of the default mission, 97 of 303 states. 200
    random third lines, 1–4 ulps apart: the float regions equal the exact ones every time."""
    from verify.regions.exact import certify

    a0 = -0.4137868282282003
    rng = np.random.default_rng(1)
    for _ in range(200):
        b0 = a0
        for _ in range(int(rng.integers(1, 5))):
            b0 = np.nextafter(b0, -1.0)
        alpha = np.array([[-rng.random() * 0.3, -0.3 - rng.random() * 0.5],  # best on the left
                          [a0, -0.0028], [b0, -0.0028]])  # the larger α0; a few ulps below, steeper
        policy = AlphaVectorPolicy(alpha=alpha, action=np.array([0, 1, 2]), volume=np.zeros(3, dtype=np.int64),
                                   action_names=("c", "a", "b"), model_fingerprint="x", mission_toml="",
                                   valid_lo=np.array([0.0, 0.1, 0.1]), valid_hi=np.ones(3))
        assert certify(policy).mismatches == (), alpha.tolist()
        assert 2 not in policy.regions.actions(np.zeros(3, dtype=np.int64), np.array([0.9, 0.999, 1 - 1e-9])).tolist()
