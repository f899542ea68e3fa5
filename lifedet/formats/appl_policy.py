"""APPL's `.policy` XML (what `pomdpsol` and SARSOP.jl write) onto a lifedet `AlphaVectorPolicy`.

The file: `<Policy>` holding one `<AlphaVector vectorLength=… numObsValue=… [numVectors=…]>`
with `<Vector action=… obsValue=…>` (dense: vectorLength numbers) and/or
`<SparseVector action=… obsValue=…>` (`<Entry>index value</Entry>` children, missing = 0).
APPL writes its values with 6 significant digits.

Two layouts are recognised against the model (`lifedet.formats`):

* **MOMDP** (from `lifedet export --format pomdpx`): vectorLength = the values of `life`
  (hidden classes, plus `terminal`), numObsValue = the volume levels; obsValue is the volume,
  the first n_hidden entries the hidden classes (the terminal entry is dropped: the value there
  is 0 whatever the policy does).
* **flat** (from `lifedet export --format pomdp`): vectorLength = the flat states, numObsValue
  = 1; state s = m·x + j. Beliefs of the flat problem never mix volumes (every observation
  reveals the volume), so each vector is projected onto every volume: row x = entries
  m·x .. m·x + n_hidden − 1.

For two hidden classes the rows that win nowhere on [0, 1] (on the exact upper envelope, tie
rule included: `lifedet.policy.envelope`) are dropped per volume; this changes neither the
action nor the value of the policy at any belief. Rows are kept in file order, so the tie rule
(lowest row) picks the vector APPL lists first.
"""
from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path
from xml.parsers import expat

import numpy as np

from lifedet.errors import InputError
from lifedet.fileio import read_input_bytes
from lifedet.formats import layout
from lifedet.model import Model
from lifedet.policy import AlphaVectorPolicy, assemble, envelope

MAX_BYTES = 512 * 1024**2  # a larger .policy is refused before parsing


@dataclass(frozen=True)
class ApplPolicy:
    source: str
    sha256: str
    model_attr: str  # the <Policy model="…"> attribute: the file APPL solved
    vector_length: int
    num_obs_value: int
    alpha: np.ndarray  # (n, vector_length)
    action: np.ndarray  # (n,)
    obs_value: np.ndarray  # (n,)
    sparse: int  # how many vectors were <SparseVector>


def _int_attr(src: str, attrs: dict, name: str, where: str) -> int:
    v = attrs.get(name)
    if v is None:
        raise InputError(f"{src}: {where}: missing attribute '{name}'")
    try:
        i = int(v.strip())
    except ValueError:
        raise InputError(f"{src}: {where}: attribute '{name}' = '{v}': expected an integer") from None
    if i < 0:
        raise InputError(f"{src}: {where}: attribute '{name}' = {i}: expected a non-negative integer")
    return i


# a character that no decimal number has: APPL writes C's %g ("28.4028", "-1e-05")
_NOT_NUMERIC = re.compile(r"[^0-9eE.+\-\s]")
_NONFINITE = re.compile(r"[-+]?(nan|inf|infinity)", re.IGNORECASE)


def _numbers(src: str, text: str, line: int, where: str) -> np.ndarray:
    """The decimal numbers of `text` (which starts on `line`); anything else — a word, an
    element's leftovers, NaN or infinity, a malformed number — is an InputError naming the
    file, the line and the token (never dropped)."""
    def token_at(pos: int) -> tuple[str, int]:
        start = max(text.rfind(c, 0, pos) for c in " \t\n\r") + 1
        end = min((k for k in (text.find(c, pos) for c in " \t\n\r") if k >= 0), default=len(text))
        return text[start:end], line + text.count("\n", 0, pos)

    m = _NOT_NUMERIC.search(text)
    if m is not None:
        tok, ln = token_at(m.start())
        if _NONFINITE.fullmatch(tok):
            raise InputError(f"{src}:{ln}: {where}: contains NaN or infinite values ('{tok}')")
        raise InputError(f"{src}:{ln}: {where}: '{tok[:40]}' is not a number (expected decimal numbers)")
    toks = text.split()
    try:
        return np.array(toks, dtype=float) if toks else np.zeros(0)
    except ValueError:
        pos = 0
        for t in toks:
            pos = text.index(t, pos)
            try:
                float(t)
            except ValueError:
                raise InputError(f"{src}:{line + text.count(chr(10), 0, pos)}: {where}: '{t[:40]}' "
                                 "is not a number (expected decimal numbers)") from None
            pos += len(t)
        raise


