"""The CPD memo (lifedet.cpdcache): a hit gives the arrays a computation gives, to the bit, for
every shipped mission; the key follows what the continuous nodes' arrays are a function of and
nothing else (a λ override or a study draw hits); a bad entry warns, is recomputed and
replaced; the off switches write nothing; `lifedet cache info|clear` see it.

"Was the memo used?" is the number of Beta/Gaussian discretisations the loader makes (a
counter around the real `discretise`)."""
from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest

from lifedet import cachedir, cpdcache, cpds, modelcache
from lifedet import mission as M
from lifedet.cli import main
from lifedet.cpdcache import CpdCacheWarning


@pytest.fixture
def computed(monkeypatch):
    """Counts the loader's discretisations of a Beta or Gaussian (the calls that need scipy;
    `probs` and `weights` rows are read directly, memo or not)."""
    calls = []
    real = cpds.discretise

    def counting(dist, *a, **k):
        if dist.family in ("beta", "gaussian"):
            calls.append(dist.key)
        return real(dist, *a, **k)

    monkeypatch.setattr(cpds, "discretise", counting)
    return calls


def _entries(cache_dir) -> list:
    d = cache_dir / "cpds"
    return sorted(d.iterdir()) if d.is_dir() else []


def _entry(cache_dir):
    (path,) = _entries(cache_dir)
    return path


def _reference(name_or_text: str) -> M.Mission:
    with cachedir.disabled():
        return M.load(name_or_text) if name_or_text in M.shipped_missions() else M.loads(name_or_text)


def assert_same_nodes(a: M.Mission, b: M.Mission) -> None:
    assert list(a.nodes) == list(b.nodes)
    for n, x in a.nodes.items():
        y = b.nodes[n]
        assert (x.form, x.given, x.parents, x.states, x.domain, x.meaning) == \
               (y.form, y.given, y.parents, y.states, y.domain, y.meaning), n
        assert x.cpd.dtype == y.cpd.dtype and x.cpd.shape == y.cpd.shape, n
        assert np.array_equal(x.cpd, y.cpd) and x.cpd.tobytes() == y.cpd.tobytes(), n
    assert np.array_equal(a.prior, b.prior)


# ---------------------------------------------------------------------------------------------
# round trip


@pytest.mark.parametrize("name", M.shipped_missions())
def test_a_hit_gives_the_computed_arrays_to_the_bit(cache, computed, name):
    ref = _reference(name)
    n_ref = len(computed)
    cold = M.load(name)
    assert len(computed) == 2 * n_ref  # a miss computes as a load without the memo does
    warm = M.load(name)
    assert len(computed) == 2 * n_ref, "a hit should not discretise"
    assert (n_ref > 0) == (ref.kind == "bayesnet")
    assert_same_nodes(cold, ref)
    assert_same_nodes(warm, ref)
    if ref.kind != "bayesnet":
        assert _entries(cache) == []  # tabular: no nodes, no memo
        return
    continuous = sorted(n for n, node in ref.nodes.items()
                        if node.form != "table" and cpds._continuous(tomllib_node(ref, n)))
    with np.load(_entry(cache), allow_pickle=False) as z:
        assert str(z["format"]) == cpdcache.FORMAT and z["names"].tolist() == continuous
        for i, n in enumerate(continuous):
            assert np.array_equal(z[f"cpd_{i}"], ref.nodes[n].cpd)


def tomllib_node(mission: M.Mission, name: str):
    import tomllib

    return tomllib.loads(mission.text)["nodes"][name].get("cpd")


def test_only_continuous_nodes_are_stored(cache, default_mission):
    M.load()
    with np.load(_entry(cache), allow_pickle=False) as z:
        names = z["names"].tolist()
    # orbilander: o5..o10 name a beta or gaussian; sL..o4 are probs (o6 mixes beta and weights)
    assert names == ["o10", "o5", "o6", "o7", "o8", "o9"]
    assert all(default_mission.nodes[n].form in ("given", "product") for n in names)


def test_model_fingerprints_do_not_move(cache, default_model):
    from lifedet.model import build_model

    M.load()  # store
    warm = M.load()  # hit
    assert build_model(warm, likelihoods=default_model.likelihoods).fingerprint == default_model.fingerprint


# ---------------------------------------------------------------------------------------------
# key


def test_overrides_and_other_nodes_still_hit(cache, computed, default_mission):
    text = default_mission.text
    M.load()
    n = len(computed)
    M.load().with_overrides(lam=0.5)
    default_mission.with_overrides(lam=0.9, accumulation_rate=0.05)
    edited = text.replace("lambda = 0.72", "lambda = 0.6", 1)
    assert edited != text
    M.loads(edited)
    # a probs node (not memoised) and a comment change nothing either
    M.loads(text.replace("{ probs = [0.15, 0.85] }", "{ probs = [0.25, 0.75] }", 1))
    M.loads("# a comment\n" + text)
    assert len(computed) == n and len(_entries(cache)) == 1


