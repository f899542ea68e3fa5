"""The CPD memo: the discretised CPD arrays of a mission's continuous nodes, kept on disk.

Discretising a Beta or Gaussian CPD needs `scipy.special` (`lifedet.distributions`), whose
import costs about 0.3 s: most of a warm `lifedet model`, whose compiled model is otherwise
read from `lifedet.modelcache`. `lifedet.cpds.load_nodes` therefore looks the arrays up here
first; every node is still parsed and validated, only the arithmetic is skipped.

* **What is memoised**: the nodes whose CPD names a `beta` or `gaussian` (directly, in a
  `given` row or in a `product` factor) — the only ones that need scipy; `probs`, `weights`
  and `table` CPDs are read directly and are not stored.
* **Key**: sha256 over the canonical JSON (`lifedet.cachedir.canonical_json`) of those nodes'
  parsed tables, each with its own and its parents' cardinalities (everything its array is a
  function of), the discretisation, the versions of lifedet, numpy and scipy
  (`importlib.metadata`, nothing imported) and a digest of the sources that read the specs
  and compute the arrays (tomlsource.py, distributions.py, cpds.py, this file). The other
  nodes are not in the key: a λ override, an edited instrument or a `lifedet study` draw
  (whose perturbed nodes become explicit tables) meets the entry of the mission it came from.
* **Entries**: `<cache folder>/cpds/<key[:24]>.npz` with `format`, `key`, `names` (the node
  names, sorted) and `cpd_<i>` (float64, the i-th name's array), read with
  `allow_pickle=False` and written atomically; the least recently used beyond 256 are deleted.
* **Trust**: an entry that cannot be read, is not ours, has another key or names, or an
  array that is not a CPD of the node's shape (float64, finite, in [0, 1], rows summing to 1
  within 1e-9) is never used: a `CpdCacheWarning`, the arrays are recomputed and the entry
  replaced. A write that fails is a warning, never an error.
* **Off switch**: the compiled-model cache's (`--no-cache`, LIFEDET_NO_CACHE=1,
  `modelcache.disabled()`); `lifedet cache info|clear` report and clear the memo too.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from lifedet import cachedir
from lifedet.cachedir import CacheWarning, Unusable, enabled

FORMAT = "lifedet-cpd-memo-1"
SUBDIR = "cpds"
VERSIONED = ("lifedet", "numpy", "scipy")
SOURCES = ("tomlsource.py", "distributions.py", "cpds.py", "cpdcache.py")
ROW_TOL = 1e-9  # = cpds.SUM_TOL: the loader's own tolerance for a CPD row
MAX_ENTRY_BYTES = 1 << 26  # CPDs are kilobytes
MAX_ENTRIES = 256  # least recently used entries beyond this are deleted when one is written
_ENTRY = re.compile(r"^[0-9a-f]{24}\.npz$")
_TEMP = re.compile(r"^\.[0-9a-f]{24}\.npz\..+\.npz$")  # atomic_path leftovers

class CpdCacheWarning(CacheWarning):
    """A CPD memo entry was unusable (and rebuilt), or could not be written."""


def entries_dir() -> Path:
    return cachedir.cache_dir() / SUBDIR


def key(specs: dict[str, Any], discretisation: str) -> str:
    """The entry key (hex sha256) of the memoised nodes' specs ({node name: JSON-able data
    that decides its array}) under a discretisation."""
    blob = json.dumps({"format": FORMAT, "nodes": cachedir.canonical_json(specs),
                       "discretisation": discretisation, "versions": cachedir.versions(VERSIONED),
                       "code": cachedir.source_digest(SOURCES)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def entry_path(k: str) -> Path:
    return entries_dir() / f"{k[:24]}.npz"


def problem(what: str, a: np.ndarray, shape: tuple[int, ...]) -> str | None:
    """Why `a` is not a CPD of this shape (last axis the child), or None; `what` names it."""
    if a.dtype != np.float64 or a.shape != shape:
        return f"{what} is {a.dtype} {a.shape}, expected float64 {shape}"
    if not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a > 1):
        return f"{what} holds values that are not probabilities"
    if a.size and np.any(np.abs(a.sum(axis=-1) - 1.0) > ROW_TOL):
        return f"{what} has rows that do not sum to 1 within {ROW_TOL:g}"
    return None


def _read_entry(path: Path, k: str, shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    z = cachedir.open_npz(path, "CPD memo entry", MAX_ENTRY_BYTES)
    with z:
        files = set(z.files)
        for req in ("format", "key", "names"):
            if req not in files:
                raise Unusable(f"not a lifedet CPD memo entry (no '{req}' array)")
        fmt, stored_key, names = z["format"], z["key"], z["names"]
        if fmt.shape != () or str(fmt) != FORMAT:
            raise Unusable(f"format {fmt!r}, expected '{FORMAT}'")
        if stored_key.shape != () or str(stored_key) != k:
            raise Unusable("an entry of other nodes or library versions (key differs)")
        want = sorted(shapes)
        if names.dtype.kind != "U" or names.ndim != 1 or names.tolist() != want:
            raise Unusable(f"names {names.tolist()!r}, expected {want}")
        out = {}
        for i, name in enumerate(want):
            arr = f"cpd_{i}"
            if arr not in files:
                raise Unusable(f"no '{arr}' array")
            a = z[arr]
            why = problem(f"'{arr}' (node '{name}')", a, shapes[name])
            if why:
                raise Unusable(why)
            out[name] = np.ascontiguousarray(a)
    return out


def load(k: str, shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray] | None:
    """{node name: CPD} of the entry with key `k`, whose nodes and array shapes must be
    `shapes`; None if there is none, the memo is off or (with a CpdCacheWarning) unusable."""
    if not enabled():
        return None
    return cachedir.read_entry(entry_path(k), "CPD memo entry", "recomputing",
                               lambda path: _read_entry(path, k, shapes), CpdCacheWarning)


def store(k: str, cpds: dict[str, np.ndarray]) -> Path | None:
    """Write (or replace) the entry with key `k` atomically (nothing if the memo is off, or if
    an array would not pass `load`'s checks); a CpdCacheWarning if impossible."""
    if not enabled():
        return None
    names = sorted(cpds)
    arrays: dict[str, Any] = {"format": np.array(FORMAT), "key": np.array(k),
                              "names": np.array(names, dtype=str)}
    for i, name in enumerate(names):
        a = cpds[name]
        if not isinstance(a, np.ndarray) or problem(name, a, a.shape) is not None:
            return None  # never written: the loader accepted it, the memo would not
        arrays[f"cpd_{i}"] = np.ascontiguousarray(a)
    path = entry_path(k)
    if not cachedir.write_entry(path, arrays, "CPD memo entry", CpdCacheWarning):
        return None
    cachedir.prune(_files(path.parent)[0], path, MAX_ENTRIES)
    return path


# ---------------------------------------------------------------------------------------------
# inspection (lifedet cache info|clear)


def _files(folder: Path) -> tuple[list[Path], list[Path]]:
    return cachedir.entry_files(folder, _ENTRY, _TEMP)


def info() -> dict[str, Any]:
    """The memo's folder, entry count and bytes (for `lifedet cache info`)."""
    folder = entries_dir()
    entries, temps = _files(folder)
    size = 0
    for p in entries:
        with contextlib.suppress(OSError):
            size += p.stat().st_size
    return {"folder": str(folder), "count": len(entries), "bytes": size,
            "temporary_files": len(temps)}


def clear() -> tuple[int, int]:
    """Delete every memo entry (and leftover temporary file), nothing else in the folder;
    returns (files removed, bytes freed)."""
    return cachedir.clear_files(entries_dir(), _ENTRY, _TEMP)
