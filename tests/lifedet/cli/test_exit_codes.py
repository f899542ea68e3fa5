"""Exit codes as one enum: a crash is never a verdict (3, not 1), unusable input is 2, and
`--debug` / LIFEDET_DEBUG=1 show the traceback of an internal error."""
from __future__ import annotations

import pytest

from lifedet.cli import main
from lifedet.errors import ExitCode

THREE_CLASS = """
format_version = 1
kind = "tabular"
name = "three"
discount = 0.9
hidden_states = ["a", "b", "c"]
prior = [0.2, 0.3, 0.5]

[[actions]]
name = "look"
kind = "observe"
outcomes = ["x", "y"]
likelihood = [[0.5, 0.5], [0.2, 0.8], [0.9, 0.1]]
reward = [-1.0, -1.0, -1.0]

[[actions]]
name = "say-a"
kind = "declare"
declares = "a"
reward = [10.0, -100.0, -100.0]
"""


def test_values_are_the_documented_ones():
    assert [int(c) for c in ExitCode] == [0, 1, 2, 3, 130]


def test_a_valid_three_class_mission_the_solver_cannot_handle_is_input(tmp_path, capsys):
    m = tmp_path / "three.toml"
    m.write_text(THREE_CLASS)
    assert main(["solve", "--mission", str(m), "-o", str(tmp_path / "p.npz"), "--quiet"]) == ExitCode.INPUT
    err = capsys.readouterr().err
    assert "two hidden classes" in err and "Traceback" not in err


def _boom(args):
    raise RuntimeError("boom")


@pytest.fixture
def crashing_model(monkeypatch):
    import lifedet.cli.model as cm

    monkeypatch.setattr(cm, "run", _boom)


def test_an_unexpected_exception_is_an_internal_error(crashing_model, capsys, monkeypatch):
    monkeypatch.delenv("LIFEDET_DEBUG", raising=False)
    assert main(["model"]) == ExitCode.INTERNAL
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error: RuntimeError: boom" in err and "please report" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("how", ["flag-before", "flag-after", "env"])
def test_debug_shows_the_traceback(crashing_model, capsys, monkeypatch, how):
    monkeypatch.delenv("LIFEDET_DEBUG", raising=False)
    argv = {"flag-before": ["--debug", "model"], "flag-after": ["model", "--debug"], "env": ["model"]}[how]
    if how == "env":
        monkeypatch.setenv("LIFEDET_DEBUG", "1")
    assert main(argv) == ExitCode.INTERNAL
    err = capsys.readouterr().err
    assert "Traceback" in err and "RuntimeError: boom" in err


def test_bad_flags_exit_2_naming_the_flag(capsys):
    for argv, flag in ((["simulate", "--conops", "--episodes", "0"], "--episodes"),
                       (["simulate", "--conops", "--t-biotic", "1.5"], "--t-biotic"),
                       (["solve", "-o", "x.txt"], "--output"),
                       (["solve", "-o", "x.npz", "--lambda", "2"], "--lambda"),
                       (["solve", "-o", "x.npz", "--solver", "appl"], "--solver")):
        assert main(argv) == ExitCode.INPUT
        assert flag in capsys.readouterr().err


def test_help_lists_the_exit_codes(capsys):
    assert main(["--help"]) == ExitCode.OK
    out = capsys.readouterr().out
    assert "exit codes:" in out and "internal error" in out and "130" in out
