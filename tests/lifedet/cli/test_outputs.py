"""Outputs never replace inputs, and an unusable output exits 2 naming its flag (issue 18, items
3 and 10).

The commands and their path arguments are discovered from the argparse parsers (every path a
command reads or writes is tagged there, `lifedet.cli.common.tag`), so a new command or flag is
covered without editing this file; `test_every_path_argument_is_tagged` fails for a path flag
nobody tagged. Every output is aimed at every input — the same path, a symlink, a hard link, a
file inside an input folder — and must be refused (exit 2, both flags named) with the input
untouched, before any work.
"""
from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

import pytest

from lifedet.cli import build_parser, main
from lifedet.cli import common as C
from lifedet.errors import ExitCode
from lifedet.fileio import OutputFileError, atomic_path, check_output_path, write_text

# commands whose paths their own helpers guard (issue 18: h-study, h-executor, h-inputs); drop
# a name here once its flags are tagged, and this file covers it too
EXEMPT: set[str] = set()
PATHY = re.compile(r"FILE|DIR|POLICY|SPECS|MISSION|\.npz|\.json")
CONTENT = b"an input that must survive\n"


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _paths(sp: argparse.ArgumentParser) -> tuple[list, list]:
    outs = [a for a in sp._actions if getattr(a, "lifedet_path", None) in (C.OUTPUT, C.OUTPUT_DIR)]
    ins = [a for a in sp._actions if getattr(a, "lifedet_path", None) in (C.INPUT, C.MISSION_INPUT)]
    return outs, ins


def _cases() -> list:
    cases = []
    for name, sp in sorted(_subparsers().items()):
        if name in EXEMPT:
            continue
        outs, ins = _paths(sp)
        for o in outs:
            for i in ins:
                cases.append(pytest.param(name, o.dest, i.dest, id=f"{name}:{C.label(o)}->{C.label(i)}"))
    return cases


CASES = _cases()


def _action(name: str, dest: str) -> argparse.Action:
    return next(a for a in _subparsers()[name]._actions if a.dest == dest)


def _argv(name: str, values: dict[str, str], tmp: Path) -> list[str]:
    """A command line giving `values` (dest -> path) and a placeholder file for every other
    required positional; option order as argparse wants it."""
    sp = _subparsers()[name]
    pos, opts = [], []
    for a in sp._actions:
        if isinstance(a, argparse._HelpAction) or a.dest in ("debug", "no_cache"):
            continue
        v = values.get(a.dest)
        if not a.option_strings:
            if v is None and a.choices:  # a sub-command's choice (`study robustness`)
                v = sorted(a.choices)[0]
            elif v is None and a.nargs != "?":
                v = str(tmp / f"placeholder-{a.dest}.npz")
                Path(v).write_bytes(b"placeholder")
            if v is not None:
                pos.append(v)
        elif v is not None:
            opts += [a.option_strings[-1], v]
    return [name, *pos, *opts]


def _derived_file(name: str, dest: str, folder: str) -> str:
    """A file a command writes inside its output folder (`derived_paths` of its module)."""
    from lifedet.cli import commands

    mod = next(m for m in commands() if m.NAME == name)
    args = build_parser().parse_args(_argv(name, {dest: folder}, Path(folder).parent))
    outs, _ = mod.derived_paths(args)
    return sorted(p for p in outs.values() if os.path.dirname(os.path.abspath(p)) == os.path.abspath(folder))[0]


def test_discovery_finds_the_commands_that_write(capsys):
    names = {c.values[0] for c in CASES}
    assert {"report", "verify", "solve", "export", "demo", "model"} <= names
    flags = {(c.values[0], c.values[1]) for c in CASES}
    assert {("verify", "json_out"), ("verify", "junit"), ("verify", "html"), ("report", "output"),
            ("solve", "output"), ("demo", "out"), ("export", "output"), ("model", "plot_cpds")} <= flags


