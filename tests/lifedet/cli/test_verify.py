"""`lifedet verify`: exit codes 0/1/2, --strict, --json / --json-out schema, JUnit XML,
fingerprint mismatch, the default spec set, and that `lifedet --help` stays light."""
from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from lifedet.cli import main
from lifedet.policy import assemble
from verify import properties as P
from verify.verdict import Status, Verdict

SAFE = '''
[[property]]
id = "feasible"
kind = "feasible_actions"
scope = "all"
severity = "critical"

[[property]]
id = "eventually"
kind = "declares_eventually"
scope = "reachable"
severity = "critical"
'''

EVIDENCE = '''
[[property]]
id = "evidence"
kind = "evidence_before_declaration"
scope = "resets"
severity = "{sev}"
min_outcomes = 1
'''


@pytest.fixture(scope="module")
def files(tmp_path_factory, solved_072):
    mission, model, _, policy = solved_072
    d = tmp_path_factory.mktemp("verify_cli")
    policy.save(d / "p072.npz")
    # a threshold policy, correct by construction (see tests/test_properties.py)
    al, ac, vo = [], [], []
    for x in range(model.n_volumes):
        al.append([[0.0, -100.0], [-1.0, -1.0], [-100.0, 0.0]])
        ac.append([7, 6 if x == 0 else 2, 8])
        vo.append([x] * 3)
    thr = assemble(np.array(al).reshape(-1, 2), np.array(ac).ravel(), np.array(vo).ravel(), model=model,
                   mission_toml=mission.text, solver={"name": "hand", "lambda": 0.72})
    thr.save(d / "thr.npz")
    (d / "safe.toml").write_text(SAFE)
    (d / "evidence-major.toml").write_text(EVIDENCE.format(sev="major"))
    (d / "evidence-minor.toml").write_text(EVIDENCE.format(sev="minor"))
    other = mission.with_overrides(lam=0.9)
    (d / "other-mission.toml").write_text(other.text)
    return d


def _run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_exit_0_when_everything_holds(files, capsys):
    code, out, _ = _run(capsys, "verify", files / "thr.npz", files / "safe.toml")
    assert code == 0
    assert "PROVED" in out and "2 properties: 2 proved" in out


def test_exit_1_on_a_major_violation_with_trace(files, capsys):
    code, out, _ = _run(capsys, "verify", files / "p072.npz", files / "evidence-major.toml")
    assert code == 1
    assert "VIOLATED" in out and "trace for evidence" in out and "declare-abiotic" in out


def test_minor_violation_is_a_warning(files, capsys):
    code, out, _ = _run(capsys, "verify", files / "p072.npz", files / "evidence-minor.toml")
    assert code == 0
    assert "VIOLATED (warning)" in out


def test_strict_turns_inconclusive_into_exit_1(files, capsys, monkeypatch):
    k = P.KINDS["feasible_actions"]
    fake = P.Kind(k.name, k.params, k.scopes, lambda s, p, sib=None: Verdict(Status.INCONCLUSIVE, "budget spent"), k.doc)
    monkeypatch.setitem(P.KINDS, "feasible_actions", fake)
    code, out, _ = _run(capsys, "verify", files / "thr.npz", files / "safe.toml")
    assert code == 0 and "INCONCLUSIVE" in out
    junit = files / "strict.xml"
    code, _, _ = _run(capsys, "verify", files / "thr.npz", files / "safe.toml", "--strict", "--junit", junit)
    assert code == 1
    root = ET.parse(junit).getroot()
    assert root.find("testsuite").get("errors") == "1"