class _Reader:
    """APPL's policy XML read with expat as a stream: every element and every piece of text is
    accounted for with its line (text or an element where APPL writes none is refused, not
    dropped), and the vectors go straight into one array sized, and checked against the memory
    limit, when <AlphaVector> declares vectorLength."""

    def __init__(self, src: str, data: bytes):
        self.src, self.data = src, data
        self.p = expat.ParserCreate()
        self.p.StartElementHandler = self.start
        self.p.EndElementHandler = self.end
        self.p.CharacterDataHandler = self.chars
        self.p.StartDoctypeDeclHandler = self.doctype
        self.stack: list[str] = []
        self.text: list[str] = []
        self.text_line = 0
        self.root: str | None = None
        self.root_model = ""
        self.av_attrs: dict | None = None
        self.n_len = self.n_obs = 0
        self.alpha = np.zeros((0, 0))
        self.rows, self.sparse, self.entry = 0, 0, 0
        self.acts: list[int] = []
        self.obsv: list[int] = []
        self.where = ""

    def fail(self, msg: str, line: int | None = None):
        raise InputError(f"{self.src}:{line or self.p.CurrentLineNumber}: {msg}")

    def doctype(self, *_):
        self.fail("XML with a DOCTYPE/ENTITY declaration is refused (APPL never writes one)")

    def start(self, tag: str, attrs: dict) -> None:
        parent = self.stack[-1] if self.stack else None
        self.stack.append(tag)
        if parent is None:
            self.root = tag
            if tag != "Policy":
                raise InputError(f"{self.src}: expected an APPL policy (root element <Policy>), got <{tag}>")
            self.root_model = attrs.get("model", "")
        elif parent == "Policy":
            if tag != "AlphaVector":
                self.fail(f"<{tag}> inside <Policy>: expected one <AlphaVector>")
            if self.av_attrs is not None:
                self.fail("a second <AlphaVector> in <Policy>: expected one")
            self.av_attrs = attrs
            self.alpha_vector(attrs)
        elif parent == "AlphaVector":
            self.where = f"vector {self.rows + 1} (<{tag}>)"
            if tag not in ("Vector", "SparseVector"):
                raise InputError(f"{self.src}: {self.where}: expected <Vector> or <SparseVector>")
            self.acts.append(_int_attr(self.src, attrs, "action", self.where))
            self.obsv.append(_int_attr(self.src, attrs, "obsValue", self.where))
            self.text, self.text_line = [], self.p.CurrentLineNumber
            self.entry = 0
        elif parent == "SparseVector" and tag == "Entry":
            self.entry += 1
            self.text, self.text_line = [], self.p.CurrentLineNumber
        elif parent == "SparseVector":
            raise InputError(f"{self.src}:{self.p.CurrentLineNumber}: {self.where}, child {self.entry + 1}: "
                             f"expected <Entry>, got <{tag}>")
        else:
            self.fail(f"{self.where}: an element <{tag}> inside <{parent}>, where APPL writes only "
                      "numbers: refused (a policy's values are never guessed around it)")

    def alpha_vector(self, attrs: dict) -> None:
        from lifedet.fileio import refuse_claim

        self.n_len = _int_attr(self.src, attrs, "vectorLength", "<AlphaVector>")
        self.n_obs = _int_attr(self.src, attrs, "numObsValue", "<AlphaVector>")
        if self.n_len == 0 or self.n_obs == 0:
            raise InputError(f"{self.src}: <AlphaVector>: vectorLength and numObsValue must be positive")
        # at most this many vectors: the array is sized (and its memory checked) once, here
        cap = self.data.count(b"<Vector") + self.data.count(b"<SparseVector")
        refuse_claim(f"{self.src}:{self.p.CurrentLineNumber}", "APPL .policy file",
                     f'<AlphaVector vectorLength="{self.n_len:,}"> for up to {cap:,} vectors',
                     len(self.data) + 16.0 * self.n_len * cap)
        self.alpha = np.zeros((cap, self.n_len))

    def chars(self, data: str) -> None:
        tag = self.stack[-1] if self.stack else None
        if tag in ("Vector", "Entry"):
            if not self.text:
                self.text_line = self.p.CurrentLineNumber
            self.text.append(data)
        elif data.strip():
            where = f"{self.where}: " if tag == "SparseVector" else ""
            self.fail(f"{where}text '{data.strip()[:40]}' inside <{tag}>, where APPL writes none: refused")

    def end(self, tag: str) -> None:
        self.stack.pop()
        if tag == "Vector":
            v = _numbers(self.src, "".join(self.text), self.text_line, f"{self.where}, values")
            if len(v) != self.n_len:
                raise InputError(f"{self.src}: {self.where}: {len(v)} values, expected vectorLength = {self.n_len}")
            self.alpha[self.rows] = v
            self.close_vector()
        elif tag == "SparseVector":
            self.sparse += 1
            self.close_vector()
        elif tag == "Entry":
            text = "".join(self.text)
            parts = text.split()
            bad = f"{self.src}:{self.text_line}: {self.where}, entry {self.entry}: expected 'index value', got '{text.strip()[:40]}'"
            if len(parts) != 2 or not parts[0].isdigit():
                raise InputError(bad)
            val = _numbers(self.src, parts[1], self.text_line, f"{self.where}, entry {self.entry}")
            k = int(parts[0])
            if not 0 <= k < self.n_len:
                raise InputError(f"{self.src}: {self.where}, entry {self.entry}: index {k} outside "
                                 f"0..{self.n_len - 1} (vectorLength)")
            self.alpha[self.rows, k] = val[0]

    def close_vector(self) -> None:
        o = self.obsv[-1]
        if o >= self.n_obs:
            raise InputError(f"{self.src}: {self.where}: obsValue {o} outside 0..{self.n_obs - 1} (numObsValue)")
        self.rows += 1

    def parse(self) -> None:
        try:
            self.p.Parse(self.data, True)
        except expat.ExpatError as e:
            raise InputError(f"{self.src}:{e.lineno}: not well-formed XML (column {e.offset}): "
                             f"{expat.ErrorString(e.code)}: line {e.lineno}, column {e.offset}") from None


