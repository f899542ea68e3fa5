"""lifedet's on-disk cache folder and its off switch, shared by the compiled-model cache
(`lifedet.modelcache`, layer 3) and the CPD memo (`lifedet.cpdcache`, layer 1).

* **Folder**: `$LIFEDET_CACHE_DIR`, else `platformdirs.user_cache_dir("lifedet")`; each cache
  keeps its entries in a sub-folder of its own (`models/`, `cpds/`).
* **Off switch**: `--no-cache` on every command (the `disabled()` context: a context variable,
  scoped, thread- and task-local, no global flag to restore) or `LIFEDET_NO_CACHE=1`; both
  caches honour it through `enabled()`.
* **Key material**: library versions read with `importlib.metadata` (nothing imported) and a
  digest of lifedet source files (an editable install changes code without changing its
  version).

* **Entries**: both caches keep `.npz` files, read without pickles after a magic-byte check
  (`open_npz`), used only if their reader accepts them (`read_entry`: otherwise a warning and a
  miss), written atomically (`write_entry`), listed and cleared by their file-name patterns.

Layer 0: only `lifedet.fileio` (layer 0) is imported here.
"""
from __future__ import annotations

import contextlib
import contextvars
import functools
import hashlib
import io
import json
import os
import re
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from lifedet.fileio import InputFileError, atomic_path, read_input_bytes

ENV_DIR = "LIFEDET_CACHE_DIR"
ENV_OFF = "LIFEDET_NO_CACHE"

_disabled: contextvars.ContextVar[bool] = contextvars.ContextVar("lifedet_cache_disabled", default=False)


class CacheWarning(UserWarning):
    """A cache entry was unusable (and rebuilt), or a cache could not be written (the base of
    `modelcache.ModelCacheWarning` and `cpdcache.CpdCacheWarning`)."""


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Inside this block no cache is read or written (`--no-cache`)."""
    token = _disabled.set(True)
    try:
        yield
    finally:
        _disabled.reset(token)


def enabled() -> bool:
    """False inside `disabled()` or with LIFEDET_NO_CACHE set (to anything but '' or '0')."""
    return not _disabled.get() and os.environ.get(ENV_OFF, "") in ("", "0")


def cache_dir() -> Path:
    """lifedet's cache folder: LIFEDET_CACHE_DIR if set, else the platform's user cache folder."""
    env = os.environ.get(ENV_DIR, "")
    if env:
        return Path(env).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("lifedet", appauthor=False))


@functools.cache
def version(name: str) -> str:
    """The installed version of a distribution ('not installed' if absent), without importing it."""
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


@functools.cache
def source_digest(names: tuple[str, ...]) -> str:
    """sha256 over the named source files of the lifedet package (name and bytes of each)."""
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in names:
        try:
            h.update(name.encode() + b"\0" + (here / name).read_bytes() + b"\0")
        except OSError:  # pragma: no cover - sources not on disk (zipped install): versions decide
            h.update(name.encode() + b"\0?\0")
    return h.hexdigest()


def versions(names: Iterable[str]) -> dict[str, str]:
    return {n: version(n) for n in names}


def _toml_default(v: Any) -> Any:
    """TOML's date and time values, which JSON lacks, as tagged ISO strings."""
    iso = getattr(v, "isoformat", None)
    if iso is None:  # pragma: no cover - tomllib yields nothing else
        raise TypeError(f"unexpected TOML value {v!r}")
    return {"$toml": type(v).__name__, "value": iso()}