def test_a_study_draw_hits_the_memo_of_its_unperturbed_nodes(cache, computed, default_mission):
    from lifedet import uncertainty

    uncertainty.draw(default_mission, seed=1, index=0)  # o9 (pH) is the only continuous node left
    n = len(computed)
    assert n > 0 and len(_entries(cache)) == 1
    for i in (1, 2):
        uncertainty.draw(default_mission, seed=1, index=i)
    assert len(computed) == n and len(_entries(cache)) == 1


def _o5_as_weights(text: str, bins: int) -> str:
    """o5 (amino-acid count, parent of the continuous o8, o9, o10) as a weights node of `bins`
    bins: its children's tables (interpolated over o5's values) stay the same text."""
    old = 'domain = { lo = 0, hi = 22, bins = 23 }\ncpd.given = [{ beta = [1, 10] }, { beta = [3, 1] }]'
    assert old in text
    w = ", ".join(str(k + 1) for k in range(bins))
    text = text.replace(old, f'domain = {{ lo = 0, hi = {bins - 1}, bins = {bins} }}\n'
                             f'cpd.given = [{{ weights = [{w}] }}, {{ weights = [{w}] }}]', 1)
    return text.replace("o5 = { spread = 0.1, temper = 0.1 }", "o5 = { temper = 0.1 }", 1)


@pytest.mark.parametrize("edit", [
    ("{ beta = [1, 10] }", "{ beta = [1, 11] }"),  # a parameter of a continuous node
    ('domain = { lo = 0, hi = 100, bins = 5 }\ncpd.given = [{ beta = [1, 1] }',
     'domain = { lo = 0, hi = 100, bins = 6 }\ncpd.given = [{ beta = [1, 1] }'),  # its cardinality
    ('discretisation = "point"', 'discretisation = "bin"'),
    ("o5 bins 23", "o5 bins 24"),  # a parent's cardinality: the child's own table is the same text
])
def test_what_the_arrays_depend_on_is_in_the_key(cache, computed, default_mission, edit):
    text = default_mission.text
    if edit[0].startswith("o5 bins"):
        base, changed = _o5_as_weights(text, 23), _o5_as_weights(text, 24)
    else:
        assert edit[0] in text
        base, changed = text, text.replace(edit[0], edit[1], 1)
    M.loads(base)
    n = len(computed)
    assert M.loads(base) and len(computed) == n  # the base hits ...
    m = M.loads(changed)  # ... the edited text does not
    assert len(computed) > n and len(_entries(cache)) == 2
    assert_same_nodes(m, _reference(changed))
    n = len(computed)
    assert_same_nodes(M.loads(changed), m)
    assert len(computed) == n


def test_key_follows_versions_and_code(monkeypatch):
    specs = {"x": {"node": {"cpd": {"beta": [1.0, 2.0]}}, "shape": [5]}}
    k = cpdcache.key(specs, "point")
    assert cpdcache.key(specs, "bin") != k
    assert cpdcache.key({"x": {"node": {"cpd": {"beta": [1.0, 2.0000000000000004]}}, "shape": [5]}},
                        "point") != k  # floats exactly
    real = cachedir.version
    monkeypatch.setattr(cachedir, "version", lambda name: "9.9" if name == "scipy" else real(name))
    assert cpdcache.key(specs, "point") != k
    monkeypatch.setattr(cachedir, "version", real)
    monkeypatch.setattr(cachedir, "source_digest", lambda names: "0" * 64)
    assert cpdcache.key(specs, "point") != k


# ---------------------------------------------------------------------------------------------
# bad entries: warned about, recomputed, replaced, never used


