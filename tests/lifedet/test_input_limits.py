"""Missions, specs and policies are read only from regular files of at most 16 MiB
(lifedet.fileio.read_input_bytes): /dev/zero, a FIFO, a directory or a huge file exits 2 at
once, naming the file, instead of blocking or filling the memory."""
from __future__ import annotations

import ast
import contextlib
import os
import signal
import sys
import textwrap
from pathlib import Path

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
        _says(capsys, str(fifo), "FIFO", "policy file")  # not "file not found"
        assert main(["report", str(fifo), "--no-selfcheck", "-o", str(fifo.parent / "r.html")]) == 2
        _says(capsys, str(fifo), "FIFO", "policy file")


@needs_posix
@pytest.mark.parametrize("what", ["/dev/zero", "fifo", "bom", "junk"])
def test_a_saved_simulation_is_read_by_the_guarded_reader(what, fifo, tmp_path, capsys):
    """`report --simulation FILE` exits 2 at once, naming the flag and what the file is."""
    path = {"/dev/zero": "/dev/zero", "fifo": str(fifo)}.get(what, str(tmp_path / "sim.json"))
    if what == "bom":
        (tmp_path / "sim.json").write_bytes(b'\xef\xbb\xbf{"fnr": 0, "fpr": 0}')
    elif what == "junk":
        (tmp_path / "sim.json").write_text('{"fnr": 0,\n "fpr": }\n')
    policy = tmp_path / "p.npz"
    policy.write_bytes(b"never read: the flag is checked first")
    with deadline():
        assert main(["report", str(policy), "--simulation", path, "-o", str(tmp_path / "r.html")]) == 2
    words = {"/dev/zero": "character device", "fifo": "FIFO", "bom": "byte-order mark (BOM",
             "junk": "line 2, column 9: not valid JSON"}[what]
    _says(capsys, f"--simulation {path}", words)


def test_a_byte_order_mark_is_named(tmp_path):
    """TOML and JSON parsers reject a BOM with "Invalid statement" or "got ''"; the reader says
    what it is, for missions as for every text input."""
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + M.mission_path("tiger").read_bytes())
    with pytest.raises(MissionError, match=r"bom\.toml: key '<file>': begins with a UTF-8 byte-order mark"):
        M.load(p)
    with pytest.raises(fileio.InputFileError, match="byte-order mark"):
        fileio.read_input_json(p)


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


def _npz_member(name: str, header: dict, data: bytes = b"", compress: bool = False) -> bytes:
    """An .npz holding one member whose .npy header is `header` followed by `data`."""
    import io
    import zipfile

    from numpy.lib import format as npy

    h = io.BytesIO()
    npy.write_array_header_1_0(h, header)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED) as z:
        with z.open(name, "w", force_zip64=True) as f:
            f.write(h.getvalue())
            f.write(data)
    return buf.getvalue()


def test_npz_sizes_are_checked_before_anything_is_allocated(tmp_path, capsys, monkeypatch):
    """A member whose .npy header claims 160 GB, and a deflate bomb (100 MiB of zeros in
    ~100 KB): exit 2 naming the file, the declared size and the limit, and the bomb is never
    decompressed (the zip directory's sizes are checked before any member is opened)."""
    import zipfile

    claim = tmp_path / "claim.npz"
    claim.write_bytes(_npz_member("alpha.npy", {"descr": "<f8", "fortran_order": False,
                                                "shape": (20_000_000_000,)}, bytes(64)))
    assert main(["inspect", str(claim)]) == 2
    _says(capsys, str(claim), "array 'alpha'", "shape (20000000000,)", "149 GiB", "64 bytes")
    bomb = tmp_path / "bomb.npz"
    bomb.write_bytes(_npz_member("alpha.npy", {"descr": "<f8", "fortran_order": False,
                                               "shape": (100 * 2**17,)}, bytes(100 * 2**20), compress=True))
    assert bomb.stat().st_size < 2**20

    def no_decompressing(*a, **k):
        raise AssertionError("a member was opened: the bomb was decompressed")

    monkeypatch.setattr(zipfile.ZipFile, "open", no_decompressing)
    assert main(["inspect", str(bomb)]) == 2
    _says(capsys, str(bomb), "declares 100 MiB of arrays uncompressed", "ratio of", "at most 64 MiB",
          "refused before decompressing")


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


# ---------------------------------------------------------------------------------------------
# no module opens an input another way

ROOT = Path(__file__).resolve().parents[2]
SCANNED = ("lifedet", "verify")

# (module, function, kind) -> why it may read a file without lifedet.fileio. Anything not listed
# here that reads a file fails the test below, and so does an entry that nothing matches any more
# (keep the list honest). Reads of package data through importlib.resources need no entry.
ALLOWED = {
    # system files, package sources, files a command wrote itself
    ("lifedet/model.py", "available_memory", "open"): "/proc/meminfo: a system file, not an input",
    ("lifedet/cachedir.py", "source_digest", "read_bytes"): "the package's own source files",
}
# a module that is the guarded reader itself
READER_MODULES = {"lifedet/fileio.py"}

_LOADERS = {("np", "load"), ("numpy", "load"), ("np", "fromfile"), ("np", "loadtxt"),
            ("np", "genfromtxt"), ("np", "memmap"), ("json", "load"), ("tomllib", "load"),
            ("pickle", "load"), ("marshal", "load"), ("ET", "parse"), ("ElementTree", "parse"),
            ("shelve", "open")}