def test_json_junit_and_schema(files, capsys):
    jo, ju = files / "out" / "v.json", files / "out" / "v.xml"
    code, out, err = _run(capsys, "verify", files / "p072.npz", files / "evidence-major.toml",
                          "--json", "--json-out", jo, "--junit", ju)
    assert code == 1
    doc = json.loads(out)
    assert doc == json.loads(jo.read_text())
    assert "VIOLATED" in err  # the table goes to stderr with --json
    for k in ("schema", "policy", "specs", "mission", "model_fingerprint", "policy_fingerprint",
              "fingerprint_match", "lambda", "solver", "exit_code", "strict", "summary", "verdicts", "timing"):
        assert k in doc, k
    assert doc["schema"] == "lifedet-verify/1" and doc["exit_code"] == 1
    assert doc["summary"]["blocking"] == ["evidence"]
    v = doc["verdicts"][0]
    for k in ("id", "kind", "scope", "severity", "description", "source", "params", "status", "reason",
              "bounds", "exact", "engine", "time_s", "trace", "evidence"):
        assert k in v, k
    assert v["status"] == "VIOLATED" and v["scope"] == "resets" and v["severity"] == "major"
    step = v["trace"]["steps"][0]
    for k in ("volume", "belief", "belief_exact", "action", "action_name", "outcome", "outcome_label",
              "probability"):
        assert k in step
    root = ET.parse(ju).getroot()
    cases = root.findall(".//testcase")
    assert len(cases) == 1 and cases[0].find("failure") is not None
    assert root.get("tests") == "1" and root.get("failures") == "1"


def test_default_specs_when_no_folder_is_given(files, capsys):
    code, out, _ = _run(capsys, "verify", files / "p072.npz", "--json")
    doc = json.loads(out)
    from verify.specs import load_specs
    ids = [p.id for p in load_specs()]
    assert [v["id"] for v in doc["verdicts"]] == ids
    assert code == 1  # the λ = 0.72 policy declares at the prior from volume 25 up
    st = {v["id"]: v["status"] for v in doc["verdicts"]}
    assert st["feasible-actions"] == "PROVED" and st["declares-eventually"] == "PROVED"
    assert st["evidence-before-declaration-resets"] == "VIOLATED"
    assert st["confidence-95"] == "VIOLATED" and st["confidence-95-budget"] == "PROVED"
    assert set(doc["summary"]["warnings"]) == {"confidence-95"}
    quant = [v for v in doc["verdicts"] if v["bounds"] is not None]
    assert quant and all(v["bounds"]["lower"] <= v["bounds"]["upper"] for v in quant)
    assert all(v["bounds"]["rounding"] for v in quant)
    events = [v for v in doc["verdicts"] if v["probability"] is not None]
    for v in events:  # every event property carries its probability, the budget and the horizon
        pr = v["probability"]
        assert pr["lower"] <= pr["upper"] and pr["horizon"] == 200 and "rounding" in pr
        assert pr["max_probability"] == v["params"].get("max_probability")
    assert {v["id"] for v in events} >= {"confidence-95", "confidence-95-budget", "feasible-actions-reachable"}
    assert doc["timing"]["total_s"] < 60


def test_bad_input_exits_2(files, capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[[property]]\nid = "x"\nkind = "feasible_actions"\nwhen = "now"\n')
    code, _, err = _run(capsys, "verify", files / "p072.npz", bad)
    assert code == 2 and str(bad) in err and "property 'x'" in err and "key 'when'" in err
    assert "Traceback" not in err
    code, _, err = _run(capsys, "verify", tmp_path / "missing.npz", files / "safe.toml")
    assert code == 2 and "missing.npz" in err
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    code, _, err = _run(capsys, "verify", tmp_path / "junk.npz", files / "safe.toml")
    assert code == 2


def test_fingerprint_mismatch(files, capsys):
    code, _, err = _run(capsys, "verify", files / "p072.npz", files / "safe.toml",
                        "--mission", files / "other-mission.toml")
    assert code == 2 and "fingerprint mismatch" in err
    code, out, _ = _run(capsys, "verify", files / "p072.npz", files / "safe.toml",
                        "--mission", files / "other-mission.toml", "--allow-mismatch", "--json")
    doc = json.loads(out)
    assert code == 0 and doc["fingerprint_match"] is False


def test_help_stays_light():
    code = ("import sys; from lifedet.cli import build_parser; build_parser(); "
            "print(any(m in sys.modules for m in ('z3', 'networkx', 'verify.properties', 'verify.reach')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=Path(__file__).parent)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr
    r = subprocess.run([sys.executable, "-m", "lifedet.cli", "verify", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "--allow-mismatch" in r.stdout and "--junit" in r.stdout
