"""`lifedet demo`: the README's main job, end to end on the default mission."""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from lifedet.cli import main
from lifedet.policy import AlphaVectorPolicy


@pytest.mark.slow
def test_demo_solves_inside_the_rules_verifies_and_reports(tmp_path, capsys):
    """The main job: the unconstrained optimum (the baseline) and the policy inside the rules
    the shipped specs state, both verified; the report is on the rule-compliant one. A coarser
    root gap than the demo's default keeps the test short; the banner still follows from the
    proofs (the benchmark and the note record the default's)."""
    from verify.specs import mission_rules, open_specs

    out = tmp_path / "reports" / "demo"
    assert main(["demo", "--out", str(out), "--rules-precision", "5e-2"]) == 0
    cap = capsys.readouterr()
    lines = cap.out.strip().split("\n")
    assert lines[-1].startswith("report") and str(out) + ".html" in lines[-1]
    assert "seeded defects caught" in lines[-2]
    assert "solving inside the rules" in cap.err  # stage lines on stderr
    policy = AlphaVectorPolicy.load(out / "policy.npz")
    base = AlphaVectorPolicy.load(out / "unconstrained.npz")
    assert base.solver["root_gap"] <= 1e-6 and policy.solver["root_gap"] <= 5e-2
    # the rules are the ones the shipped specs state, written into the policy's mission
    from lifedet import mission as M

    mission = M.loads(policy.mission_toml, source="<policy>")
    d = mission_rules(open_specs(), mission)
    assert mission.rules.as_dict() == d.table and not M.loads(base.mission_toml, source="<b>").rules
    report = json.loads((out / "verdicts.json").read_text())
    ids = {v["id"] for v in report["verdicts"]}
    assert {"feasible-actions", "declares-eventually"} <= ids
    cases = ET.parse(out / "junit.xml").getroot().iter("testcase")
    assert {c.get("name").split(" ")[0] for c in cases} == ids
    assert json.loads((out / "simulation.json").read_text())["policy"]["episodes"] == 10_000
    # the unconstrained optimum declares at the prior at high volumes: the three findings the
    # rules are there to fix, in the baseline's verdicts
    before = {v["id"]: v["status"] for v in json.loads((out / "unconstrained-verdicts.json").read_text())["verdicts"]}
    assert before["evidence-before-declaration-resets"] == "VIOLATED"
    assert before["confidence-95-resets"] == "VIOLATED"
    # the banner follows from the proofs: PASS exactly when no critical or major is violated
    blocking = [v["id"] for v in report["verdicts"] if v["status"] == "VIOLATED"
                and v["severity"] in ("critical", "major")]
    word = "PASS" if not blocking and all(v["status"] == "PROVED" for v in report["verdicts"]
                                          if v["severity"] in ("critical", "major")) else "FAIL"
    assert word in lines[-1] and f"(CI would exit {0 if word == 'PASS' else 1})" in lines[-1]
    page = (tmp_path / "reports" / "demo.html").read_text()
    assert 'id="banner"' in page and 'id="rules-cost"' in page and "unconstrained.npz" in page


def test_ctrl_c_during_the_demo_solve_exits_130_and_keeps_the_policy(tmp_path, monkeypatch, capsys):
    """The solver sees a stop request at once (as after Ctrl-C): the demo keeps the policy so
    far (the first solve's: the unconstrained baseline), marked interrupted, verifies nothing
    and exits 130 — never 0 with a report."""
    import contextlib

    import lifedet.solvers.ruled as ruled
    import lifedet.solvers.sarsop as sarsop
    from lifedet.solvers.interrupt import StopFlag

    @contextlib.contextmanager
    def requested():
        flag = StopFlag()
        flag.requested = True
        yield flag

    monkeypatch.setattr(sarsop, "stop_on_sigint", requested)
    monkeypatch.setattr(ruled, "stop_on_sigint", requested)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and str(out / "unconstrained.npz") in err
    assert AlphaVectorPolicy.load(out / "unconstrained.npz").solver["stop_reason"] == "interrupted"
    assert not (out / "policy.npz").exists()
    assert not (tmp_path / "demo.html").exists() and not (out / "verdicts.json").exists()
