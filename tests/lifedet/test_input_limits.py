"""Missions, specs and policies are read only from regular files of at most 16 MiB
(lifedet.fileio.read_input_bytes): /dev/zero, a FIFO, a directory or a huge file exits 2 at
once, naming the file, instead of blocking or filling the memory."""
from __future__ import annotations

import contextlib
import os
import signal
import sys

import pytest

from lifedet import fileio
from lifedet import mission as M
from lifedet.cli import main
from lifedet.errors import InputError, MissionError

needs_posix = pytest.mark.skipif(sys.platform == "win32", reason="FIFOs and /dev/zero are POSIX")


@contextlib.contextmanager
def deadline(seconds: int = 20):
    """Fail instead of hanging if a read blocks (a FIFO) or never ends (/dev/zero)."""
    if not hasattr(signal, "SIGALRM"):
        yield
        return

    def expired(*_):
        raise AssertionError(f"still reading after {seconds} s")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@pytest.fixture
def fifo(tmp_path):
    p = tmp_path / "pipe.npz"
    os.mkfifo(p)
    return p


@pytest.fixture
def big(tmp_path):
    p = tmp_path / "big.toml"
    with open(p, "wb") as fh:
        fh.truncate(17 * 2**20)  # sparse: 17 MiB of zero bytes
    return p


@pytest.fixture
def policy_file(tmp_path, solved_072):
    p = tmp_path / "policy.npz"
    solved_072[3].save(p)
    return p


def _says(capsys, *parts: str) -> None:
    err = capsys.readouterr().err
    for part in parts:
        assert part in err, err


# ---------------------------------------------------------------------------------------------
# through the CLI


@needs_posix
def test_dev_zero_as_a_mission_exits_2_at_once(capsys):
    with deadline():
        assert main(["model", "--mission", "/dev/zero"]) == 2
    _says(capsys, "/dev/zero", "character device", "mission file")


@needs_posix
def test_fifo_as_a_policy_exits_2_without_blocking(fifo, capsys):
    with deadline():
        assert main(["inspect", str(fifo)]) == 2
        _says(capsys, str(fifo), "FIFO", "policy file")
        assert main(["simulate", str(fifo), "--episodes", "10", "--steps", "5"]) == 2
        _says(capsys, str(fifo))  # (simulate checks isfile itself: "file not found")


def test_directory_as_a_policy_exits_2(tmp_path, capsys):
    d = tmp_path / "folder.npz"
    d.mkdir()
    assert main(["inspect", str(d)]) == 2
    _says(capsys, str(d), "directory", "policy file")
    assert main(["verify", str(d)]) == 2
    _says(capsys, str(d), "directory")


def test_a_17_mib_mission_exits_2(big, capsys):
    with deadline():
        assert main(["model", "--mission", str(big)]) == 2
    _says(capsys, str(big), "17 MiB", "at most 16 MiB")


def test_a_17_mib_policy_exits_2(big, tmp_path, capsys):
    p = tmp_path / "big.npz"
    big.rename(p)
    assert main(["inspect", str(p)]) == 2
    _says(capsys, str(p), "17 MiB")


@needs_posix
def test_robust_to_naming_dev_zero_exits_2(tmp_path, policy_file, capsys):
    spec = tmp_path / "zero.toml"
    spec.write_text('[[property]]\nid = "feasible"\nkind = "feasible_actions"\n\n'
                    '[[property]]\nid = "zero"\nkind = "robust_to"\nmission = "/dev/zero"\n'
                    'properties = ["feasible"]\n')
    with deadline(120):
        assert main(["verify", str(policy_file), str(spec)]) == 2
    _says(capsys, "/dev/zero", "character device")


@needs_posix
def test_a_fifo_among_the_spec_files_exits_2(tmp_path, policy_file, capsys):
    specs = tmp_path / "specs"
    specs.mkdir()
    (specs / "a.toml").write_text('[[property]]\nid = "feasible"\nkind = "feasible_actions"\n')
    os.mkfifo(specs / "b.toml")
    with deadline():
        assert main(["verify", str(policy_file), str(specs)]) == 2
    _says(capsys, str(specs / "b.toml"), "FIFO", "spec file")


# ---------------------------------------------------------------------------------------------
# the helper and the loaders


def test_loaders_name_the_file(tmp_path, big):
    with pytest.raises(MissionError, match=r"big\.toml: key '<file>': is 17 MiB"):
        M.load(big)
    with pytest.raises(MissionError, match="file not found"):
        M.load(tmp_path / "nope.toml")
    from verify.specs import load_specs

    with pytest.raises(InputError, match=r"big\.toml: is 17 MiB; a spec file may have at most 16 MiB"):
        load_specs(big)


def test_helper_reads_what_read_text_read(tmp_path):
    p = tmp_path / "crlf.toml"
    p.write_bytes(b"a = 1\r\nb = 2\rc = \"\xc3\xa9\"\n")
    assert fileio.read_input_text(p) == p.read_text(encoding="utf-8") == 'a = 1\nb = 2\nc = "é"\n'
    assert fileio.read_input_bytes(p) == p.read_bytes()
    exact = tmp_path / "exact"
    exact.write_bytes(b"x" * 100)
    assert fileio.read_input_bytes(exact, limit=100) == b"x" * 100
    with pytest.raises(fileio.InputFileError, match="at most"):
        fileio.read_input_bytes(exact, limit=99)
    with pytest.raises(fileio.InputFileError, match="UTF-8"):
        (tmp_path / "latin1").write_bytes(b"\xe9")
        fileio.read_input_text(tmp_path / "latin1")


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs /proc")
def test_helper_reads_files_whose_size_is_not_reported():
    assert os.stat("/proc/self/status").st_size == 0
    assert b"Name:" in fileio.read_input_bytes("/proc/self/status")


def test_large_frees_go_back_to_the_system():
    """The verifier's commands fix glibc's mmap threshold (Linux/glibc: the call succeeds);
    it is harmless to repeat and never fails elsewhere."""
    import sys

    from lifedet.memory import return_large_frees

    ok = return_large_frees()
    assert ok == return_large_frees()
    if sys.platform.startswith("linux"):
        import platform

        if platform.libc_ver()[0] == "glibc":
            assert ok