def canonical_json(data: Any) -> str:
    """Parsed TOML as canonical JSON: key order, layout, comments and quoting of the file do not
    matter; floats are written exactly (repr round-trips), NaN and infinities included."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False,
                      allow_nan=True, default=_toml_default)


def prune(entries: list[Path], keep: Path, limit: int) -> None:
    """Delete the least recently used (oldest modification time) of `entries` beyond `limit`,
    never `keep`; an entry that vanishes meanwhile (another process) is skipped."""
    if len(entries) <= limit:
        return

    def age(p: Path) -> float:
        try:
            return p.stat().st_mtime
        except OSError:
            return float("inf")
    for p in sorted((e for e in entries if e != keep), key=age)[: len(entries) - limit]:
        with contextlib.suppress(OSError):
            p.unlink()


# ---------------------------------------------------------------------------------------------
# entries: .npz files of one sub-folder


class Unusable(Exception):
    """Why an entry cannot be used (becomes the warning's text)."""


def open_npz(path: Path, what: str, max_bytes: int) -> np.lib.npyio.NpzFile:
    """The entry as an open `.npz` (read whole, regular files only, `allow_pickle=False`);
    `Unusable` for anything that is not a zip archive (np.load would call it a pickle)."""
    data = read_input_bytes(path, what, max_bytes)
    if not data.startswith(b"PK"):
        raise Unusable("not an .npz archive (empty, truncated or foreign)" if data[:6] != b"\x93NUMPY"
                       else "a single .npy array, not a lifedet cache entry")
    z = np.load(io.BytesIO(data), allow_pickle=False)
    if not isinstance(z, np.lib.npyio.NpzFile):  # pragma: no cover - PK is a zip
        raise Unusable("a single .npy array, not a lifedet cache entry")
    return z


def read_entry(path: Path, what: str, redo: str, read: Callable[[Path], Any],
               category: type[Warning]) -> Any:
    """`read(path)` if the entry exists and its reader accepts it (then it counts as recently
    used), else None: a missing entry silently, an unusable one with a `category` warning
    ("<what> <path> is unusable (<why>); <redo> it"). Anything wrong with an entry means a
    miss, never an error and never a use."""
    if not os.path.lexists(path):
        return None
    try:
        hit = read(path)
    except InputFileError as e:
        if e.reason != "file not found":  # not deleted meanwhile (`cache clear`, pruning)
            warnings.warn(f"{what} {path} is unusable ({e.reason}); {redo} it", category, stacklevel=3)
        return None
    except Exception as e:
        reason = str(e) if isinstance(e, Unusable) else f"{type(e).__name__}: {e}"
        warnings.warn(f"{what} {path} is unusable ({reason}); {redo} it", category, stacklevel=3)
        return None
    with contextlib.suppress(OSError):
        os.utime(path)  # recently used: kept by `prune`
    return hit


def write_entry(path: Path, arrays: dict[str, Any], what: str, category: type[Warning]) -> bool:
    """Write the entry atomically (or replace it); False with a `category` warning if the
    folder is not writable or the path is not a regular file."""
    try:
        if os.path.lexists(path) and not path.is_file():
            raise OSError(f"{path} exists and is not a regular file")
        with atomic_path(path) as tmp:
            np.savez(tmp, **arrays)
    except OSError as e:
        warnings.warn(f"cannot write {what} {path} ({e}); continuing without it "
                      f"(set {ENV_DIR} to a writable folder, or use --no-cache)", category, stacklevel=3)
        return False
    return True


def entry_files(folder: Path, entry: re.Pattern, temp: re.Pattern) -> tuple[list[Path], list[Path]]:
    """(entries, leftover temporary files) of a cache sub-folder, by their name patterns."""
    if not folder.is_dir():
        return [], []
    names = sorted(os.listdir(folder))
    return [folder / n for n in names if entry.match(n)], [folder / n for n in names if temp.match(n)]


def clear_files(folder: Path, entry: re.Pattern, temp: re.Pattern) -> tuple[int, int]:
    """Delete the entries and leftover temporary files of a sub-folder, nothing else in it
    (then the folder, if now empty); returns (files removed, bytes freed)."""
    entries, temps = entry_files(folder, entry, temp)
    n = freed = 0
    for p in entries + temps:
        try:
            size = p.lstat().st_size
            p.unlink()
        except FileNotFoundError:  # removed concurrently
            continue
        n, freed = n + 1, freed + size
    with contextlib.suppress(OSError):
        folder.rmdir()
    return n, freed
