"""verify.specs: the shipped default set, and every kind of bad spec file."""
from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from lifedet.errors import InputError
from verify.properties import KINDS
from verify.specs import Severity, SpecError, default_specs_dir, load_specs
from verify.subject import Scope


def test_default_set_is_shipped_and_valid():
    d = default_specs_dir()
    files = sorted(d.glob("*.toml"))
    assert len(files) >= 2
    props = load_specs()
    assert len({p.id for p in props}) == len(props)
    assert {p.kind for p in props} == set(KINDS)  # every kind is exercised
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
