"""`lifedet model` end to end, as separate processes. All processes are started together in one
module fixture (each pays the 2–3 s pgmpy import; two cores run them side by side)."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

MU3 = [0.036311, 0.110302, 0.214839, 0.268301, 0.214839, 0.110302, 0.036311, 0.007664, 0.001037,
       0.000090, 0.000005]
HEX64 = re.compile(r"[0-9a-f]{64}")


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("cli-model")
    jobs = {
        "json_png": ["model", "--json", "--plot-cpds", str(d / "cpds.png")],
        "json_svg": ["model", "--json", "--plot-cpds", str(d / "a.svg")],
        "text_svg": ["model", "--plot-cpds", str(d / "b.svg")],
        "pdf": ["model", "--plot-cpds", str(d / "cpds.pdf")],
        "tiger": ["model", "--mission", "tiger", "--json"],
        "bad_option": ["model", "--no-such-option"],
    }
    procs = {k: subprocess.Popen([sys.executable, "-m", "lifedet.cli", *argv], cwd=d,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for k, argv in jobs.items()}
    out = {"dir": d}
    for k, p in procs.items():
        stdout, stderr = p.communicate(timeout=300)
        out[k] = {"rc": p.returncode, "stdout": stdout, "stderr": stderr}
    return out


def _json(run: dict) -> dict:
    assert run["rc"] == 0, run["stderr"]
    assert "Traceback" not in run["stderr"]
    return json.loads(run["stdout"])  # the whole of stdout is one JSON object


def test_json_default_mission(runs):
    s = _json(runs["json_svg"])
    assert s["mission"] == "orbilander" and s["kind"] == "bayesnet"
    assert s["n_volumes"] == 101 and s["n_actions"] == 9 and s["n_hidden"] == 2
    assert [i["outcomes"] for i in s["instruments"]] == [5750, 230, 230, 25, 4, 2]
    assert [i["name"] for i in s["instruments"]] == ["HRMS", "SMS", "uCE-LIF", "ESA",
                                                     "Microscope", "Nanopore"]
    assert [a["name"] for a in s["actions"]][6:] == ["accumulate", "declare-abiotic",
                                                     "declare-biotic"]
    assert [i["use"] for i in s["instruments"]] == [1, 6, 1, 3, 1, 89]
    assert s["instruments"][1]["support"] == {"abiotic": 176, "biotic": 220, "union": 228}
    assert s["instruments"][3]["support"] == {"abiotic": 25, "biotic": 20, "union": 25}
    assert s["instruments"][5]["informative_volumes"] == 12  # informative whenever feasible
    assert s["capacity"] == 100 and s["prior"] == [0.9, 0.1] and s["discount"] == 0.9
    assert [n["name"] for n in s["nodes"]] == ["sL", "o1", "o2", "o3", "o4", "o5", "o6", "o7",
                                               "o8", "o9", "o10"]
    assert s["reward"]["lambda"] == 0.72 and s["reward"]["tau"] == 0.0
    acc = s["accumulation"]
    assert acc["mean_units"] == pytest.approx(3.0) and acc["sd_units"] == pytest.approx(1.5)
    inc = acc["increment_probabilities_from_empty"]
    assert len(inc) == len(MU3)
    assert all(abs(a - b) <= 1e-6 for a, b in zip(inc, MU3))
    assert acc["expected_increment_from_empty"] == pytest.approx(3.0364, abs=5e-5)


def test_fingerprint_identical_across_processes(runs, default_model):
    a, b = _json(runs["json_svg"])["fingerprint"], _json(runs["json_png"])["fingerprint"]
    assert HEX64.fullmatch(a) and a == b
    assert a == default_model.fingerprint  # and the same as this test process's build


def test_text_output(runs):
    r = runs["text_svg"]
    assert r["rc"] == 0, r["stderr"]
    out = r["stdout"]
    fp = _json(runs["json_svg"])["fingerprint"]
    assert f"fingerprint  {fp}" in out
    for name, n in [("HRMS", 5750), ("SMS", 230), ("uCE-LIF", 230), ("ESA", 25),
                    ("Microscope", 4), ("Nanopore", 2)]:
        row = [ln for ln in out.splitlines() if re.match(rf"\s+\d+\s+{re.escape(name)}\s", ln)]
        assert len(row) == 1, name
        assert f"{n:>5} outcomes" in row[0]
    assert "support 176 / 220 (union 228)" in out
    assert "101 volume levels" in out and "9 actions" in out
    assert "accumulation truncated_normal" in out
    assert "wrote" in r["stderr"] and "Traceback" not in r["stderr"]


def test_plot_files(runs):
    d: Path = runs["dir"]
    png = (d / "cpds.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000
    a, b = (d / "a.svg").read_bytes(), (d / "b.svg").read_bytes()
    assert b"<svg" in a and len(a) > 10_000
    assert a == b  # byte-identical across two runs


def test_plot_unsupported_format(runs):
    r = runs["pdf"]
    assert r["rc"] == 2 and r["stdout"] == ""
    err = r["stderr"]
    assert err.startswith("lifedet: error: ") and err.count("\n") == 1
    assert "cpds.pdf" in err and ".svg" in err and ".png" in err
    assert "Traceback" not in err
    assert not (runs["dir"] / "cpds.pdf").exists()


def test_tiger(runs):
    s = _json(runs["tiger"])
    assert s["kind"] == "tabular" and s["n_volumes"] == 1 and s["n_actions"] == 3
    assert [i["outcomes"] for i in s["instruments"]] == [2]
    assert [a["name"] for a in s["actions"]] == ["listen", "open-left", "open-right"]
    assert HEX64.fullmatch(s["fingerprint"])
    assert s["declaration"] == "reset"


def test_bad_option_exits_2(runs):
    r = runs["bad_option"]
    assert r["rc"] == 2 and "--no-such-option" in r["stderr"]
    assert "Traceback" not in r["stderr"]
