"""File input and output.

Output is atomic: write to a temporary file beside the target, then rename. A crash or Ctrl-C
mid-write never leaves a truncated policy, report or figure behind, and an existing file is
only replaced by a complete one. An output that cannot be written (a read-only folder, a
directory where the file should go, a folder path through a regular file, a full disk) raises
an `OutputFileError` naming the path, which the CLI reports as unusable input (exit 2) with the
flag that named it; `check_output_path` finds most of those before any work starts.

Input (missions, specs, policies, saved results, model files) is read only here, and only from
a regular file of at most `MAX_INPUT_BYTES` (16 MiB; a reader may pass its own limit):
`/dev/zero`, a FIFO, a directory or a huge file is refused at once with an `InputError` naming
the file, instead of a read that blocks or fills the memory. What a file *declares* (a count of
states, a vector length, an array shape, an uncompressed size) is checked against what reading
it would allocate before anything is allocated (`refuse_claim`, `MAX_PARSE_BYTES`);
`read_npz` checks an archive's zip directory and every `.npy` header before decompressing.
`tests/lifedet/test_input_limits.py` fails if a module of lifedet or verify opens an input
another way.
"""
from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path

from lifedet.errors import InputError

MAX_INPUT_BYTES = 16 * 2**20  # missions, specs and policies are kilobytes; 16 MiB is generous
# What parsing one input may allocate (its text, names, tables, arrays), estimated from what the
# file declares before anything is allocated. Reading the default mission's flat `.pomdp` export
# (303 states, 580,750 observations, 807,417 entries, 35 MB) takes ~0.25 GiB; 2 GiB is 8× that
# and a quarter of the memory of a small (8 GiB) CI runner, so a claim above it is a foreign,
# broken or hostile file, not a model lifedet could solve.
MAX_PARSE_BYTES = 2 * 2**30
# The arrays of an .npz input, uncompressed: lifedet writes policies uncompressed (np.savez),
# so an honest policy's arrays are no larger than the file (at most MAX_INPUT_BYTES); a
# compressed copy is allowed 4× that. The sizes come from the zip directory and the .npy
# headers and are checked before decompressing; decompression never goes past them.
MAX_NPZ_ARRAY_BYTES = 4 * MAX_INPUT_BYTES


class OutputFileError(InputError, OSError):
    """An output that cannot be written: `path` and the `reason` (without the path). An
    `InputError` (the CLI exits 2 and adds the flag that named the path) and still an `OSError`,
    so code that tolerates a failed cache write keeps doing so."""

    def __init__(self, path: str | os.PathLike, reason: str):
        self.path, self.reason = os.fspath(path), reason
        super().__init__(f"{self.path}: {reason}")

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


def _cannot_write(path: Path, e: OSError) -> OutputFileError:
    """The OSError of writing `path` as an OutputFileError that says what is wrong with it."""
    why = e.strerror or str(e)
    if isinstance(e, IsADirectoryError) or path.is_dir():
        return OutputFileError(path, "is a directory, expected a file to write")
    if isinstance(e, (NotADirectoryError, FileExistsError)):
        blocker = next((a for a in path.parents if a.exists()), None)
        if blocker is not None and not blocker.is_dir():
            return OutputFileError(path, f"cannot be created: {blocker} is a file, not a folder")
    if isinstance(e, PermissionError):
        return OutputFileError(path, f"cannot write there ({why}: the folder is not writable)")
    return OutputFileError(path, f"cannot write the file ({why})")


def check_output_path(path: str | os.PathLike) -> None:
    """An `OutputFileError` now if `path` evidently cannot be written: it is a directory (or
    another non-regular file), a component of its folder is a regular file, or the nearest
    existing folder is not writable. Called after parsing so that a long solve does not fail
    at its end; `atomic_path` still reports what only the write itself reveals."""
    p = Path(path)
    if p.is_dir():
        raise OutputFileError(p, "is a directory, expected a file to write")
    if p.exists() and not p.is_file():
        raise OutputFileError(p, "is not a regular file (a device, FIFO or socket), expected a "
                                 "file to write")
    check_output_folder(p.parent if str(p.parent) else Path("."), of=p)