def _damage(path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
        return
    if how == "empty":
        path.write_bytes(b"")
        return
    if how == "pickle":
        path.write_bytes(pickle.dumps({"format": cpdcache.FORMAT}))
        return
    if how == "pickled_npz":  # an object array inside an .npz needs pickle to load
        with open(path, "wb") as fh:
            np.savez(fh, format=np.array([{"evil": 1}], dtype=object))
        return
    z = dict(np.load(path, allow_pickle=False))
    if how == "wrong_shape":
        z["cpd_0"] = np.ascontiguousarray(z["cpd_0"][..., :-1])
    elif how == "nan":
        a = z["cpd_1"].copy()
        a.flat[0] = np.nan
        z["cpd_1"] = a
    elif how == "rows_not_one":
        z["cpd_2"] = z["cpd_2"] * 0.5
    elif how == "outside_0_1":  # rows still sum to 1
        a = z["cpd_3"].copy()
        rows = a.reshape(-1, a.shape[-1])
        rows[0] = 0.0
        rows[0, :2] = 1.5, -0.5
        z["cpd_3"] = a
    elif how == "float32":
        z["cpd_0"] = z["cpd_0"].astype(np.float32)
    elif how == "missing_array":
        del z["cpd_4"]
    elif how == "names":
        z["names"] = z["names"][::-1]
    elif how == "other_key":
        z["key"] = np.array("0" * 64)
    elif how == "other_format":
        z["format"] = np.array("lifedet-cpd-memo-0")
    elif how == "no_names":
        del z["names"]
    np.savez(path, **z)


@pytest.mark.parametrize("how", ["truncated", "empty", "pickle", "pickled_npz", "wrong_shape", "nan",
                                 "rows_not_one", "outside_0_1", "float32", "missing_array", "names",
                                 "other_key", "other_format", "no_names"])
def test_a_bad_entry_warns_is_recomputed_and_replaced(cache, computed, default_mission, how):
    ref = _reference(default_mission.text)
    M.load()
    path = _entry(cache)
    _damage(path, how)
    n = len(computed)
    with pytest.warns(CpdCacheWarning, match="unusable"):
        m = M.load()
    assert len(computed) > n, "the arrays should have been recomputed"
    assert_same_nodes(m, ref)
    n = len(computed)
    again = M.load()  # the replaced entry: no warning (warnings are errors here), no arithmetic
    assert len(computed) == n
    assert_same_nodes(again, ref)
    assert _entries(cache) == [path]


def test_a_directory_in_place_of_the_entry(cache, computed, default_mission):
    M.load()
    path = _entry(cache)
    path.unlink()
    path.mkdir()
    with pytest.warns(CpdCacheWarning) as record:
        m = M.load()
    text = " ".join(str(w.message) for w in record)
    assert "is a directory" in text and "cannot write" in text
    assert_same_nodes(m, default_mission)


def test_an_entry_that_cannot_be_written_is_a_warning(tmp_path, monkeypatch, default_mission):
    blocker = tmp_path / "a-file"
    blocker.write_text("no cache folder below a file\n")
    monkeypatch.setenv("LIFEDET_CACHE_DIR", str(blocker))
    with pytest.warns(CpdCacheWarning, match="cannot write"):
        m = M.load()
    assert_same_nodes(m, default_mission)


def test_least_recently_used_entries_are_pruned(cache, monkeypatch, default_mission):
    monkeypatch.setattr(cpdcache, "MAX_ENTRIES", 2)
    a, b, c = (default_mission.text.replace("{ beta = [1, 10] }", f"{{ beta = [1, {v}] }}", 1)
               for v in (10, 11, 12))
    M.loads(a)
    (pa,) = _entries(cache)
    M.loads(b)
    (pb,) = set(_entries(cache)) - {pa}
    os.utime(pa, (1, 1))  # a is the oldest ...
    M.loads(a)  # ... until used again (a hit touches its entry)
    os.utime(pb, (2, 2))
    M.loads(c)
    assert len(_entries(cache)) == 2 and pa in _entries(cache) and pb not in _entries(cache)


# ---------------------------------------------------------------------------------------------
# off switches and `lifedet cache`


def test_switches_off_write_nothing(cache, computed, monkeypatch):
    with modelcache.disabled():
        assert not cpdcache.enabled()
        M.load()
    per_load = len(computed)
    with cachedir.disabled():
        M.load()
    monkeypatch.setenv("LIFEDET_NO_CACHE", "1")
    M.load()
    assert _entries(cache) == [] and not cache.exists()
    monkeypatch.delenv("LIFEDET_NO_CACHE")
    M.load()
    assert len(_entries(cache)) == 1 and len(computed) == 4 * per_load
    with modelcache.disabled():  # nor is an entry read inside the switch
        M.load()
    assert len(computed) == 5 * per_load
    M.load()
    assert len(computed) == 5 * per_load


def test_no_cache_flag_bypasses_the_memo(cache, computed, capsys):
    assert main(["--no-cache", "model"]) == 0
    assert _entries(cache) == []
    capsys.readouterr()


def test_cache_info_and_clear_see_the_memo(cache, capsys):
    M.load()
    M.load("orbilander-authors")
    (cache / "cpds" / "notes.txt").write_text("not ours\n")
    assert main(["cache", "info", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["cpds"]["count"] == 2 and d["cpds"]["bytes"] > 0 and d["cpds"]["folder"] == str(cache / "cpds")
    assert d["count"] == 0  # the models' own fields are unchanged: no model built here
    assert main(["cache", "info"]) == 0
    assert "cpds     2," in capsys.readouterr().out
    assert main(["cache", "clear"]) == 0
    assert "removed 2 CPD memo files" in capsys.readouterr().out
    assert [p.name for p in _entries(cache)] == ["notes.txt"]
    assert main(["cache", "clear", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cpds"]["removed"] == 0
