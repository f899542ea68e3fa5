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

Layer 0: nothing of lifedet is imported here.
"""
from __future__ import annotations

import contextlib
import contextvars
import functools
import hashlib
import json
import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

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