def read_policy(path: str | Path) -> ApplPolicy:
    """Parse an APPL `.policy` file; every defect names the file, the vector and the field (and
    the line where the file has one)."""
    src = str(path)
    data = read_input_bytes(src, "APPL .policy file", MAX_BYTES)
    nul = data.find(b"\x00")
    if nul >= 0:
        raise InputError(f"{src}: binary data (a NUL byte at offset {nul}), expected APPL's XML policy")
    if b"<!ENTITY" in data or b"<!DOCTYPE" in data:
        raise InputError(f"{src}: XML with a DOCTYPE/ENTITY declaration is refused (APPL never writes one)")
    digest = hashlib.sha256(data).hexdigest()
    r = _Reader(src, data)
    r.parse()
    if r.av_attrs is None:
        raise InputError(f"{src}: expected one <AlphaVector> element in <Policy>, found 0")
    if not r.rows:
        raise InputError(f"{src}: <AlphaVector> holds no vectors")
    nv = r.av_attrs.get("numVectors")
    if nv is not None and nv.strip().isdigit() and int(nv) != r.rows:
        raise InputError(f"{src}: <AlphaVector>: numVectors = {nv} but {r.rows} vectors are present (truncated?)")
    alpha = r.alpha[:r.rows] if r.rows == len(r.alpha) else r.alpha[:r.rows].copy()
    return ApplPolicy(source=src, sha256=digest, model_attr=r.root_model, vector_length=r.n_len,
                      num_obs_value=r.n_obs, alpha=alpha, action=np.array(r.acts, dtype=np.int64),
                      obs_value=np.array(r.obsv, dtype=np.int64), sparse=r.sparse)


