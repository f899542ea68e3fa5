"""The validation report: banner and rows for passing, failing, inconclusive and tool-failed
runs; everything from input files escaped; reproducible apart from one line; the commands; and
a real browser that renders it, finds the banner and prints a PDF."""
from __future__ import annotations

import dataclasses
import datetime as dt
import hashlib
import shutil
import subprocess
from pathlib import Path

import pytest

from lifedet.cli import main
from lifedet.policy import open_policy
from verify import html as H
from verify.report import Report, Row
from verify.run import report_policy, verify_policy
from verify.selfcheck import Case, SelfCheck
from verify.specs import load_specs, open_specs
from verify.verdict import Status, Verdict

EVIL = '<script>alert(1)</script> "><img src=x onerror=alert(2)>'
SPECS = """
[[property]]
id = "feasible-everywhere"
kind = "feasible_actions"
scope = "all"
severity = "critical"
description = "no infeasible instrument at any belief"

[[property]]
id = "confidence-resets"
kind = "declaration_confidence"
scope = "resets"
severity = "major"
min_posterior = { biotic = 0.95, abiotic = 0.95 }
description = "the confidence thresholds from every sample start"

[[property]]
id = "confidence-budget"
kind = "declaration_confidence"
scope = "reachable"
severity = "major"
min_posterior = { biotic = 0.95, abiotic = 0.95 }
max_probability = 1e-6
description = "at most one campaign in a million declares below 95 %"
"""


@pytest.fixture(scope="module")
def setup(tmp_path_factory, solved_072):
    d = tmp_path_factory.mktemp("report")
    mission, model, _, policy = solved_072
    policy.save(d / "p072.npz")
    (d / "specs.toml").write_text(SPECS)
    (d / "pass.toml").write_text(SPECS.split("[[property]]\nid = \"confidence-resets\"")[0])
    return d


@pytest.fixture(scope="module")
def failing(setup):
    inp, html = report_policy(open_policy(setup / "p072.npz"), open_specs(setup / "specs.toml"), command="lifedet report p072.npz specs.toml")
    return inp, html


def test_failing_policy_banner_rows_and_trace(failing):
    inp, html = failing
    assert H.banner(inp)["word"] == "FAIL" and H.exit_code(inp) == 1
    assert '<div class="banner fail"' in html
    for pid in ("feasible-everywhere", "confidence-resets", "confidence-budget"):
        assert f"<b>{pid}</b>" in html
    assert 'id="fail-confidence-resets"' in html and "declare-abiotic" in html
    assert "without any measurement" in html  # explained in words: blind declaration at the prior
    assert "≤ 1e-06" in html and "Every defect was caught" in html
    assert html.count("<svg") >= 4  # action map, alpha vectors, network, likelihoods, trace map


def test_passing_policy_banner(setup):
    inp, html = report_policy(open_policy(setup / "p072.npz"), open_specs(setup / "pass.toml"), selfcheck=False)
    assert H.banner(inp)["word"] == "PASS" and H.exit_code(inp) == 0
    assert '<div class="banner pass"' in html and "No property is violated." in html
    assert "The tool self-check was not run" in html


def test_inconclusive_and_tool_failure_banners(failing):
    inp, _ = failing
    rows = tuple(Row(r.prop, Verdict(Status.INCONCLUSIVE, "budget spent", lower=0.0, upper=1.0), 0.1)
                 for r in inp.report.rows)
    inc = dataclasses.replace(inp, report=Report(rows, inp.report.meta))
    assert H.banner(inc)["word"] == "INCONCLUSIVE" and H.exit_code(inc) == 0
    assert '<div class="banner inconclusive"' in H.render(inc)
    strict = dataclasses.replace(inc, report=Report(rows, inp.report.meta, strict=True))
    assert H.exit_code(strict) == 1
    missed = SelfCheck((Case("threshold island", "VIOLATED", "PROVED", False, 0.1),))
    tool = dataclasses.replace(inp, selfcheck=missed)
    page = H.render(tool)
    assert H.banner(tool)["word"] == "TOOL CHECK FAILED" and H.exit_code(tool) == 3
    assert '<div class="banner tool"' in page and "A defect was missed" in page


def test_everything_from_input_files_is_escaped(setup, default_mission, tmp_path):
    import json

    from lifedet import solvers
    from lifedet.mission import loads
    from lifedet.model import build_model

    text = default_mission.text.replace('meaning = "polyelectrolyte presence"', f"meaning = {json.dumps(EVIL)}")
    text = text.replace('description = "Enceladus', 'description = "' + EVIL.replace('"', "'") + ' Enceladus')
    assert text != default_mission.text
    mission = loads(text, source="evil.toml")
    model = build_model(mission)
    sol = solvers.run(model, "sarsop", precision=1e-3)
    sol.to_policy(model, mission).save(tmp_path / "evil.npz")
    (tmp_path / "specs.toml").write_text(SPECS.replace('"no infeasible instrument at any belief"', json.dumps(EVIL)))
    _, html = report_policy(open_policy(tmp_path / "evil.npz"), open_specs(tmp_path / "specs.toml"), selfcheck=False)
    assert "<script" not in html and "<img" not in html and "onerror=alert(2)>" not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html


