"""Tool confidence where it applies (issue 18, item 5): the seeded cases are built for the model
in hand — a valid Tiger or `solve --pomdp` policy's report is PASS or FAIL by its own verdicts,
never TOOL CHECK FAILED — a case the model cannot carry is "not applicable" with its reason, and
on the default mission every seeded defect is still caught. A case that applies and is missed
still fails the check."""
from __future__ import annotations

from pathlib import Path

import pytest

from lifedet import mission as M
from lifedet import solvers
from lifedet.cli import main
from lifedet.model import build_model
from lifedet.policy import in_memory, open_policy, rebuild_model
from verify import properties as P
from verify import selfcheck as SC
from verify.verdict import Status, Verdict

DATA = Path(__file__).resolve().parents[1] / "data"
TIGER_SPECS = """
[[property]]
id = "feasible"
kind = "feasible_actions"
scope = "reachable"
severity = "critical"

[[property]]
id = "declares"
kind = "declares_eventually"
scope = "reachable"
severity = "critical"
"""
# Tiger's optimal policy opens a door after two agreeing listens, at P = 0.97: below 0.99
STRICT_CONFIDENCE = """
[[property]]
id = "confidence-99"
kind = "declaration_confidence"
scope = "reachable"
severity = "major"
min_posterior = { tiger-left = 0.99, tiger-right = 0.99 }
"""


@pytest.fixture(scope="module")
def tiger(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiger")
    mission = M.load("tiger")
    model = build_model(mission)
    sol = solvers.run(model, "sarsop", precision=1e-4, timeout=60)
    sol.to_policy(model, mission).save(d / "tiger.npz")
    (d / "pass.toml").write_text(TIGER_SPECS)
    (d / "fail.toml").write_text(TIGER_SPECS + STRICT_CONFIDENCE)
    return d


def _selfcheck(path: Path) -> SC.SelfCheck:
    from lifedet.policy import AlphaVectorPolicy

    policy = AlphaVectorPolicy.load(path)
    mission, model = rebuild_model(policy, str(path), None, allow_mismatch=True)
    return SC.run(open_policy(path))


def test_tiger_cases_are_built_or_not_applicable_with_a_reason(tiger):
    sc = _selfcheck(tiger / "tiger.npz")
    by = {c.name: c for c in sc.cases}
    assert sc.passed and len(sc.cases) == 6
    na = [c for c in sc.cases if not c.applicable]
    assert [c.name for c in na] == ["infeasible instrument at the start"]  # Tiger consumes nothing
    assert na[0].observed.startswith("not applicable: every instrument can run with an empty chamber")
    assert by["livelock (listen forever)"].caught
    assert by["tiger-right declaration at the prior"].caught and by["threshold island"].caught
    assert by["corrupted policy file"].caught
    # by hand: listen, then open a door; every class-1 declaration is at 0.85 < 0.95 and comes
    # in a 2-step cycle with probability 1/2, so within 7 steps with 1 − (1/2)^3 = 7/8
    known = by["known probability (measure, then declare)"]
    assert SC.MEASURE_HORIZON == 7 and known.caught and "∋ 0.875" in known.observed


@pytest.mark.parametrize("specs, word, code", [("pass.toml", "PASS", 0), ("fail.toml", "FAIL", 1)])
def test_a_tiger_report_is_decided_by_its_verdicts(tiger, capsys, specs, word, code):
    page = tiger / f"{word}.html"
    assert main(["report", str(tiger / "tiger.npz"), str(tiger / specs), "-o", str(page)]) == code
    assert capsys.readouterr().err.startswith(f"{word}: ")
    html = page.read_text()
    assert f'<div class="banner {word.lower()}"' in html and "TOOL CHECK FAILED" not in html
    assert "not applicable" in html and "Every defect was caught." in html
    assert main(["verify", str(tiger / "tiger.npz"), str(tiger / specs), "--html", str(page)]) == code


def test_a_solve_pomdp_policy_report_passes(tmp_path, capsys):
    pol = tmp_path / "p.npz"
    assert main(["solve", "--pomdp", str(DATA / "tiger-terminal.pomdp"), "--precision", "1e-3",
                 "--quiet", "-o", str(pol)]) == 0
    (tmp_path / "s.toml").write_text(TIGER_SPECS)
    capsys.readouterr()
    assert main(["report", str(pol), str(tmp_path / "s.toml"), "-o", str(tmp_path / "r.html")]) == 0
    assert capsys.readouterr().err.startswith("PASS: ")
    assert _selfcheck(pol).passed


def test_the_default_mission_still_catches_every_seeded_defect(solved_072):
    mission, model, _, policy = solved_072
    sc = SC.run(in_memory(policy, mission, model, "<test>"))
    assert sc.passed and len(sc.applicable) == len(sc.cases) == 6
    assert [c.name for c in sc.cases] == [
        "infeasible instrument at the start", "livelock at a full chamber", "biotic declaration at the prior",
        "threshold island", "corrupted policy file", "known probability (volume-3 policy)"]
    assert "seeded into a threshold policy" not in {c.name: c for c in sc.cases}["threshold island"].observed


def test_a_policy_without_an_island_site_gets_one_built_for_the_check(default_model, default_mission):
    """A livelock never declares biotic: the island goes into a threshold policy built for the
    check, so the case still applies (it used to be a miss and made the report exit 3)."""
    import numpy as np

    from lifedet.policy import assemble

    X = default_model.n_volumes
    live = assemble(np.zeros((X, 2)), np.full(X, default_model.accumulate), np.arange(X),
                    model=default_model, mission_toml=default_mission.text, solver={"name": "hand"})
    sc = SC.run(in_memory(live, default_mission, default_model, "<test>"))
    island = {c.name: c for c in sc.cases}["threshold island"]
    assert sc.passed and island.applicable and island.caught
    assert "seeded into a threshold policy built for the check" in island.observed


@pytest.mark.parametrize("which", ["tiger", "default"])
def test_a_case_that_applies_and_is_missed_still_fails(which, tiger, solved_072, monkeypatch):
    k = P.KINDS["threshold_structure"]
    blind = P.Kind(k.name, k.params, k.scopes, lambda s, p, sib=None: Verdict(Status.PROVED, "blind"), k.doc)
    monkeypatch.setitem(P.KINDS, "threshold_structure", blind)
    if which == "tiger":
        sc = _selfcheck(tiger / "tiger.npz")
    else:
        mission, model, _, policy = solved_072
        sc = SC.run(in_memory(policy, mission, model, "<test>"))
    island = {c.name: c for c in sc.cases}["threshold island"]
    assert island.applicable and not island.caught and not sc.passed
