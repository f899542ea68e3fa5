"""Unbounded values through every output (issue 18, item 4): a policy that never declares makes
E[steps to a declaration] unbounded above. The verdict is VIOLATED and the command exits 1 with
every output written — terminal ("∞"), --json and --json-out (the string "inf", strict JSON),
--junit ("unbounded"), --html and `lifedet report` (a "∞" cell) — never exit 3 or "inf" text.

The two defects are the self-check's: a livelock (accumulate at every volume: the chamber fills
and stays full) and an instrument infeasible at the empty chamber (the run stops at the start).
"""
from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from lifedet import jsonsafe
from lifedet.cli import main
from lifedet.model import ActionKind
from lifedet.policy import assemble

SPECS = """
[[property]]
id = "mean-steps"
kind = "mean_steps_to_declaration"
scope = "resets"
severity = "major"
max_steps = 50

[[property]]
id = "eventually"
kind = "declares_eventually"
scope = "reachable"
severity = "critical"
"""
INF_WORD = re.compile(r"(?<![\w.])-?inf(?![\w])")  # "inf" as a number, not "infeasible"/"inform"


def _livelock(model, mission):
    X = model.n_volumes
    return assemble(np.zeros((X, 2)), np.full(X, model.accumulate), np.arange(X), model=model,
                    mission_toml=mission.text, solver={"name": "hand"})


def _infeasible_at_start(model, mission):
    names = model.action_names
    inst = np.flatnonzero(model.kind == ActionKind.INSTRUMENT)
    a = int(inst[np.argmax(model.use[inst])])
    assert not model.feasible[a, 0]
    al, ac, vo = [[0.0, 0.0]], [a], [0]
    for x in range(1, model.n_volumes):
        al += [[1.0, 0.0], [0.0, 1.0]]
        ac += [names.index("declare-abiotic"), names.index("declare-biotic")]
        vo += [x, x]
    return assemble(np.array(al), np.array(ac), np.array(vo), model=model, mission_toml=mission.text,
                    solver={"name": "hand"})


COUNTER_RULES = """
[rules]
min_outcomes_before_declaration = 2
"""


@pytest.fixture(scope="module", params=["livelock", "infeasible-at-start", "livelock-power", "livelock-counter"])
def defect(request, tmp_path_factory, default_model, default_mission, tiny_power_text, tiny_mission):
    """The policy file and specs of one defect; `livelock-power` on a mission with energy and
    sample age, `livelock-counter` on one whose rules put the outcome counter in the state
    (traces then carry the decoded state through every output)."""
    from lifedet import mission as M
    from lifedet.model import build_model

    d = tmp_path_factory.mktemp(request.param)
    if request.param in ("livelock-power", "livelock-counter"):
        mission = (M.loads(tiny_power_text("brief"), source="<tiny-power>") if request.param == "livelock-power"
                   else M.loads(tiny_mission.text.rstrip() + "\n" + COUNTER_RULES, source="<tiny, k = 2>"))
        _livelock(build_model(mission), mission).save(d / "p.npz")
    else:
        make = _livelock if request.param == "livelock" else _infeasible_at_start
        make(default_model, default_mission).save(d / "p.npz")
    (d / "specs.toml").write_text(SPECS)
    return d


def _strict(text: str):
    """json.loads that refuses NaN/Infinity tokens, as JavaScript and jq do."""
    def bad(token):
        raise ValueError(f"non-standard JSON token {token}")
    return json.loads(text, parse_constant=bad)


def test_every_output_is_written_and_says_unbounded(defect, capsys):
    jo, ju, page = defect / "v.json", defect / "v.xml", defect / "v.html"
    code = main(["verify", str(defect / "p.npz"), str(defect / "specs.toml"), "--json",
                 "--json-out", str(jo), "--junit", str(ju), "--html", str(page)])
    out, err = capsys.readouterr()
    assert code == 1, err  # a violation, not a tool failure (3)
    row = next(line for line in err.splitlines() if line.startswith("VIOLATED") and "mean-steps" in line)
    assert "∞]" in row and not INF_WORD.search(row), row  # the terminal table (on stderr with --json)
    assert "∞ is an unbounded value" in err
    doc = _strict(out)
    assert doc == _strict(jo.read_text()) and doc["exit_code"] == 1
    v = {x["id"]: x for x in doc["verdicts"]}["mean-steps"]
    assert v["status"] == "VIOLATED" and v["bounds"]["upper"] == "inf"
    lower = jsonsafe.number(v["bounds"]["lower"])
    assert 50 < lower < np.inf and jsonsafe.number(v["bounds"]["upper"]) == np.inf
    ev = {x["id"]: x for x in doc["verdicts"]}["eventually"]
    assert ev["status"] == "VIOLATED"
    if defect.name.startswith("livelock-power"):  # the trace decodes volume, energy and age
        assert all(set(st["state"]) == {"volume", "energy", "age"} for st in ev["trace"]["steps"])
    if defect.name.startswith("livelock-counter"):  # ... or volume and the outcome counter
        assert all(set(st["state"]) == {"volume", "outcomes"} for st in ev["trace"]["steps"])
    assert not INF_WORD.search(v["reason"]) and "∞" in v["reason"]

    root = ET.parse(ju).getroot()
    case = next(c for c in root.iter("testcase") if c.get("name").startswith("mean-steps"))
    fail = case.find("failure")
    assert fail is not None and "unbounded (∞)" in fail.text and not INF_WORD.search(fail.text)
    assert root.get("failures") == "2"

    html = page.read_text()
    table = html[html.index('id="property-table"'):html.index("</table>", html.index('id="property-table"'))]
    cell = next(r for r in table.split("<tr>") if "<b>mean-steps</b>" in r)
    assert "∞]" in cell and "∞: unbounded" in cell and not INF_WORD.search(cell)
    if defect.name.startswith("livelock-power"):
        assert "<th>energy</th><th>age</th>" in html
    if defect.name.startswith("livelock-counter"):
        assert "<th>outcomes</th>" in html
    assert '<div class="banner fail"' in html and "report:" in err and "(FAIL)" in err


def test_report_fails_by_its_verdicts_not_by_the_tool(defect, capsys):
    page = defect / "r.html"
    code = main(["report", str(defect / "p.npz"), str(defect / "specs.toml"), "-o", str(page)])
    err = capsys.readouterr().err
    assert code == 1 and err.startswith("FAIL:"), err
    html = page.read_text()
    assert "Every defect was caught" in html and "∞" in html


def test_jsonsafe_refuses_nan_in_a_report(default_model):
    """A NaN is never a result: the verify JSON raises instead of writing it."""
    from verify.report import Report, Row, dumps
    from verify.specs import load_specs
    from verify.verdict import Status, Verdict

    prop = load_specs()[0]
    ok = Report((Row(prop, Verdict(Status.VIOLATED, "x", lower=2.0, upper=float("inf")), 0.1),))
    assert _strict(dumps(ok))["verdicts"][0]["bounds"]["upper"] == "inf"
    bad = Report((Row(prop, Verdict(Status.VIOLATED, "x", lower=float("nan"), upper=1.0), 0.1),))
    with pytest.raises(ValueError, match="NaN"):
        dumps(bad)
