"""The compiled-model cache (lifedet.modelcache): a hit gives the model a build gives, field by
field; the key follows the mission's data, not its comments; a bad entry is never used (a
warning, a rebuild, a replaced entry); LIFEDET_CACHE_DIR, --no-cache and `lifedet cache`.

Most tests replace the pgmpy step by a counter that returns the session model's tables, so
that "was pgmpy run?" is a number and the file runs in seconds; one test runs pgmpy for real."""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from lifedet import bayesnet, modelcache
from lifedet import mission as M
from lifedet.cli import main
from lifedet.model import Model, build_model
from lifedet.modelcache import ModelCacheWarning


@pytest.fixture
def inference(monkeypatch, default_model):
    """Counts pgmpy runs; returns the session model's likelihood tables (copies)."""
    calls = []
    real = bayesnet.instrument_likelihoods

    def fake(mission, net=None):
        if mission.kind != "bayesnet":  # tabular tables are the mission's own, no pgmpy
            return real(mission, net)
        calls.append(mission.name)
        return tuple(t.copy() for t in default_model.likelihoods)

    monkeypatch.setattr(bayesnet, "instrument_likelihoods", fake)
    return calls


def _entries(cache_dir) -> list:
    d = cache_dir / "models"
    return sorted(p.name for p in d.iterdir()) if d.is_dir() else []


def assert_same_model(a: Model, b: Model) -> None:
    """Equal field by field; arrays equal element by element with the same dtype and shape."""
    for f in dataclasses.fields(Model):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), f.name
        elif f.name in ("obs", "likelihoods"):
            assert len(x) == len(y), f.name
            for i, (u, v) in enumerate(zip(x, y)):
                assert (u is None) == (v is None), (f.name, i)
                if u is not None:
                    assert u.dtype == v.dtype and u.shape == v.shape and np.array_equal(u, v), (f.name, i)
        else:
            assert x == y, f.name
    assert a.fingerprint == b.fingerprint


# ---------------------------------------------------------------------------------------------
# round trip


def test_a_hit_is_the_built_model_field_by_field(cache, default_mission, default_model, monkeypatch):
    built = build_model(default_mission)  # real pgmpy inference, stored
    assert len(_entries(cache)) == 1
    assert built.fingerprint == default_model.fingerprint

    def no_pgmpy(*a, **k):
        raise AssertionError("pgmpy inference on a cache hit")

    monkeypatch.setattr(bayesnet, "instrument_likelihoods", no_pgmpy)
    loaded = build_model(default_mission)
    assert_same_model(loaded, built)
    assert loaded.obs[loaded.accumulate] is None and len(loaded.likelihoods) == len(default_mission.instruments)
    # and a build that bypasses the cache is the same decision problem
    assert build_model(default_mission, likelihoods=default_model.likelihoods).fingerprint == loaded.fingerprint


def test_second_build_reads_the_entry(cache, default_mission, inference):
    a = build_model(default_mission)
    b = build_model(default_mission)
    assert inference == ["orbilander"]
    assert_same_model(a, b)


def test_tabular_missions_and_given_likelihoods_bypass_the_cache(cache, tiger_mission, default_mission,
                                                                   default_model, inference):
    build_model(tiger_mission)
    build_model(default_mission.with_overrides(lam=0.5), likelihoods=default_model.likelihoods)
    assert _entries(cache) == [] and inference == []


# ---------------------------------------------------------------------------------------------
# key


def test_key_follows_the_data_not_the_comments(default_mission):
    text = default_mission.text
    k = modelcache.key(default_mission)
    commented = M.loads("# a new first line\n" + text.replace("\n", "   # note\n", 3) + "\n# end\n")
    assert modelcache.key(commented) == k
    assert modelcache.key(default_mission.with_overrides(lam=0.9)) != k
    assert modelcache.key(default_mission.with_overrides(accumulation_rate=0.05)) != k
    changed_cpd = M.loads(text.replace("{ probs = [0.15, 0.85] }", "{ probs = [0.25, 0.75] }", 1))
    assert changed_cpd.nodes["o1"].cpd[1, 1] == 0.75 and modelcache.key(changed_cpd) != k
    # the compiled network itself is part of the key: an in-memory edit never meets a stale entry
    assert modelcache.key(dataclasses.replace(default_mission, prior=np.array([0.8, 0.2]))) != k


