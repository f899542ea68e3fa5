"""DIR of one study: the manifest (study.json), the rows as they arrive (rows.jsonl, rows.csv),
the nominal row (nominal.json), and resuming.

Every file is read through the guarded reader (`lifedet.fileio.read_input_text`: regular
files only, with a size bound, so a FIFO or /dev/zero is refused, never waited on), the
manifest is checked field by field (a bad one is an `InputError` naming the file and the
field), and rows are used only if their digest matches the study (`rows.parse`). Writes are
atomic or whole appended lines; a folder that cannot be written is an `InputError`.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from lifedet import jsonsafe
from lifedet.errors import InputError
from lifedet.experiments.study import rows as R
from lifedet.experiments.study.draws import MAX_DRAWS, StudyInputs
from lifedet.experiments.study.rows import NOMINAL, DrawRow
from lifedet.fileio import InputFileError, read_input_text, write_text

STUDY_SCHEMA = "lifedet-study/1"
STUDY_VERSION = "1"  # part of a study's identity: bump when a row's meaning changes
MANIFEST, ROWS_JSONL, ROWS_CSV, NOMINAL_JSON = "study.json", "rows.jsonl", "rows.csv", "nominal.json"
SUMMARY_JSON, SUMMARY_TXT = "summary.json", "summary.txt"
FIG_RATES, FIG_FAILURES = "fnr-fpr.svg", "property-failures.svg"
FILES = (MANIFEST, ROWS_JSONL, ROWS_CSV, NOMINAL_JSON, SUMMARY_JSON, SUMMARY_TXT, FIG_RATES, FIG_FAILURES)

MANIFEST_BYTES = 1 << 20  # ids, the uncertainty table and paths: kilobytes
ROW_BYTES, PROPERTY_BYTES = 8 << 10, 1 << 10  # a row is ~1.6 kB + ~0.2 kB per property


def rows_limit(draws: int, properties: int) -> int:
    """The most bytes rows.jsonl of a study may hold: its rows at several times their size."""
    return (draws + 1) * (ROW_BYTES + PROPERTY_BYTES * properties)


def identity(inp: StudyInputs) -> dict[str, Any]:
    """What makes two runs the same study (a resumed study must match it exactly; file paths
    are not part of it, so a study folder may move and its policy be copied)."""
    from lifedet import mission as M
    from lifedet.experiments.plan import policy_hash
    from lifedet.simulate import SIM_VERSION

    mission = M.loads(inp.mission_text, source=inp.source)
    cfg = asdict(inp.config)
    cfg.pop("draws")
    assert mission.uncertainty is not None  # inputs() checked it
    return {"schema": STUDY_SCHEMA, "version": STUDY_VERSION, "sim_version": SIM_VERSION,
            "policy_hash": policy_hash(inp.policy), "mission": mission.name,
            "model_fingerprint": inp.policy.model_fingerprint,
            "uncertainty": mission.uncertainty.to_dict(),
            "network_sha256": _network_digest(mission),
            "specs_identity": None if inp.verifier is None else inp.verifier.identity(),
            "properties": [] if inp.verifier is None else list(inp.verifier.ids),
            "config": cfg}


def _network_digest(mission: Any) -> str:
    """The nominal CPDs the draws start from (a study of another network is another study)."""
    h = hashlib.sha256()
    for n in mission.nodes.values():
        h.update(f"{n.name};{n.parents};{n.cpd.shape};".encode())
        h.update(np.ascontiguousarray(n.cpd, dtype=np.float64).tobytes())
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# the manifest, checked field by field


def _shown(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "null"
    if isinstance(v, (int, float, str)):
        return repr(v)
    return "an object" if isinstance(v, dict) else "a list" if isinstance(v, list) else type(v).__name__


class _Fields:
    """Reads the fields of one JSON object of `path`; a bad one is one line naming both."""

    _MISSING = object()

    def __init__(self, path: Path, data: object, prefix: str = ""):
        self.path, self.data, self.prefix = path, data, prefix

    def fail(self, name: str, expected: str, got: object = _MISSING) -> InputError:
        shown = "nothing (the field is missing)" if got is self._MISSING else _shown(got)
        return InputError(f"{self.path}: field '{self.prefix}{name}': expected {expected}, got {shown}")

    def get(self, name: str, expected: str, ok) -> Any:
        assert isinstance(self.data, dict)
        v = self.data.get(name, self._MISSING)
        if v is self._MISSING or not ok(v):
            raise self.fail(name, expected, v)
        return v

    def obj(self, name: str, what: str) -> _Fields:
        return _Fields(self.path, self.get(name, f"an object ({what})", lambda v: isinstance(v, dict)),
                       f"{self.prefix}{name}.")


def _is_int(lo: int, hi: int | None = None):
    return lambda v: (isinstance(v, int) and not isinstance(v, bool) and v >= lo
                      and (hi is None or v <= hi))


def _is_str(v: object) -> bool:
    return isinstance(v, str)


def check_manifest(path: Path, data: object) -> dict[str, Any]:
    """`data` if it is a study manifest whose fields have the types every reader relies on."""
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object (a {STUDY_SCHEMA} manifest), got {_shown(data)}")
    top = _Fields(path, data)
    ident = top.obj("identity", "the study's identity")
    if not isinstance(data["identity"].get("schema"), str) or data["identity"]["schema"] != STUDY_SCHEMA:
        raise InputError(f"{path}: not a {STUDY_SCHEMA} manifest (field 'identity.schema' is "
                         f"{_shown(data['identity'].get('schema', None))})")
    top.get("draws", f"an integer in [1, {MAX_DRAWS}]", _is_int(1, MAX_DRAWS))
    top.get("policy", "a string (the policy file)", _is_str)
    top.get("specs", "a string or null (the spec files)", lambda v: v is None or isinstance(v, str))
    for name in ("version", "sim_version", "policy_hash", "mission", "model_fingerprint", "network_sha256"):
        ident.get(name, "a string", _is_str)
    ident.get("specs_identity", "a string or null", lambda v: v is None or isinstance(v, str))
    ident.get("properties", "a list of property ids (strings)",
              lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v))
    unc = ident.obj("uncertainty", "the mission's [uncertainty] table")
    unc.get("description", "a string", _is_str)
    cfg = ident.obj("config", "what each draw computes")
    for name, lo in (("seed", 0), ("episodes", 1), ("steps", 1)):
        cfg.get(name, f"an integer ≥ {lo}", _is_int(lo))
    cfg.get("resolve", "true or false", lambda v: isinstance(v, bool))
    return data


# ---------------------------------------------------------------------------------------------
# rows


def read_rows(path: str | Path, key: str, limit: int) -> list[DrawRow]:
    """The usable rows of a rows file of the study `key` (`rows.study_key`), one per draw (the
    first kept), sorted. A line that is not a row of this study — cut short by a crash, edited
    by hand, from another study — is left out with one `StudyRowWarning` for the file: the
    study computes that draw again on --resume. A missing file has no rows; a file that is not
    a regular file of at most `limit` bytes is an `InputError`."""
    try:
        text = read_input_text(path, "study rows file", limit)
    except InputFileError as e:
        if e.reason == "file not found":
            return []
        raise
    rows: dict[int, DrawRow] = {}
    bad: list[str] = []
    for k, ln in enumerate(text.splitlines(), 1):
        if not ln.strip():
            continue
        try:
            r = R.parse(ln, key)
        except R.RowError as e:
            bad.append(f"line {k}: {e}")
            continue
        rows.setdefault(r.draw, r)
    if bad:
        shown = "; ".join(bad[:5]) + (f"; and {len(bad) - 5} more" if len(bad) > 5 else "")
        warnings.warn(f"{path}: {len(bad)} line{'s' if len(bad) > 1 else ''} not used ({shown}); "
                      "--resume computes those draws again", R.StudyRowWarning, stacklevel=2)
    return [rows[k] for k in sorted(rows)]


class StudyFolder:
    """DIR of one study: the manifest, the rows as they arrive, the nominal row, the outputs."""

    def __init__(self, out: str | Path):
        self.out = Path(out)
        if self.out.exists() and not self.out.is_dir():
            raise InputError(f"output folder {self.out}: exists and is not a folder")

    def path(self, name: str) -> Path:
        return self.out / name

    def manifest(self) -> dict[str, Any] | None:
        """The checked manifest, or None if the folder holds none."""
        p = self.path(MANIFEST)
        try:
            text = read_input_text(p, "study manifest", MANIFEST_BYTES)
        except InputFileError as e:
            if e.reason == "file not found":
                return None
            raise
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(f"{p}: not a study manifest ({e})") from None
        return check_manifest(p, data)

    # -- rows of a study whose manifest is `man`

    def rows(self, man: dict[str, Any]) -> list[DrawRow]:
        """The usable rows of draws 0 .. draws − 1."""
        ident = man["identity"]
        got = read_rows(self.path(ROWS_JSONL), R.study_key(ident),
                        rows_limit(man["draws"], len(ident["properties"])))
        return [r for r in got if 0 <= r.draw < man["draws"]]

    def nominal(self, man: dict[str, Any]) -> DrawRow | None:
        ident = man["identity"]
        got = read_rows(self.path(NOMINAL_JSON), R.study_key(ident), rows_limit(1, len(ident["properties"])))
        return got[0] if got and got[0].draw == NOMINAL else None

    # -- writing

    @contextlib.contextmanager
    def writing(self, what: str) -> Iterator[None]:
        """An OSError while writing (a read-only folder, a full disk) as an `InputError`."""
        try:
            yield
        except OSError as e:
            raise InputError(f"{self.out}: cannot write {what} ({e.strerror or e})") from None

    def write(self, name: str, text: str) -> None:
        with self.writing(name):
            write_text(self.path(name), text)

    def start(self, manifest: dict[str, Any], resume: bool) -> tuple[list[DrawRow], DrawRow | None]:
        """Prepare the folder for `manifest` ({"identity", "draws", "policy"}); returns the rows
        and the nominal row already there (resume). Everything is checked before the folder is
        created or a file in it replaced."""
        ident, draws = manifest["identity"], manifest["draws"]
        resolve = ident["config"]["resolve"]
        old = self.manifest()
        if old is not None and not resume:
            raise InputError(f"{self.out}: already holds a study (resume it with --resume, or "
                             "choose another --out)")
        if old is None and resume and self.out.exists() and any(self.out.iterdir()):
            raise InputError(f"{self.out}: --resume: no study manifest ({MANIFEST}) in this folder")
        if old is not None and old["identity"] != ident:
            diff = sorted(k for k in set(old["identity"]) | set(ident)
                          if old["identity"].get(k) != ident.get(k))
            raise InputError(f"{self.out}: --resume: the folder holds another study (differs in: "
                             f"{', '.join(diff)})")
        if old is not None and draws < old["draws"]:
            raise InputError(f"{self.out}: --resume: --draws {draws} is below the study's {old['draws']}")
        rows = self.rows(manifest) if old else []
        nominal = self.nominal(manifest) if old else None
        with self.writing("the study folder"):
            self.out.mkdir(parents=True, exist_ok=True)
        self.write(MANIFEST, jsonsafe.dumps(manifest, indent=1, sort_keys=True) + "\n")
        self.rewrite(rows, ident, resolve)  # drops unusable lines, rebuilds the CSV
        return rows, nominal

    def rewrite(self, rows: Sequence[DrawRow], ident: dict[str, Any], resolve: bool) -> None:
        rows = sorted(rows, key=lambda r: r.draw)
        key = R.study_key(ident)
        self.write(ROWS_JSONL, "".join(R.line(r, key) for r in rows))
        self.write(ROWS_CSV, R.csv_text(rows, ident["properties"], resolve))

    def append(self, row: DrawRow, ident: dict[str, Any], resolve: bool) -> None:
        """One row, appended whole to both files and flushed to disk."""
        key = R.study_key(ident)
        if row.draw == NOMINAL:
            self.write(NOMINAL_JSON, R.line(row, key))
            return
        for name, text in ((ROWS_JSONL, R.line(row, key)),
                           (ROWS_CSV, R.csv_text([row], ident["properties"], resolve, header=False))):
            with self.writing(name), open(self.path(name), "a", encoding="utf-8", newline="") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