def check_output_folder(folder: str | os.PathLike, of: str | os.PathLike | None = None) -> None:
    """An `OutputFileError` (naming `of`, else the folder) if `folder` cannot hold new files:
    it or an ancestor is a regular file, or the nearest existing ancestor is not writable."""
    d = Path(folder)
    name = Path(of) if of is not None else d
    existing = next((a for a in (d, *d.parents) if a.exists()), None)
    if existing is None:
        return
    if not existing.is_dir():
        raise OutputFileError(name, f"cannot be created: {existing} is a file, not a folder")
    try:  # what the write will do (os.access does not know read-only mounts, root, ACLs)
        fd, probe = tempfile.mkstemp(prefix=".lifedet-probe.", dir=existing)
    except OSError as e:
        raise OutputFileError(name, f"cannot write there (the folder {existing} is not writable: "
                                    f"{e.strerror or e})") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path in the target's folder (same suffix); rename it over `path` on
    success, delete it on failure. Failing to create, write or rename the file raises an
    `OutputFileError` naming `path` (an OSError in the caller's block about another file is
    left as it is)."""
    path = Path(path)
    try:
        if path.is_dir():
            raise IsADirectoryError(21, "Is a directory", str(path))
        if path.parent and not path.parent.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix or ".tmp",
                                   dir=path.parent or ".")
    except OutputFileError:
        raise
    except OSError as e:
        raise _cannot_write(path, e) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        os.chmod(tmp_path, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual mode
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException as e:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if isinstance(e, OSError) and not isinstance(e, OutputFileError) \
                and e.filename in (None, str(tmp_path), tmp, str(path)):
            raise _cannot_write(path, e) from None
        raise


def write_text(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


class InputFileError(InputError):
    """An input file that cannot be read: `path` and the `reason` (without the path), so that a
    caller can re-raise it in its own form (e.g. a MissionError with key '<file>')."""

    def __init__(self, path: str, reason: str):
        self.path, self.reason = path, reason
        super().__init__(f"{path}: {reason}")


_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


def read_input_bytes(path: str | os.PathLike, what: str = "input file",
                     limit: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of `path` if it is a regular file of at most `limit` bytes, else an
    `InputFileError` naming the file. Never blocks on a FIFO (opened non-blocking, then
    checked with fstat) and never reads more than `limit` + 1 bytes, even from a file whose
    size the system does not report (/proc) or that grows while read."""
    p = os.fspath(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(p, flags)
    except FileNotFoundError:
        raise InputFileError(p, "file not found") from None
    except IsADirectoryError:  # Windows; POSIX opens a directory and fstat tells below
        raise InputFileError(p, f"is a directory, expected a regular {what}") from None
    except OSError as e:
        raise InputFileError(p, f"cannot open the {what} ({e.strerror or e})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = next((name for test, name in _KINDS if test(st.st_mode)), "not a regular file")
            raise InputFileError(p, f"is {kind}, expected a regular {what}")
        if st.st_size > limit:
            raise InputFileError(p, f"is {_mib(st.st_size)}; {_a(what)} may have at most {_mib(limit)}")
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        chunks, n = [], 0
        while n <= limit:
            try:
                b = os.read(fd, min(limit + 1 - n, max(st.st_size - n + 1, 1 << 16)))
            except OSError as e:
                raise InputFileError(p, f"cannot read the {what} ({e.strerror or e})") from None
            if not b:
                break
            chunks.append(b)
            n += len(b)
    finally:
        os.close(fd)
    if n > limit:
        raise InputFileError(p, f"is larger than {_mib(limit)}; {_a(what)} may have at most that")
    return b"".join(chunks)


def read_input_text(path: str | os.PathLike, what: str = "input file",
                    limit: int = MAX_INPUT_BYTES) -> str:
    """`read_input_bytes` decoded as UTF-8, newlines translated as `Path.read_text` does."""
    data = read_input_bytes(path, what, limit)
    return decode_text(data, os.fspath(path))


def decode_text(data: bytes, source: str) -> str:
    """UTF-8 bytes as text, newlines translated as `Path.read_text` does; an `InputFileError`
    naming `source` for a byte-order mark (TOML and JSON parsers reject it with a message that
    does not say so) or bytes that are not UTF-8 (with the line)."""
    if data.startswith(b"\xef\xbb\xbf"):
        raise InputFileError(source, "begins with a UTF-8 byte-order mark (BOM, the bytes EF BB BF "
                             "some Windows editors add); expected UTF-8 without a BOM: save the file "
                             "as plain UTF-8")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise InputFileError(source, f"line {line}: cannot read as UTF-8 text ({e})") from None
    return text.replace("\r\n", "\n").replace("\r", "\n")


def read_input_json(path: str | os.PathLike, what: str = "JSON file",
                    limit: int = MAX_INPUT_BYTES):
    """The parsed JSON of a guarded text input; invalid JSON is an `InputFileError` with the
    line and column. (Python's parser takes numbers and nesting as they come: the size limit
    bounds what it can allocate.)"""
    import json

    text = read_input_text(path, what, limit)
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputFileError(os.fspath(path), f"line {e.lineno}, column {e.colno}: not valid JSON "
                             f"({e.msg}); expected {_a(what)}") from None
    except RecursionError:
        raise InputFileError(os.fspath(path), f"JSON nested too deeply; expected {_a(what)}") from None


def refuse_claim(source: str, what: str, claim: str, need: float,
                 limit: int = MAX_PARSE_BYTES) -> None:
    """An `InputFileError` if reading what `source` declares (`claim`, e.g. "states: 100000000")
    would allocate an estimated `need` bytes, more than `limit`. Call it before allocating."""
    if need > limit:
        raise InputFileError(source, f"declares {claim}: reading it would take an estimated "
                             f"{size_text(need)}; {_a(what)} may take at most "
                             f"{size_text(limit)} (lifedet.fileio.MAX_PARSE_BYTES: a model or "
                             "policy that large is a foreign, broken or hostile file, not one "
                             "lifedet could solve or verify)")


def read_npz(path: str | os.PathLike, what: str = "input file", limit: int = MAX_INPUT_BYTES,
             max_array_bytes: int = MAX_NPZ_ARRAY_BYTES) -> dict:
    """The arrays of an `.npz` archive (name -> numpy array, `allow_pickle=False`), read with
    every size checked before it is allocated: the file (`limit`), the uncompressed sizes in
    the zip directory (together at most `max_array_bytes`, so a deflate bomb is refused before
    decompressing and decompression never goes past them), and each member's `.npy` header
    (its shape × item size must fit in the member's declared size). Every defect is an
    `InputFileError` naming the file and the array."""
    p = os.fspath(path)
    return npz_arrays(read_input_bytes(p, what, limit), p, what, max_array_bytes)


def npz_arrays(data: bytes, p: str, what: str = "input file",
               max_array_bytes: int = MAX_NPZ_ARRAY_BYTES) -> dict:
    """`read_npz` on bytes already read (named `p` in messages): the caller that needs the
    bytes too (a policy's sha256) reads the file once."""
    import io
    import math
    import zipfile

    from numpy.lib import format as npy

    if not data.startswith(b"PK"):
        if data.startswith(b"\x93NUMPY"):
            raise InputFileError(p, f"is a single .npy array; expected an .npz archive ({what})")
        raise InputFileError(p, f"is not an .npz archive (empty, truncated, foreign or pickled: "
                             f"pickles are never loaded); expected {_a(what)}")
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
        infos = zf.infolist()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as e:
        raise InputFileError(p, f"is not a readable .npz archive (truncated or foreign?): {e}") from None
    total = sum(i.file_size for i in infos)
    if total > max_array_bytes:
        big = max(infos, key=lambda i: i.file_size)
        packed = sum(i.compress_size for i in infos)
        raise InputFileError(p, f"its zip directory declares {size_text(total)} of arrays uncompressed "
                             f"(from {size_text(packed)} compressed, a ratio of {total / max(packed, 1):,.0f}:1; "
                             f"'{big.filename}' alone {size_text(big.file_size)}); {_a(what)} may hold at "
                             f"most {size_text(max_array_bytes)} (lifedet.fileio.MAX_NPZ_ARRAY_BYTES) — "
                             "refused before decompressing")
    out = {}
    for info in infos:
        name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
        try:
            with zf.open(info) as fh:
                version = npy.read_magic(fh)
                if version == (1, 0):
                    shape, fortran, dtype = npy.read_array_header_1_0(fh)
                elif version == (2, 0):
                    shape, fortran, dtype = npy.read_array_header_2_0(fh)
                else:
                    raise ValueError(f".npy format version {version[0]}.{version[1]} (expected 1.0 or 2.0)")
                header = fh.tell()
            if dtype.hasobject:
                raise InputFileError(p, f"array '{name}' has an object dtype, which only a pickle "
                                     "can hold: refused (pickles are never loaded)")
            nbytes = math.prod(shape) * dtype.itemsize
            if nbytes != info.file_size - header:
                raise InputFileError(p, f"array '{name}': its header declares shape {shape} of "
                                     f"{dtype} ({size_text(nbytes)}) but the archive holds "
                                     f"{size_text(max(info.file_size - header, 0))} for it: a "
                                     "truncated or forged .npz")
            with zf.open(info) as fh:
                out[name] = npy.read_array(fh, allow_pickle=False)
        except InputFileError:
            raise
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as e:
            raise InputFileError(p, f"array '{name}' cannot be read (truncated, corrupt or "
                                 f"foreign .npz?): {e}") from None
    return out


def size_text(n: float) -> str:
    """A byte count in words (`3.2 GiB`)."""
    for unit, scale in (("TiB", 2 ** 40), ("GiB", 2 ** 30), ("MiB", 2 ** 20), ("KiB", 2 ** 10)):
        if n >= scale:
            return f"{n / scale:.4g} {unit}"
    return f"{int(n)} bytes"


def _a(what: str) -> str:
    """`what` with its indefinite article ("an APPL .policy file", "a spec file")."""
    return ("an " if what[:1].lower() in "aeiou" else "a ") + what


def _mib(n: int) -> str:
    return f"{n / 2**20:.4g} MiB"


# ---------------------------------------------------------------------------------------------
# outputs never replace inputs


def _same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether two paths name the same file (symlinks and hard links included); a path that
    does not exist yet is the same as another only if both resolve to the same place."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def refuse_overwrite(outputs: Mapping[str, str | os.PathLike | None],
                     inputs: Mapping[str, str | os.PathLike | None]) -> None:
    """An `InputError` naming both flags if an output path is the same file as an input (or as
    another output): a command must never replace what it reads. `outputs` and `inputs` map a
    flag (or a positional's name) to its path; None entries are skipped. Call it after parsing,
    before any work, so nothing is lost."""
    outs = [(f, p) for f, p in outputs.items() if p is not None]
    ins = [(f, p) for f, p in inputs.items() if p is not None]
    for i, (fo, po) in enumerate(outs):
        for fi, pi in ins:
            if _same_file(po, pi):
                raise InputError(f"{fo} {os.fspath(po)} is the same file as {fi} {os.fspath(pi)}: "
                                 f"an output never replaces an input; choose another {fo}")
        for fo2, po2 in outs[i + 1:]:
            if _same_file(po, po2):
                raise InputError(f"{fo} and {fo2} name the same file {os.fspath(po)}; give each "
                                 "output its own path")
