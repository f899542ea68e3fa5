"""`lifedet demo`: the README's main job, end to end on the default mission."""
from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from lifedet.cli import main
from lifedet.policy import AlphaVectorPolicy


@pytest.mark.slow
def test_demo_solves_verifies_and_reports(tmp_path, capsys):
    out = tmp_path / "reports" / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    lines = text.strip().split("\n")
    assert len(lines) == 5 and lines[-1].startswith("report") and str(out) + ".html" in lines[-1]
    assert "FAIL" in lines[-1] and "seeded defects caught" in lines[3]
    page = (tmp_path / "reports" / "demo.html").read_text()
    assert 'id="banner"' in page and "FAIL" in page and 'id="property-table"' in page
    policy = AlphaVectorPolicy.load(out / "policy.npz")
    assert policy.solver["root_gap"] <= 1e-6
    report = json.loads((out / "verdicts.json").read_text())
    ids = {v["id"] for v in report["verdicts"]}
    assert {"feasible-actions", "declares-eventually"} <= ids
    cases = ET.parse(out / "junit.xml").getroot().iter("testcase")
    assert {c.get("name").split(" ")[0] for c in cases} == ids
    assert json.loads((out / "simulation.json").read_text())["policy"]["episodes"] == 10_000
    # the default λ = 0.72 policy declares at the prior at high volumes: a real finding that
    # `--gate` turns into the verifier's exit code (the report's, printed as what CI would see:
    # `--gate` returns exactly that code, so a second demo is not needed to see it)
    statuses = {v["id"]: v["status"] for v in report["verdicts"]}
    assert statuses["evidence-before-declaration-resets"] == "VIOLATED"
    assert "(CI would exit 1)" in lines[-1]


def test_ctrl_c_during_the_demo_solve_exits_130_and_keeps_the_policy(tmp_path, monkeypatch, capsys):
    """The solver sees a stop request at once (as after Ctrl-C): the demo keeps the policy so
    far, marked interrupted, verifies nothing and exits 130 — never 0 with a report."""
    import contextlib

    import lifedet.solvers.sarsop as sarsop
    from lifedet.solvers.interrupt import StopFlag

    @contextlib.contextmanager
    def requested():
        flag = StopFlag()
        flag.requested = True
        yield flag

    monkeypatch.setattr(sarsop, "stop_on_sigint", requested)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert AlphaVectorPolicy.load(out / "policy.npz").solver["stop_reason"] == "interrupted"
    assert not (tmp_path / "demo.html").exists() and not (out / "verdicts.json").exists()