def from_file_states(ap: ApplPolicy, n_states: int, hidden: np.ndarray, per_volume: int) -> ApplPolicy:
    """A policy of a `.pomdp` file (vectors over the file's states, in its order) re-indexed to
    lifedet's layout of the tabular model made from it: the hidden states in file order, then
    the terminal entry (0; absorbing states are worth 0 under any policy)."""
    if ap.vector_length != n_states or ap.num_obs_value != 1:
        raise InputError(f"{ap.source}: <AlphaVector vectorLength=\"{ap.vector_length}\" numObsValue="
                         f"\"{ap.num_obs_value}\">: expected vectorLength {n_states} (the .pomdp file's "
                         "states) and numObsValue 1")
    alpha = np.zeros((len(ap.alpha), per_volume))
    alpha[:, :len(hidden)] = ap.alpha[:, hidden]
    return ApplPolicy(source=ap.source, sha256=ap.sha256, model_attr=ap.model_attr,
                      vector_length=per_volume, num_obs_value=1, alpha=alpha, action=ap.action,
                      obs_value=ap.obs_value, sparse=ap.sparse)


def form_of(ap: ApplPolicy, model: Model) -> str:
    """'momdp' or 'flat': which export of `model` the policy's sizes fit."""
    L = layout(model)
    if ap.vector_length == L.per_volume and ap.num_obs_value == L.n_volumes:
        return "momdp"
    if ap.vector_length == L.n_states and ap.num_obs_value == 1:
        return "flat"
    raise InputError(
        f"{ap.source}: <AlphaVector vectorLength=\"{ap.vector_length}\" numObsValue=\"{ap.num_obs_value}\">"
        f" fits neither export of the model '{model.name}': expected vectorLength {L.per_volume} and "
        f"numObsValue {L.n_volumes} (the .pomdpx MOMDP) or vectorLength {L.n_states} and numObsValue 1 "
        "(the flat .pomdp). A policy for another model, or another --mission / --lambda?")


def to_rows(ap: ApplPolicy, model: Model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, str]:
    """(alpha, action, volume, source vector index) rows on the model, and the form."""
    form = form_of(ap, model)
    bad = np.flatnonzero(ap.action >= model.n_actions)
    if len(bad):
        i = int(bad[0])
        raise InputError(f"{ap.source}: vector {i + 1}: attribute 'action' = {int(ap.action[i])} outside "
                         f"0..{model.n_actions - 1} (the model's {model.n_actions} actions: "
                         f"{', '.join(model.action_names)})")
    L = layout(model)
    ny = model.n_hidden
    n = len(ap.alpha)
    if form == "momdp":
        return ap.alpha[:, :ny].copy(), ap.action.copy(), ap.obs_value.copy(), np.arange(n), form
    X, m = L.n_volumes, L.per_volume
    cube = ap.alpha.reshape(n, X, m)[:, :, :ny]  # (n, X, ny)
    alpha = cube.transpose(1, 0, 2).reshape(X * n, ny)  # volume-major, file order within a volume
    volume = np.repeat(np.arange(X), n)
    return alpha, np.tile(ap.action, X), volume, np.tile(np.arange(n), X), form


def import_policy(ap: ApplPolicy, model: Model, *, mission_toml: str, solver: dict) -> tuple[AlphaVectorPolicy, dict]:
    """The lifedet policy of an APPL policy on `model`, and what the import did (for metadata).

    Rows are pruned to the exact winners per volume (two hidden classes); a winning row whose
    action is infeasible at its volume, or a volume without vectors, is an InputError."""
    alpha, action, volume, src_idx, form = to_rows(ap, model)
    order = np.argsort(volume, kind="stable")
    alpha, action, volume, src_idx = alpha[order], action[order], volume[order], src_idx[order]
    start = np.searchsorted(volume, np.arange(model.n_volumes + 1), side="left")
    keep = []
    for x in range(model.n_volumes):
        rows = np.arange(start[x], start[x + 1])
        if len(rows) == 0:
            raise InputError(f"{ap.source}: no vector for volume level {x} (obsValue "
                             f"{x if form == 'momdp' else 0}): every level needs at least one")
        if model.n_hidden == 2:
            _, prow, orow = envelope(alpha, rows)
            rows = np.unique(np.concatenate([prow, orow]))
        infeasible = rows[~model.feasible[action[rows], x]]
        if len(infeasible):
            r = int(infeasible[0])
            raise InputError(f"{ap.source}: vector {int(src_idx[r]) + 1}: attribute 'action' = "
                             f"{int(action[r])} ('{model.action_names[action[r]]}') is infeasible at "
                             f"volume {x} and the policy would take it there")
        keep.append(rows)
    kept = np.concatenate(keep)
    info = {"form": form, "vectors_read": int(len(ap.alpha)), "sparse_vectors": ap.sparse,
            "rows_kept": int(len(kept)), "model_attribute": ap.model_attr}
    pol = assemble(alpha[kept], action[kept], volume[kept], model=model, mission_toml=mission_toml,
                   solver=solver)
    return pol, info