def test_key_follows_the_library_versions(default_mission, monkeypatch):
    k = modelcache.key(default_mission)
    v = dict(modelcache.versions(), pgmpy="9.9.9")
    monkeypatch.setattr(modelcache, "versions", lambda: v)
    assert modelcache.key(default_mission) != k
    monkeypatch.setattr(modelcache, "code_digest", lambda: "0" * 64)
    assert modelcache.key(default_mission) != k


def test_versions_are_read_without_importing_the_libraries():
    code = ("import sys; from lifedet import modelcache; v = modelcache.versions(); "
            "print(sorted(v), [m for m in ('pgmpy', 'scipy.stats', 'networkx') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['lifedet', 'networkx', 'numpy', 'pgmpy', 'scipy'] []"


# ---------------------------------------------------------------------------------------------
# bad entries: warned about, rebuilt, replaced, never used


def _rebuilt_with_warning(mission, inference, match: str) -> Model:
    before = len(inference)
    with pytest.warns(ModelCacheWarning, match=match):
        model = build_model(mission)
    assert len(inference) == before + 1, "the entry should have been rebuilt"
    return model


def _then_a_clean_hit(mission, inference, model) -> None:
    before = len(inference)
    again = build_model(mission)  # no warning (warnings are errors in this suite)
    assert len(inference) == before, "the replaced entry should have been used"
    assert_same_model(again, model)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_corrupt_entry_is_rebuilt_with_a_warning_and_replaced(cache, default_mission, inference, damage):
    good = build_model(default_mission)
    path = modelcache.entry_path(default_mission)
    data = path.read_bytes()
    path.write_bytes({"garbage": b"not a zip file at all" * 100, "truncated": data[: len(data) // 2],
                      "empty": b""}[damage])
    model = _rebuilt_with_warning(default_mission, inference, "unusable")
    assert path.read_bytes() != b"" and np.load(path, allow_pickle=False)["format"] == modelcache.FORMAT
    assert_same_model(model, good)
    _then_a_clean_hit(default_mission, inference, model)


def _foreign(path, kind: str, default_mission) -> None:
    if kind == "other_arrays":
        np.savez(path, x=np.arange(3))
    elif kind == "pickled":
        with open(path, "wb") as fh:  # np.savez writes the object array with pickle inside
            np.savez(fh, format=np.array([{"evil": 1}], dtype=object))
    elif kind == "npy":
        with open(path, "wb") as fh:
            np.save(fh, np.arange(3))
    elif kind == "other_mission":  # a valid entry of another mission, copied over this one
        other = default_mission.with_overrides(lam=0.5)
        build_model(other)
        path.write_bytes(modelcache.entry_path(other).read_bytes())
    elif kind == "wrong_shape":
        z = dict(np.load(path, allow_pickle=False))
        z["likelihood_0"] = z["likelihood_0"][:10]
        np.savez(path, **z)
    elif kind == "not_probabilities":
        z = dict(np.load(path, allow_pickle=False))
        z["likelihood_1"] = -z["likelihood_1"]
        np.savez(path, **z)
    elif kind == "directory":
        path.unlink()
        path.mkdir()


@pytest.mark.parametrize("kind", ["other_arrays", "pickled", "npy", "other_mission", "wrong_shape",
                                  "not_probabilities"])
def test_foreign_entry_is_rebuilt_with_a_warning(cache, default_mission, inference, kind):
    good = build_model(default_mission)
    _foreign(modelcache.entry_path(default_mission), kind, default_mission)
    model = _rebuilt_with_warning(default_mission, inference, "unusable")
    assert_same_model(model, good)
    _then_a_clean_hit(default_mission, inference, model)


def test_fingerprint_mismatch_is_rebuilt(cache, default_mission, inference):
    good = build_model(default_mission)
    path = modelcache.entry_path(default_mission)
    z = dict(np.load(path, allow_pickle=False))
    t = z["likelihood_2"]
    z["likelihood_2"] = np.ascontiguousarray(t[::-1])  # valid probabilities, another model
    np.savez(path, **z)
    model = _rebuilt_with_warning(default_mission, inference, "fingerprint")
    assert_same_model(model, good)
    _then_a_clean_hit(default_mission, inference, model)
    # the recorded fingerprint is checked too, not only the tables
    z = dict(np.load(path, allow_pickle=False))
    z["fingerprint"] = np.array("0" * 64)
    np.savez(path, **z)
    _rebuilt_with_warning(default_mission, inference, "fingerprint")


def test_an_entry_that_cannot_be_written_is_a_warning_not_a_failure(tmp_path, monkeypatch, default_mission,
                                                                     default_model, inference):
    blocker = tmp_path / "a-file"
    blocker.write_text("the cache folder cannot be created below a file\n")
    monkeypatch.setenv("LIFEDET_CACHE_DIR", str(blocker))
    with pytest.warns(ModelCacheWarning, match="cannot write"):
        model = build_model(default_mission)
    assert model.fingerprint == default_model.fingerprint and blocker.read_text().startswith("the cache")


def test_a_directory_in_place_of_the_entry(cache, default_mission, inference):
    build_model(default_mission)
    _foreign(modelcache.entry_path(default_mission), "directory", default_mission)
    with pytest.warns(ModelCacheWarning) as record:
        build_model(default_mission)
    text = " ".join(str(w.message) for w in record)
    assert "is a directory" in text and "cannot write" in text and len(inference) == 2


def test_least_recently_used_entries_are_pruned(cache, default_mission, inference, monkeypatch):
    monkeypatch.setattr(modelcache, "MAX_ENTRIES", 2)
    a, b, c = (default_mission.with_overrides(lam=v) for v in (0.5, 0.6, 0.7))
    build_model(a)
    build_model(b)
    pa = modelcache.entry_path(a)
    os.utime(pa, (1, 1))  # a is the oldest ...
    build_model(a)  # ... until used again
    os.utime(modelcache.entry_path(b), (2, 2))
    build_model(c)
    assert _entries(cache) == sorted(p.name for p in (pa, modelcache.entry_path(c)))
    assert len(inference) == 3


# ---------------------------------------------------------------------------------------------
# where, and the off switches


def test_cache_dir_env_is_honoured(tmp_path, monkeypatch, default_mission, inference):
    monkeypatch.setenv("LIFEDET_CACHE_DIR", str(tmp_path / "here"))
    build_model(default_mission)
    assert modelcache.entry_path(default_mission).parent == tmp_path / "here" / "models"
    assert len(_entries(tmp_path / "here")) == 1


def test_without_the_env_the_user_cache_folder(tmp_path, monkeypatch):
    import platformdirs

    monkeypatch.delenv("LIFEDET_CACHE_DIR")
    monkeypatch.setattr(platformdirs, "user_cache_dir", lambda name, appauthor=None: str(tmp_path / name))
    assert modelcache.entries_dir() == tmp_path / "lifedet" / "models"


def test_switches_off(cache, default_mission, inference, monkeypatch):
    build_model(default_mission, cache=False)
    with modelcache.disabled():
        build_model(default_mission)
        assert not modelcache.enabled()
    assert modelcache.enabled()
    monkeypatch.setenv("LIFEDET_NO_CACHE", "1")
    build_model(default_mission)
    assert _entries(cache) == [] and len(inference) == 3


@pytest.mark.parametrize("argv", [["model", "--no-cache"], ["--no-cache", "model"]])
def test_no_cache_flag_is_honoured(cache, inference, capsys, argv):
    assert main(argv) == 0
    assert _entries(cache) == [] and inference == ["orbilander"]
    assert main(argv) == 0
    assert len(inference) == 2 and "fingerprint" in capsys.readouterr().out
    assert main(["model"]) == 0  # without the flag: stored, then used
    assert main(["model"]) == 0
    assert len(_entries(cache)) == 1 and len(inference) == 3


def test_every_command_takes_no_cache():
    from lifedet.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert "--no-cache" in p._option_string_actions, name


# ---------------------------------------------------------------------------------------------
# lifedet cache info|clear


def test_cache_info_and_clear(cache, default_mission, inference, capsys):
    assert main(["cache", "info"]) == 0
    assert "entries  0" in capsys.readouterr().out
    build_model(default_mission)
    build_model(default_mission.with_overrides(lam=0.5))
    keep = [cache / "models" / "notes.txt", cache / "other.npz"]
    for p in keep:
        p.write_text("not ours\n")
    (cache / "models" / "junk-0123456789abcdef01234567.npz").write_bytes(b"broken")
    assert main(["cache", "info", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["folder"] == str(cache / "models") and d["from"] == "LIFEDET_CACHE_DIR" and d["enabled"]
    assert d["count"] == 3 and d["bytes"] > 0 and {"pgmpy", "numpy", "scipy", "lifedet"} <= set(d["versions"])
    good = [e for e in d["entries"] if e["readable"]]
    assert len(good) == 2 and {e["mission"] for e in good} == {"orbilander"}
    assert [e["readable"] for e in d["entries"]].count(False) == 1
    assert main(["cache", "info"]) == 0
    out = capsys.readouterr().out
    assert "unreadable" in out and "orbilander" in out and str(cache / "models") in out
    assert main(["cache", "clear"]) == 0
    assert "removed 3 files" in capsys.readouterr().out
    assert _entries(cache) == ["notes.txt"] and all(p.exists() for p in keep)
    assert main(["cache", "clear", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["removed"] == 0
    assert main(["--no-cache", "cache", "info"]) == 0
    assert "off (--no-cache)" in capsys.readouterr().out


# ---------------------------------------------------------------------------------------------
# a warm `lifedet model` imports neither pgmpy nor scipy.stats nor scipy.special


def test_warm_model_command_imports_neither_pgmpy_nor_scipy(cache, default_mission, inference):
    """The model comes from this cache, the Beta/Gaussian CPDs from the CPD memo beside it
    (lifedet.cpdcache): the first run writes the memo (and needs scipy.special to compute it),
    the second imports none of pgmpy, scipy.stats, scipy.special."""
    build_model(default_mission)  # warm the model cache (the session tables, a valid entry)
    code = textwrap.dedent("""\
        import sys
        from lifedet.cli import main
        rc = main(['model'])
        print(rc, sorted(m for m in sys.modules if m.startswith(('pgmpy', 'scipy.stats', 'scipy.special'))))
    """)
    env = {**os.environ, "LIFEDET_CACHE_DIR": str(cache)}
    env.pop("LIFEDET_NO_CACHE", None)
    runs = []
    for _ in range(2):
        r = subprocess.run([sys.executable, "-W", "error", "-c", code], capture_output=True, text=True,
                           env=env, timeout=120)
        assert r.returncode == 0, r.stderr
        assert "Warning" not in r.stderr, r.stderr
        runs.append(r.stdout.strip().splitlines()[-1])
    assert "'scipy.special'" in runs[0] and "pgmpy" not in runs[0], runs[0]  # the check can see it
    assert runs[1] == "0 []", runs[1][-500:]
    # and a warm `lifedet solve` (beliefs through belief.expit's short-array path) neither
    solve = code.replace("main(['model'])", f"main(['solve', '--precision', '1e-3', '--quiet', '-o', {str(cache / 'p.npz')!r}])")
    r = subprocess.run([sys.executable, "-W", "error", "-c", solve], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0 and r.stdout.strip().splitlines()[-1] == "0 []", (r.stdout[-500:], r.stderr[-500:])
