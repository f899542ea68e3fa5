"""`lifedet solve` and `lifedet inspect` from the command line."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lifedet import mission as M
from lifedet.cli import main
from lifedet.model import build_model
from lifedet.policy import AlphaVectorPolicy


def test_solve_writes_a_self_contained_policy(tmp_path, capsys):
    out = tmp_path / "p.npz"
    assert main(["solve", "--lambda", "0.935", "--accumulation-rate", "0.1", "--precision", "1e-4",
                 "-o", str(out), "--json", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["lambda"] == 0.935 and summary["root_gap"] <= 1e-4
    assert len(summary["root_lower"]) == 101 and summary["alpha_count"] > 0
    policy = AlphaVectorPolicy.load(out)
    # the effective mission is embedded: the model rebuilds from the file alone
    mission = M.loads(policy.mission_toml)
    assert mission.reward.lam == 0.935 and mission.accumulation.rate == 0.1
    assert "# paper: the Pareto-frontier policy" in policy.mission_toml  # comments kept
    assert build_model(mission).fingerprint == policy.model_fingerprint == summary["model_fingerprint"]
    assert policy.solver["root_gap"] == summary["root_gap"]
    assert np.allclose(policy.solver["root_lower"], summary["root_lower"])


@pytest.mark.parametrize("argv, needle", [
    (["solve", "--precision", "0", "-o", "x.npz"], "--precision"),
    (["solve", "--timeout", "-1", "-o", "x.npz"], "--timeout"),
    (["solve", "--lambda", "1.5", "-o", "x.npz"], "--lambda"),
    (["solve", "--accumulation-rate", "0", "-o", "x.npz"], "--accumulation-rate"),
    (["solve", "-o", "x.txt"], ".npz"),
    (["solve", "--mission", "no-such-file.toml", "-o", "x.npz"], "no-such-file.toml"),
    (["solve", "--mission", "tiger", "--lambda", "0.5", "-o", "x.npz"], "bayesnet"),
    (["inspect", "missing.npz"], "missing.npz"),
])
def test_bad_input_exits_2_with_a_message(tmp_path, monkeypatch, capsys, argv, needle):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert not (tmp_path / "x.npz").exists()


def test_progress_table_goes_to_stderr_only(tmp_path, capsys):
    assert main(["solve", "--mission", "tiger", "--precision", "1e-3", "-o", str(tmp_path / "t.npz")]) == 0
    cap = capsys.readouterr()
    assert "root gap" in cap.err and "trials" in cap.err
    assert "root gap" in cap.out  # the one-line summary
    assert "time(s)" not in cap.out


def test_inspect_shows_regions(tmp_path, capsys, solved_072):
    path = tmp_path / "p.npz"
    solved_072[3].save(path)
    assert main(["inspect", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    regs = data["regions"]["50"]
    assert regs[0]["from"] == 0.0 and regs[-1]["to"] == 1.0
    assert {r["action"] for r in regs} <= set(solved_072[1].action_names)
    assert main(["inspect", str(path), "--volume", "500"]) == 2


@pytest.mark.slow
def test_ctrl_c_stops_cleanly_and_writes_the_best_policy(tmp_path):
    out = tmp_path / "p.npz"
    proc = subprocess.Popen([sys.executable, "-m", "lifedet.cli", "solve", "--lambda", "0.935",
                             "--precision", "1e-13", "--timeout", "120", "-o", str(out)],
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    # wait until the solver is running (its table header is on stderr), then interrupt
    deadline = time.time() + 60
    line = ""
    while time.time() < deadline and "-----" not in line:
        line = proc.stderr.readline()
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    out_s, err_s = proc.communicate(timeout=60)
    assert proc.returncode == 130, err_s  # Ctrl-C is never a success, even with a policy written
    policy = AlphaVectorPolicy.load(out)
    assert policy.solver["stop_reason"] == "interrupted"
    assert "interrupted" in out_s and "wrote the best policy so far" in err_s
    lo, up = np.array(policy.solver["root_lower"]), np.array(policy.solver["root_upper"])
    assert np.all(lo <= up)


@pytest.fixture(scope="module")
def interrupted_policy(tmp_path_factory):
    """A Tiger policy whose solve got SIGINT after its first trial (in process: the progress
    table raises the signal, the solver's handler turns it into a stop between trials)."""
    import lifedet.progress as progress

    class Interrupting(progress.SolveTable):
        sent = False

        def __call__(self, r):
            if not self.sent:  # one Ctrl-C (a second one aborts at once, as it should)
                self.sent = True
                signal.raise_signal(signal.SIGINT)

    out = tmp_path_factory.mktemp("interrupted") / "t.npz"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(progress, "SolveTable", Interrupting)
        code = main(["solve", "--mission", "tiger", "--precision", "1e-12", "-o", str(out)])
    return code, out


def test_ctrl_c_exits_130_and_marks_the_policy_interrupted(interrupted_policy, capsys):
    code, out = interrupted_policy
    assert code == 130
    policy = AlphaVectorPolicy.load(out)
    assert policy.solver["stop_reason"] == "interrupted" and policy.solver["root_gap"] > 1e-12
    assert main(["inspect", str(out)]) == 0
    assert "INTERRUPTED  the solve was interrupted (Ctrl-C)" in capsys.readouterr().out
    assert main(["inspect", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["interrupted"] is True


def test_verify_and_report_show_an_interrupted_policy(interrupted_policy, tmp_path, capsys):
    _, out = interrupted_policy
    spec = tmp_path / "s.toml"
    spec.write_text('[[property]]\nid = "f"\nkind = "feasible_actions"\nscope = "reachable"\n'
                    'severity = "critical"\n')
    js, ju, page = tmp_path / "v.json", tmp_path / "v.xml", tmp_path / "r.html"
    assert main(["verify", str(out), str(spec), "--json-out", str(js), "--junit", str(ju)]) == 0
    assert "note: the solve was interrupted (Ctrl-C) before it converged" in capsys.readouterr().out
    assert json.loads(js.read_text())["solver"]["stop_reason"] == "interrupted"
    assert 'name="stop_reason" value="interrupted"' in ju.read_text()
    assert main(["report", str(out), str(spec), "-o", str(page)]) == 0
    assert 'id="interrupted"' in page.read_text()


def test_a_finished_solve_is_not_marked_interrupted(tmp_path, capsys):
    out = tmp_path / "t.npz"
    assert main(["solve", "--mission", "tiger", "--precision", "1e-3", "-o", str(out), "--quiet"]) == 0
    assert AlphaVectorPolicy.load(out).solver["stop_reason"] == "precision"
    capsys.readouterr()
    assert main(["inspect", str(out)]) == 0
    assert "INTERRUPTED" not in capsys.readouterr().out