def test_every_path_argument_is_tagged():
    """A path flag of a guarded command that is neither an input nor an output would escape the
    checks: every argument whose metavar names a file or folder must be tagged."""
    untagged = [f"{name} {C.label(a)}" for name, sp in _subparsers().items() if name not in EXEMPT
                for a in sp._actions
                if a.metavar and PATHY.search(str(a.metavar)) and getattr(a, "lifedet_path", None) is None]
    assert untagged == []


@pytest.mark.parametrize("how", ["same", "symlink", "hardlink", "in-folder"])
@pytest.mark.parametrize("name, out_dest, in_dest", CASES)
def test_an_output_aimed_at_an_input_is_refused(tmp_path, monkeypatch, capsys, name, out_dest, in_dest, how):
    monkeypatch.chdir(tmp_path)
    o, i = _action(name, out_dest), _action(name, in_dest)
    folder_out = o.lifedet_path == C.OUTPUT_DIR
    outdir = tmp_path / "outdir"
    target = Path(_derived_file(name, out_dest, str(outdir))) if folder_out else tmp_path / "shared.npz"
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(CONTENT)
    inp, out = str(target), str(outdir) if folder_out else str(target)
    if how == "symlink":  # the output is written through a symlink to the input
        link = tmp_path / "link.npz"
        link.symlink_to(target)
        out = str(link) if not folder_out else out
        inp = str(target) if not folder_out else str(link)
    elif how == "hardlink":
        hard = tmp_path / "hard.npz"
        os.link(target, hard)
        inp = str(hard)
    elif how == "in-folder":  # the input is the folder holding the file (a spec folder, a study)
        inp = str(target.parent)
    if i.type is C.npz_path and not inp.endswith(".npz"):
        pytest.skip(f"{C.label(i)} must end in .npz, and {name} writes {target.name}: the case cannot arise")
    before = target.stat().st_mtime_ns
    code = main(_argv(name, {in_dest: inp, out_dest: out}, tmp_path))
    err = capsys.readouterr().err
    assert code == ExitCode.INPUT, err
    assert "same file" in err and C.label(o) in err and C.label(i) in err, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert target.read_bytes() == CONTENT and target.stat().st_mtime_ns == before


def test_a_file_in_a_large_input_folder_counts(tmp_path, monkeypatch, capsys):
    """Beyond the folder files compared one by one, any existing file inside an input folder is
    still refused."""
    monkeypatch.setattr(C, "MAX_FOLDER_FILES", 1)
    specs = tmp_path / "specs"
    specs.mkdir()
    for name in ("a.toml", "b.toml"):
        (specs / name).write_bytes(CONTENT)
    code = main(["verify", str(tmp_path / "p.npz"), str(specs), "--html", str(specs / "b.toml")])
    assert code == 2 and "is the same file as one in SPECS" in capsys.readouterr().err
    assert (specs / "b.toml").read_bytes() == CONTENT


