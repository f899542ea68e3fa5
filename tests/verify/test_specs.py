"""verify.specs: the shipped default set, and every kind of bad spec file."""
from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from lifedet.errors import InputError
from verify.properties import KINDS
from verify.specs import MAX_HORIZON, Severity, SpecError, default_specs_dir, load_specs
from verify.subject import Scope


def test_default_set_is_shipped_and_valid():
    d = default_specs_dir()
    files = sorted(d.glob("*.toml"))
    assert len(files) >= 2
    props = load_specs()
    assert len({p.id for p in props}) == len(props)
    # every kind is exercised: by the default set, or (the resource kinds, which need a mission
    # with [resources]) by the power mission's set
    power = load_specs(Path(__file__).resolve().parents[2] / "specs" / "orbilander-power")
    assert {p.kind for p in power} >= {"energy_floor", "sample_loss"}
    assert {p.kind for p in props} | {p.kind for p in power} == set(KINDS)
    assert not {p.kind for p in props} & {"energy_floor", "sample_loss"}
    assert all(p.description for p in props)
    # every property states its scope explicitly in the file
    for f in files:
        for e in tomllib.loads(f.read_text())["property"]:
            assert "scope" in e and "severity" in e, (f.name, e["id"])
    # every "never a wrong declaration" property is paired with a time-to-declaration one
    byid = {p.id: p for p in props}
    for p in props:
        if KINDS[p.kind].declaration_safety:
            assert p.paired_with in byid and KINDS[byid[p.paired_with].kind].liveness, p.id
    assert any(p.severity == Severity.CRITICAL for p in props)
    assert {p.scope for p in props} == set(Scope)


def _write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    f = tmp_path / name
    f.write_text(text)
    return f


GOOD = '''
[[property]]
id = "ok"
kind = "declares_within"
scope = "resets"
steps = 10
probability = 0.9
'''


@pytest.mark.parametrize("text, pid, key, words", [
    ('[[property]]\nid = "a"\nkind = "never_heard_of"\n', "a", "kind", "unknown kind"),
    ('[[property]]\nid = "a"\nkind = "declares_within"\nsteps = 3\nprobability = 0.5\ncolour = 1\n',
     "a", "colour", "unknown key"),
    ('[[property]]\nid = "a"\nkind = "declares_within"\nsteps = 3\n', "a", "probability", "missing"),
    ('[[property]]\nid = "a"\nkind = "declares_within"\nsteps = "3"\nprobability = 0.5\n', "a", "steps",
     "expected an integer"),
    ('[[property]]\nid = "a"\nkind = "declares_within"\nsteps = 3\nprobability = 1.5\n', "a", "probability",
     "probability in [0, 1]"),
    ('[[property]]\nid = "a"\nkind = "misclassification_bound"\nepsilon = true\n', "a", "epsilon", "boolean"),
    ('[[property]]\nkind = "feasible_actions"\n', None, "id", "missing"),
    ('[[property]]\nid = "a"\n', "a", "kind", "missing"),
    ('[[property]]\nid = "a"\nkind = "feasible_actions"\nscope = "everywhere"\n', "a", "scope", "expected one of"),
    ('[[property]]\nid = "a"\nkind = "evidence_before_declaration"\nmin_outcomes = 1\nscope = "all"\n',
     "a", "scope", "handles scopes"),
    ('[[property]]\nid = "a"\nkind = "feasible_actions"\nseverity = "urgent"\n', "a", "severity", "critical"),
    ('[[property]]\nid = "a"\nkind = "feasible_actions"\npaired_with = "nope"\n', "a", "paired_with", "unknown"),
    ('[[property]]\nid = "a"\nkind = "robust_to"\nproperties = ["a"]\n', "a", "accumulation_rate", "exactly one"),
    ('[[property]]\nid = "a"\nkind = "robust_to"\naccumulation_rate = 0.1\nproperties = ["zz"]\n', "a",
     "properties", "unknown property id"),
    ('[[property]]\nid = "a"\nkind = "declaration_confidence"\nmin_posterior = { biotic = 2 }\n', "a",
     "min_posterior", "probability"),
    ('[meta]\nx = 1\n', None, "meta", "unknown top-level key"),
])
def test_bad_spec_names_file_id_and_key(tmp_path, text, pid, key, words):
    f = _write(tmp_path, text)
    with pytest.raises(SpecError) as ei:
        load_specs(tmp_path)
    msg = str(ei.value)
    assert str(f) in msg and f"key '{key}'" in msg and words in msg, msg
    if pid:
        assert f"property '{pid}'" in msg
    assert ei.value.line is not None  # the line of the key (or of its table)
    assert isinstance(ei.value, InputError)


