"""The compiled-model cache: what `build_model` costs, computed once per mission and kept on disk.

Building a bayesnet model is cheap except for one step: the exact pgmpy inference of the
instrument likelihoods (`lifedet.bayesnet.instrument_likelihoods`, ~2 s with pgmpy's import).
An entry therefore holds those tables and the fingerprint of the whole model built with them;
every other array (feasibility, kernel, rewards) is recomputed from the mission in
milliseconds, so the entry is small, its format does not follow `Model`'s fields, and a hit is
checked end to end: the model assembled from the entry must have the recorded fingerprint.

* **Key**: sha256 over the canonical parsed mission (JSON of `tomllib.loads(mission.text)`:
  the effective mission with every override written in, comments and layout ignored), the
  compiled network the likelihoods are a function of (nodes, parents, CPD arrays, prior,
  instruments: so a `Mission` edited in memory never meets a stale entry), the versions of
  lifedet, numpy, scipy, pgmpy and networkx (`importlib.metadata`, nothing imported), and a
  digest of the lifedet sources that compute the entry (an editable install changes code
  without changing its version).
* **Folder**: `$LIFEDET_CACHE_DIR/models`, else `platformdirs.user_cache_dir("lifedet")/models`
  (`lifedet.cachedir`). `lifedet cache info|clear`.
* **Entries** are `.npz` files read with `allow_pickle=False` and written atomically
  (`lifedet.fileio.atomic_path`), so concurrent commands never see half an entry.
* **Trust**: an entry that cannot be read, is not ours, has another key, tables of the wrong
  shape or values, or yields a model whose fingerprint differs from the recorded one is never
  used: a `ModelCacheWarning` says so, the model is rebuilt and the entry replaced.
* **Off switch**: `--no-cache` on every command, `LIFEDET_NO_CACHE=1`, `build_model(...,
  cache=False)`, or the `disabled()` context (a context variable: scoped, thread- and
  task-local, no global flag to restore).

Tabular missions compile without inference and are never cached; a call that passes
`likelihoods=` (λ sweeps, experiment workers) does not touch the cache either.

Beside it, in `cpds/` of the same folder and under the same switches, the CPD memo
(`lifedet.cpdcache`) keeps the discretised Beta/Gaussian CPDs that loading a mission computes
with scipy.special, so that a warm command imports no scipy at all; `lifedet cache info|clear`
report and clear both.
"""
from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import time
import tomllib
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

# the folder and the off switch live in lifedet.cachedir (layer 0), shared with the CPD memo
# (lifedet.cpdcache), and are re-exported: modelcache.disabled(), .enabled(), .cache_dir(), ...
from lifedet import cachedir, cpdcache
from lifedet.cachedir import ENV_DIR, ENV_OFF, CacheWarning, Unusable, cache_dir, disabled, enabled  # noqa: F401

if TYPE_CHECKING:  # pragma: no cover
    from lifedet.mission import Mission
    from lifedet.model import Model

FORMAT = "lifedet-model-cache-1"
SUBDIR = "models"
VERSIONED = ("lifedet", "numpy", "scipy", "pgmpy", "networkx")
# the sources whose code decides what an entry holds (likelihoods) or what it is checked
# against (the model and its fingerprint)
SOURCES = ("tomlsource.py", "distributions.py", "cpds.py", "mission.py", "bayesnet.py", "kernel.py",
           "model.py", "modelcache.py")
MAX_ENTRY_BYTES = 1 << 30
MAX_ENTRIES = 256  # least recently used entries beyond this are deleted when one is written
_ENTRY = re.compile(r"^[a-z0-9_-]{0,40}-[0-9a-f]{24}\.npz$")
_TEMP = re.compile(r"^\.[a-z0-9_-]{0,40}-[0-9a-f]{24}\.npz\..+\.npz$")  # atomic_path leftovers


class ModelCacheWarning(CacheWarning):
    """A cache entry was unusable (and rebuilt), or the cache could not be written."""


# ---------------------------------------------------------------------------------------------
# folder


def entries_dir() -> Path:
    return cache_dir() / SUBDIR


# ---------------------------------------------------------------------------------------------
# key


@functools.lru_cache(maxsize=1)
def versions() -> dict[str, str]:
    """Installed versions of lifedet and of the libraries the compiled numbers depend on."""
    return cachedir.versions(VERSIONED)


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """sha256 over the lifedet sources that compute an entry or check it."""
    return cachedir.source_digest(SOURCES)