def _is_bytesio(node: ast.AST) -> bool:
    return (isinstance(node, ast.Call) and
            (getattr(node.func, "attr", None) == "BytesIO" or getattr(node.func, "id", None) == "BytesIO"))


def _package_data(node: ast.AST) -> bool:
    """A read whose receiver comes from `importlib.resources.files(...)`: package data."""
    while isinstance(node, (ast.Attribute, ast.Call)):
        if isinstance(node, ast.Call):
            f = node.func
            if (isinstance(f, ast.Attribute) and f.attr == "files" or isinstance(f, ast.Name) and f.id == "files"):
                return True
            node = f
        else:
            node = node.value
    return False


def _write_mode(call: ast.Call) -> bool:
    """An open() whose mode (a literal) only writes: an output, not an input."""
    modes = [a.value for a in call.args if isinstance(a, ast.Constant) and isinstance(a.value, str)]
    modes += [k.value.value for k in call.keywords
              if k.arg == "mode" and isinstance(k.value, ast.Constant) and isinstance(k.value.value, str)]
    return any(set(m) & set("wax") and "+" not in m for m in modes)


def input_reads(source: str) -> list[tuple[str, int, str]]:
    """(function, line, kind) of every call in `source` that reads a file by itself: open()
    (and any `.open(` method) not in a write mode, Path.read_text / read_bytes, and the file
    loaders of numpy, json, tomllib, pickle, ElementTree (np.load of an in-memory BytesIO is
    not a file read)."""
    found: list[tuple[str, int, str]] = []

    class Visitor(ast.NodeVisitor):
        def __init__(self):
            self.scope: list[str] = []

        def _def(self, node):
            self.scope.append(node.name)
            self.generic_visit(node)
            self.scope.pop()

        visit_FunctionDef = visit_AsyncFunctionDef = visit_ClassDef = _def

        def visit_Call(self, node: ast.Call):
            f, kind = node.func, None
            if isinstance(f, ast.Name) and f.id == "open" or isinstance(f, ast.Attribute) and f.attr == "open":
                if not _write_mode(node):
                    kind = "open"
                if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and (f.value.id, "open") in _LOADERS:
                    kind = f"{f.value.id}.open"
            elif isinstance(f, ast.Attribute) and f.attr in ("read_text", "read_bytes"):
                kind = None if _package_data(f.value) else f.attr
            elif isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and (f.value.id, f.attr) in _LOADERS:
                if not (f.attr == "load" and node.args and _is_bytesio(node.args[0])):
                    kind = f"{f.value.id}.{f.attr}"
            if kind is not None:
                found.append((".".join(self.scope) or "<module>", node.lineno, kind))
            self.generic_visit(node)

    Visitor().visit(ast.parse(source))
    return found


def test_the_scan_finds_every_way_of_reading_a_file():
    """The scanner below must be able to fail: each reader in this snippet is found, the
    outputs, in-memory loads and package data are not."""
    snippet = textwrap.dedent('''
        import json, tomllib, numpy as np
        from pathlib import Path
        def reads(p, q):
            a = open(p).read()
            b = Path(p).read_text()
            c = q.read_bytes()
            d = np.load(p)
            e = json.load(open(p, "rb"))
            with tomllib.load(p) as f: pass
            with p.open() as g: pass
            with open(p, "r+") as h: pass
        class C:
            def m(self, p):
                return np.fromfile(p)
        def writes(p, data):
            with open(p, "w") as f: f.write(data)
            with open(p, mode="ab") as f: f.write(data)
            with p.open("w") as f: pass
            return np.load(io.BytesIO(data)), json.loads(data)
        def package_data():
            return resources.files("verify").joinpath("kernels.c").read_bytes()
    ''')
    got = input_reads(snippet)
    assert [(fn, kind) for fn, _, kind in got] == [
        ("reads", "open"), ("reads", "read_text"), ("reads", "read_bytes"), ("reads", "np.load"),
        ("reads", "json.load"), ("reads", "open"), ("reads", "tomllib.load"), ("reads", "open"),
        ("reads", "open"), ("C.m", "np.fromfile")], got


def test_no_module_reads_an_input_without_the_guarded_reader():
    """Every input of lifedet and verify goes through lifedet.fileio (read_input_bytes / _text /
    _json, read_npz; cache entries through cachedir.open_npz, which calls it): a regular file,
    a size limit, declared sizes checked. A new `open(`, `read_text`, `np.load(path)`... fails
    here unless it is an output or listed, with the reason, in ALLOWED."""
    seen, bad = set(), []
    for top in SCANNED:
        for f in sorted((ROOT / top).rglob("*.py")):
            rel = f.relative_to(ROOT).as_posix()
            if rel in READER_MODULES:
                continue
            for fn, line, kind in input_reads(f.read_text(encoding="utf-8")):
                key = (rel, fn, kind)
                if key in ALLOWED:
                    seen.add(key)
                else:
                    bad.append(f"{rel}:{line}: {fn}: {kind}")
    assert not bad, "inputs read without lifedet.fileio:\n" + "\n".join(bad)
    stale = sorted(set(ALLOWED) - seen)
    assert not stale, f"ALLOWED entries that match nothing any more (remove them): {stale}"