def test_duplicate_id_across_files(tmp_path):
    _write(tmp_path, GOOD, "a.toml")
    f2 = _write(tmp_path, GOOD, "b.toml")
    with pytest.raises(SpecError) as ei:
        load_specs(tmp_path)
    msg = str(ei.value)
    assert str(f2) in msg and "property 'ok'" in msg and "key 'id'" in msg and "a.toml" in msg


def test_folder_file_and_defaults(tmp_path):
    f = _write(tmp_path, GOOD)
    assert [p.id for p in load_specs(f)] == ["ok"]
    p = load_specs(tmp_path)[0]
    assert p.scope == Scope.RESETS and p.severity == Severity.MAJOR and p.params == {"steps": 10, "probability": 0.9}
    q = load_specs(_write(tmp_path, '[[property]]\nid = "f"\nkind = "feasible_actions"\n', "c.toml"))[0]
    assert q.scope == Scope.REACHABLE  # the default scope
    with pytest.raises(InputError, match="no spec files"):
        load_specs(tmp_path / "empty" if (tmp_path / "empty").mkdir() is None else None)
    with pytest.raises(InputError, match="not found"):
        load_specs(tmp_path / "missing")
    with pytest.raises(InputError, match="not valid TOML"):
        load_specs(_write(tmp_path, "[[property]\n", "broken.toml"))


def test_robust_to_mission_path_is_relative_to_the_spec_file(tmp_path):
    (tmp_path / "m.toml").write_text("x = 1\n")
    text = GOOD + '''
[[property]]
id = "r"
kind = "robust_to"
mission = "m.toml"
properties = ["ok"]
'''
    props = load_specs(_write(tmp_path, text))
    assert props[1].params["mission"] == str(tmp_path / "m.toml")


# ---------------------------------------------------------------------------------------------
# bounded work: horizons, and loading time linear in the file


@pytest.mark.parametrize("text, key", [
    ('kind = "feasible_actions"\nmax_probability = 0.1\nhorizon = 100000\n', "horizon"),
    ('kind = "feasible_actions"\nhorizon = 9223372036854775807\n', "horizon"),
    ('kind = "declares_within"\nsteps = 100000\nprobability = 0.5\n', "steps"),
])
def test_a_horizon_above_the_maximum_is_refused(tmp_path, text, key):
    """The bounded iteration costs one pass per step: 100,000 or 2^63 − 1 steps would run
    without bound, so they are refused, naming the key, the maximum and the alternative."""
    f = _write(tmp_path, f'[[property]]\nid = "h"\n{text}')
    with pytest.raises(SpecError) as ei:
        load_specs(f)
    msg = str(ei.value)
    assert f"key '{key}'" in msg and f"{MAX_HORIZON:,}" in msg and ei.value.line is not None, msg
    if key == "horizon":
        assert '"sample"' in msg
    at_max = text.replace("100000", str(MAX_HORIZON)).replace("9223372036854775807", str(MAX_HORIZON))
    assert load_specs(_write(tmp_path, f'[[property]]\nid = "h"\n{at_max}'))[0].id == "h"


def test_spec_loading_scans_each_file_once(tmp_path, monkeypatch):
    """Lines come from one index per file (`tomlsource.LineIndex`), not a re-scan per property
    (quadratic: 2,000 properties took 25–52 s, 100,000 never finished)."""
    from lifedet import tomlsource

    n = 300
    f = _write(tmp_path, "".join(f'[[property]]\nid = "p{i}"\nkind = "feasible_actions"\n\n' for i in range(n)))
    scans = []
    real = tomlsource._scan

    def counted(text):
        scans.append(1)
        return real(text)

    monkeypatch.setattr(tomlsource, "_scan", counted)
    props = load_specs(f)
    assert len(props) == n and props[-1].line == 4 * (n - 1) + 1
    assert len(scans) == 1


def test_a_spec_that_is_not_a_regular_file_says_what_it_is(tmp_path):
    """A FIFO is "a FIFO", not "not found" (and the read never blocks); a byte-order mark is
    named as such."""
    import os

    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    with pytest.raises(InputError, match=r"pipe\.toml: is a FIFO \(named pipe\), expected a regular spec file"):
        load_specs(fifo)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    with pytest.raises(InputError, match=r"bom\.toml: begins with a UTF-8 byte-order mark \(BOM"):
        load_specs(bom)