def test_two_outputs_on_one_file_are_refused(tmp_path, capsys):
    p = tmp_path / "p.npz"
    p.write_bytes(CONTENT)
    code = main(["verify", str(p), "--json-out", str(tmp_path / "x"), "--junit", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and "--json-out and --junit name the same file" in err


def test_the_default_outputs_and_the_shipped_inputs_count(tmp_path, monkeypatch, capsys):
    """`report P` writes reports/<stem>.html; the shipped spec set and a shipped mission name are
    inputs although no path was typed."""
    from lifedet import mission as M
    from verify.specs import default_specs_dir

    monkeypatch.chdir(tmp_path)
    assert C._mission_file("tiger") == str(M.mission_path("tiger"))
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "x.html").write_bytes(CONTENT)
    code = main(["report", "x.npz", "--simulation", "reports/x.html"])
    assert code == 2 and "-o/--output (default) reports/x.html is the same file as --simulation" in capsys.readouterr().err
    spec = default_specs_dir() / "safety.toml"
    before = spec.read_bytes()
    code = main(["verify", "x.npz", "--junit", str(spec)])
    assert code == 2 and "SPECS (the shipped set)" in capsys.readouterr().err
    assert spec.read_bytes() == before


# ---------------------------------------------------------------------------------------------
# unusable output paths: exit 2, one line naming the flag and the path


def _unwritable_folder(tmp_path: Path) -> Path:
    """A folder this process cannot create files in (root ignores mode bits: /sys then)."""
    if os.geteuid() != 0:
        d = tmp_path / "read-only"
        d.mkdir()
        d.chmod(0o555)
        return d
    if sys.platform.startswith("linux") and os.path.isdir("/sys"):
        return Path("/sys")
    pytest.skip("no folder is unwritable for this user")


def _outputs() -> list:
    return [pytest.param(name, o.dest, id=f"{name}:{C.label(o)}")
            for name, sp in sorted(_subparsers().items()) if name not in EXEMPT
            for o in _paths(sp)[0]]


@pytest.mark.parametrize("where", ["directory", "under-a-file", "read-only"])
@pytest.mark.parametrize("name, out_dest", _outputs())
def test_an_unusable_output_exits_2_naming_flag_and_path(tmp_path, monkeypatch, capsys, name, out_dest, where):
    monkeypatch.chdir(tmp_path)
    o = _action(name, out_dest)
    folder_out = o.lifedet_path == C.OUTPUT_DIR
    if where == "directory":
        bad = tmp_path / "a-folder.npz"
        bad.mkdir()
        if folder_out:  # an output folder must be a folder: a regular file instead
            bad = tmp_path / "a-file"
            bad.write_bytes(CONTENT)
    elif where == "under-a-file":
        (tmp_path / "plain").write_bytes(CONTENT)
        bad = tmp_path / "plain" / "x.npz"
    else:
        bad = _unwritable_folder(tmp_path) / "x.npz"
    code = main(_argv(name, {out_dest: str(bad)}, tmp_path))
    err = capsys.readouterr().err
    assert code == ExitCode.INPUT, err
    assert err.count("\n") == 1 and "Traceback" not in err and "internal error" not in err
    assert C.label(o) in err and str(bad) in err, err


@pytest.mark.parametrize("argv, flag", [
    (["solve", "--mission", "tiger", "--quiet", "-o", "{bad}.npz"], "-o/--output"),
    (["export", "--mission", "tiger", "-o", "{bad}.pomdp"], "-o/--output"),
    (["import-policy", "{data}/tiger.policy", "--pomdp", "{data}/tiger.pomdp", "-o", "{bad}.npz"], "-o/--output"),
])
def test_a_write_that_fails_late_exits_2_naming_the_flag(tmp_path, monkeypatch, capsys, argv, flag):
    """The early check bypassed (as for a disk that fills during the run): the write itself
    fails in `atomic_path`, and the CLI still names the flag and the path."""
    monkeypatch.setattr(C, "guard_paths", lambda *a, **k: None)
    data = Path(__file__).resolve().parents[2] / "data"
    bad = tmp_path / "a-folder"
    for suffix in (".npz", ".pomdp"):
        Path(f"{bad}{suffix}").mkdir()
    code = main([a.format(bad=bad, data=data) for a in argv])
    err = capsys.readouterr().err
    assert code == ExitCode.INPUT, err
    assert err.startswith(f"lifedet: error: {flag} {bad}") and "is a directory" in err
    assert err.count("\n") == 1


def test_atomic_path_names_the_output_it_cannot_write(tmp_path):
    (tmp_path / "plain").write_text("x")
    (tmp_path / "dir").mkdir()
    ro = _unwritable_folder(tmp_path)
    for target, words in ((tmp_path / "dir", "is a directory"),
                          (tmp_path / "plain" / "x.json", "is a file, not a folder"),
                          (ro / "x.json", "not writable")):
        with pytest.raises(OutputFileError) as e:
            write_text(target, "data")
        assert e.value.path == str(target) and words in str(e.value)
        assert isinstance(e.value, OSError)  # a failed cache write is still tolerated as before
        with pytest.raises(OutputFileError):
            check_output_path(target)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["plain", "dir"] + ([ro.name] if ro.parent == tmp_path else []))
    with pytest.raises(RuntimeError):  # an error of the caller's own is not rewritten
        with atomic_path(tmp_path / "ok.txt"):
            raise RuntimeError("mine")
    assert not (tmp_path / "ok.txt").exists()