def test_reproducible_apart_from_the_run_line(failing, setup):
    inp, html = failing
    again = H.render(inp, now=dt.datetime(2030, 1, 1, tzinfo=dt.UTC))
    assert again != html
    a, b = html.split("\n"), again.split("\n")
    assert len(a) == len(b) and sum(x != y for x, y in zip(a, b)) == 1
    assert H.strip_run_line(html) == H.strip_run_line(again)
    # a fresh run from the same files (verification included) gives the same page
    _, third = report_policy(open_policy(setup / "p072.npz"), open_specs(setup / "specs.toml"), command="lifedet report p072.npz specs.toml")
    assert H.strip_run_line(third) == H.strip_run_line(html)


def test_baseline_comparison(setup, solved_0935, tmp_path):
    _, _, _, policy = solved_0935
    policy.save(tmp_path / "p0935.npz")
    inp, html = report_policy(open_policy(tmp_path / "p0935.npz"), open_specs(setup / "specs.toml"), baseline=open_policy(setup / "p072.npz"),
                              selfcheck=False)
    b = H.baseline_section(inp, __import__("lifedet.figures", fromlist=["x"]))
    assert any(k["key"] == "reward.lambda" for k in b["mission_keys"])
    assert not b["same_model"] and b["diff"].startswith("<svg")
    assert 'id="baseline"' in html and "reward.lambda" in html


def test_commands_write_the_report(setup, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = main(["report", str(setup / "p072.npz"), str(setup / "pass.toml"), "--no-selfcheck"])
    assert code == 0 and (tmp_path / "reports" / "p072.html").exists()  # the folder is created
    out = tmp_path / "v.html"
    code = main(["verify", str(setup / "p072.npz"), str(setup / "specs.toml"), "--html", str(out)])
    assert code == 1 and 'class="banner fail"' in out.read_text()
    assert main(["report", str(tmp_path / "missing.npz")]) == 2
    assert main(["report", str(setup / "p072.npz"), "--simulate", "--simulation", "x.json"]) == 2
    capsys.readouterr()


# -- a real browser ---------------------------------------------------------------------------

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--disable-quic"]


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (Debian package `chromium`; "
                                             ".ci/run installs it)")
def test_chromium_renders_the_page_and_prints_a_pdf(failing, tmp_path):
    _, html = failing
    page = tmp_path / "report.html"
    page.write_text(html)
    url = page.as_uri()

    def run(*args):
        return subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", *args, url],
                              capture_output=True, text=True, timeout=120)

    dom = run("--dump-dom").stdout
    assert 'id="banner"' in dom and 'id="property-table"' in dom and "FAIL" in dom
    shot = tmp_path / "shot.png"
    run(f"--screenshot={shot}", "--window-size=1100,1400")
    from PIL import Image  # matplotlib depends on pillow

    img = Image.open(shot).convert("L")
    lo, hi = img.getextrema()
    assert hi - lo > 100  # not blank: a dark banner and text on white
    pdf = tmp_path / "report.pdf"
    run(f"--print-to-pdf={pdf}", "--no-pdf-header-footer")
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF") and data.count(b"/Type /Page") >= 1


def test_spec_files_listed_in_provenance(failing, setup):
    inp, html = failing
    assert [p.name for p in inp.spec_files] == ["specs.toml"]
    assert hashlib.sha256((setup / "specs.toml").read_bytes()).hexdigest() in html
    assert hashlib.sha256((setup / "p072.npz").read_bytes()).hexdigest() in html  # the file's own bytes
    assert len(load_specs(setup / "specs.toml")) == 3
    assert verify_policy  # the library entry point the report builds on
    assert Path(inp.policy_path).name in html


def test_a_baseline_of_another_mission_is_blamed_on_the_baseline(setup, tiger_model, tiger_mission, tmp_path, capsys):
    """The specs fit the policy but not a Tiger baseline: the error names --baseline (and both
    missions), not the spec file as if it were broken."""
    from lifedet import solvers

    sol = solvers.run(tiger_model, "sarsop", precision=1e-3)
    sol.to_policy(tiger_model, tiger_mission).save(tmp_path / "tiger.npz")
    (tmp_path / "conf.toml").write_text('[[property]]\nid = "c"\nkind = "declaration_confidence"\n'
                                        'min_posterior = { biotic = 0.95 }\n')
    code = main(["report", str(setup / "p072.npz"), str(tmp_path / "conf.toml"), "--no-selfcheck",
                 "--baseline", str(tmp_path / "tiger.npz"), "-o", str(tmp_path / "r.html")])
    err = capsys.readouterr().err
    assert code == 2 and not (tmp_path / "r.html").exists()
    assert err.startswith(f"lifedet: error: --baseline {tmp_path / 'tiger.npz'}: "), err
    assert "unknown hidden class" in err and "mission 'tiger'" in err and "'orbilander'" in err, err