def values_at_prior(policy: AlphaVectorPolicy, model: Model) -> np.ndarray:
    """The policy's vector value max α·prior at every volume level (its claimed lower bound)."""
    return np.array([float(policy.value(x, model.prior[None, :])[0]) for x in range(model.n_volumes)])


ROUNDING = 5e-6  # APPL writes 6 significant digits: a value's relative rounding


def _probe_beliefs(model: Model) -> np.ndarray:
    """Beliefs (rows) the mismatch check looks at: for two classes a grid of 201 points and
    the prior, else the corners, the prior, the centre and the midpoints of the edges."""
    ny = model.n_hidden
    if ny == 2:
        b = np.linspace(0.0, 1.0, 201)
        return np.vstack([np.c_[1 - b, b], model.prior[None, :]])
    eye = np.eye(ny)
    mids = [(eye[i] + eye[j]) / 2 for i in range(ny) for j in range(i + 1, ny)]
    return np.vstack([eye, model.prior[None, :], np.full((1, ny), 1.0 / ny), *mids])


def model_mismatch(policy: AlphaVectorPolicy, model: Model, rel_tol: float = ROUNDING) -> dict | None:
    """Evidence that the vectors were computed for another model (another λ, other rewards or
    dynamics), or None when nothing says so.

    Why this check: every vector a solver of *this* model writes (SARSOP's lower bound, a
    point-based backup, a plan's value) is the value of some conditional plan in this model,
    so at every belief b, α·b ≤ V*(b) ≤ FIB(b), the fast informed bound
    (`lifedet.solvers.bounds.fast_informed_bound`, an upper bound valid at every belief,
    computed from the model alone in milliseconds). A vector above FIB by more than APPL's
    6-digit rounding is therefore no lower bound on this model's value: it was computed for
    different rewards or dynamics. A check at the start belief only, or against a blind lower
    bound, catches less: a set that is merely too low is also what a weak or early-stopped
    solver honestly writes, so it is not flagged. Measured on the default mission: the λ = 0.935
    policy exceeds the λ = 0.72 model's FIB by 0.21 (and the λ = 0.72 policy the λ = 0.7 and 0.75
    models' by 0.0027 and 0.0099); a policy of the model itself by 0. Looked at on a belief grid
    at every volume level (`_probe_beliefs`)."""
    from lifedet.solvers.bounds import fast_informed_bound

    Q = fast_informed_bound(model)  # (A, X, n_y)
    B = _probe_beliefs(model)
    worst, levels = None, 0
    for x in range(model.n_volumes):
        rows = policy.alpha[policy.start[x]:policy.start[x + 1]]
        v = (rows @ B.T).max(axis=0)
        fib = (Q[:, x, :] @ B.T).max(axis=0)
        excess = v - fib
        i = int(np.argmax(excess))
        tol = rel_tol * max(float(np.abs(rows).max()), float(np.abs(fib).max()), 1e-300)
        if excess[i] > tol:
            levels += 1
            if worst is None or excess[i] > worst["excess"]:
                worst = {"volume": x, "belief": B[i].tolist(), "value": float(v[i]),
                         "upper_bound": float(fib[i]), "excess": float(excess[i])}
    return None if worst is None else {**worst, "levels": levels}