def canonical_mission(mission: "Mission") -> str:
    """The parsed mission as canonical JSON: equal for files that differ only in comments,
    layout, key order or quoting; floats written exactly (repr round-trips)."""
    return cachedir.canonical_json(tomllib.loads(mission.text))


def _network_digest(mission: "Mission") -> str:
    """sha256 over what `instrument_likelihoods` reads from the Mission object itself."""
    h = hashlib.sha256()

    def put(*parts: Any) -> None:
        for p in parts:
            if isinstance(p, np.ndarray):
                a = np.ascontiguousarray(p, dtype=np.float64)
                h.update(f"a{a.shape}".encode() + a.tobytes())
            else:
                h.update(json.dumps(p).encode())
            h.update(b";")

    put(mission.kind, mission.hidden_node, list(mission.hidden_states), mission.prior)
    for name, n in mission.nodes.items():
        put(name, list(n.parents), int(n.card), n.cpd)
    for i in mission.instruments:
        put(i.name, list(i.observes))
    return h.hexdigest()


def key(mission: "Mission") -> str:
    """The entry key of a mission (hex sha256)."""
    blob = json.dumps({"format": FORMAT, "mission": canonical_mission(mission),
                       "network": _network_digest(mission), "versions": versions(),
                       "code": code_digest()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9_-]+", "-", name.lower()).strip("-")[:40]


def entry_path(mission: "Mission", k: str | None = None) -> Path:
    """Where the mission's entry lives (whether or not it exists)."""
    k = key(mission) if k is None else k
    return entries_dir() / f"{_slug(mission.name)}-{k[:24]}.npz"


# ---------------------------------------------------------------------------------------------
# read, write, build


def _warn(message: str) -> None:
    warnings.warn(message, ModelCacheWarning, stacklevel=3)


def _read_entry(path: Path, k: str, mission: "Mission") -> tuple[tuple[np.ndarray, ...], str]:
    from lifedet.bayesnet import outcome_cards

    z = cachedir.open_npz(path, "model cache entry", MAX_ENTRY_BYTES)
    with z:
        names = set(z.files)
        for req in ("format", "key", "fingerprint", "n_tables"):
            if req not in names:
                raise Unusable(f"not a lifedet cache entry (no '{req}' array)")
        fmt, stored_key, fp, n = (z[req] for req in ("format", "key", "fingerprint", "n_tables"))
        if fmt.shape != () or str(fmt) != FORMAT:
            raise Unusable(f"format {fmt!r}, expected '{FORMAT}'")
        if stored_key.shape != () or str(stored_key) != k:
            raise Unusable("an entry of another mission or library version (key differs)")
        if fp.shape != () or fp.dtype.kind != "U" or not re.fullmatch(r"[0-9a-f]{64}", str(fp)):
            raise Unusable("no valid model fingerprint")
        ni = len(mission.instruments)
        if n.shape != () or n.dtype.kind not in "iu" or int(n) != ni:
            raise Unusable(f"{n!r} likelihood tables, the mission has {ni} instruments")
        tables = []
        for i in range(ni):
            name = f"likelihood_{i}"
            if name not in names:
                raise Unusable(f"no '{name}' array")
            t = z[name]
            want = (int(np.prod(outcome_cards(mission, i))), len(mission.hidden_states))
            if t.dtype != np.float64 or t.shape != want:
                raise Unusable(f"'{name}' is {t.dtype} {t.shape}, expected float64 {want}")
            if not (np.all(np.isfinite(t)) and np.all(t >= 0)):
                raise Unusable(f"'{name}' holds values that are not probabilities")
            tables.append(np.ascontiguousarray(t))
    return tuple(tables), str(fp)


def load(mission: "Mission", k: str | None = None) -> tuple[tuple[np.ndarray, ...], str] | None:
    """(likelihood tables, recorded model fingerprint) of the mission's entry; None if there is
    none, or (with a ModelCacheWarning) if it is unusable."""
    k = key(mission) if k is None else k
    return cachedir.read_entry(entry_path(mission, k), "model cache entry", "rebuilding",
                               lambda path: _read_entry(path, k, mission), ModelCacheWarning)


def store(mission: "Mission", likelihoods: tuple[np.ndarray, ...], fingerprint: str,
          k: str | None = None) -> Path | None:
    """Write (or replace) the mission's entry atomically; a ModelCacheWarning if impossible."""
    k = key(mission) if k is None else k
    path = entry_path(mission, k)
    arrays: dict[str, Any] = {
        "format": np.array(FORMAT), "key": np.array(k), "fingerprint": np.array(fingerprint),
        "n_tables": np.array(len(likelihoods), dtype=np.int64),
        "mission": np.array(mission.name), "versions": np.array(json.dumps(versions())),
        "created": np.array(time.strftime("%Y-%m-%dT%H:%M:%S%z")),
    }
    for i, t in enumerate(likelihoods):
        arrays[f"likelihood_{i}"] = np.ascontiguousarray(t, dtype=np.float64)
    if not cachedir.write_entry(path, arrays, "model cache entry", ModelCacheWarning):
        return None
    _prune(path.parent, keep=path)
    return path


def _prune(folder: Path, keep: Path) -> None:
    """Delete the least recently used entries beyond MAX_ENTRIES (each λ or rate given on a
    command line is an entry of its own; a library upgrade orphans the old ones)."""
    cachedir.prune(_files(folder)[0], keep, MAX_ENTRIES)


def cached_model(mission: "Mission", assemble: Callable[["Mission", tuple[np.ndarray, ...]], "Model"]) -> "Model":
    """The mission's model through the cache: `assemble(mission, likelihoods)` with the tables
    of a valid entry, else with freshly inferred ones (then stored)."""
    try:
        k = key(mission)
    except (tomllib.TOMLDecodeError, TypeError, ValueError):  # text not TOML: build, do not cache
        k = None
    if k is not None:
        hit = load(mission, k)
        if hit is not None:
            tables, fp = hit
            model = assemble(mission, tables)
            if model.fingerprint == fp:
                return model
            _warn(f"model cache entry {entry_path(mission, k)} gives a model with fingerprint "
                  f"{model.fingerprint[:16]}…, the entry records {fp[:16]}…; rebuilding it")
    from lifedet.bayesnet import instrument_likelihoods

    tables = instrument_likelihoods(mission)
    model = assemble(mission, tables)
    if k is not None:
        store(mission, tables, model.fingerprint, k)
    return model


# ---------------------------------------------------------------------------------------------
# inspection (lifedet cache info|clear)


def _files(folder: Path) -> tuple[list[Path], list[Path]]:
    return cachedir.entry_files(folder, _ENTRY, _TEMP)


def _describe(path: Path) -> dict[str, Any]:
    out: dict[str, Any] = {"file": path.name}
    try:
        st = path.stat()
        out["bytes"] = st.st_size
        out["modified"] = time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(st.st_mtime))
        with cachedir.open_npz(path, "model cache entry", MAX_ENTRY_BYTES) as z:
            if str(z["format"]) != FORMAT:
                raise ValueError(f"format {str(z['format'])!r}")
            out["mission"] = str(z["mission"])
            out["fingerprint"] = str(z["fingerprint"])
            out["versions"] = json.loads(str(z["versions"]))
            out["tables"] = int(z["n_tables"])
            out["readable"] = True
    except Exception as e:  # report, never fail: `info` is how a user finds a bad entry
        out["readable"] = False
        out["problem"] = f"{type(e).__name__}: {e}"
    return out


def info() -> dict[str, Any]:
    """The cache folder, whether the cache is on, and every entry (for `lifedet cache info`)."""
    folder = entries_dir()
    entries, temps = _files(folder)
    described = [_describe(p) for p in entries]
    return {
        "folder": str(folder),
        "from": ENV_DIR if os.environ.get(ENV_DIR, "") else "platformdirs.user_cache_dir",
        "enabled": enabled(),
        "versions": versions(),
        "entries": described,
        "count": len(described),
        "bytes": sum(d.get("bytes", 0) for d in described),
        "temporary_files": len(temps),
        "cpds": cpdcache.info(),  # the CPD memo beside the models (count, bytes, folder)
    }


def clear() -> tuple[int, int]:
    """Delete every entry (and leftover temporary file) of the models folder, nothing else in
    it; returns (files removed, bytes freed). The CPD memo: `cpdcache.clear()`."""
    return cachedir.clear_files(entries_dir(), _ENTRY, _TEMP)
