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
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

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


def _int_attr(src: str, el: ET.Element, name: str, where: str) -> int:
    v = el.get(name)
    if v is None:
        raise InputError(f"{src}: {where}: missing attribute '{name}'")
    try:
        i = int(v.strip())
    except ValueError:
        raise InputError(f"{src}: {where}: attribute '{name}' = '{v}': expected an integer") from None
    if i < 0:
        raise InputError(f"{src}: {where}: attribute '{name}' = {i}: expected a non-negative integer")
    return i


def _floats(src: str, text: str, where: str) -> np.ndarray:
    try:
        v = np.array([float(t) for t in text.split()], dtype=float)
    except ValueError as e:
        raise InputError(f"{src}: {where}: expected numbers ({e})") from None
    if not np.all(np.isfinite(v)):
        raise InputError(f"{src}: {where}: contains NaN or infinite values")
    return v


def read_policy(path: str | Path) -> ApplPolicy:
    """Parse an APPL `.policy` file; every defect names the file, the vector and the field."""
    src = str(path)
    data = read_input_bytes(src, "APPL .policy file", MAX_BYTES)
    nul = data.find(b"\x00")
    if nul >= 0:
        raise InputError(f"{src}: binary data (a NUL byte at offset {nul}), expected APPL's XML policy")
    if b"<!ENTITY" in data or b"<!DOCTYPE" in data:
        raise InputError(f"{src}: XML with a DOCTYPE/ENTITY declaration is refused (APPL never writes one)")
    digest = hashlib.sha256(data).hexdigest()
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        line, col = e.position
        raise InputError(f"{src}:{line}: not well-formed XML (column {col}): {e}") from None
    if root.tag != "Policy":
        raise InputError(f"{src}: expected an APPL policy (root element <Policy>), got <{root.tag}>")
    avs = root.findall("AlphaVector")
    if len(avs) != 1:
        raise InputError(f"{src}: expected one <AlphaVector> element in <Policy>, found {len(avs)}")
    av = avs[0]
    n_len = _int_attr(src, av, "vectorLength", "<AlphaVector>")
    n_obs = _int_attr(src, av, "numObsValue", "<AlphaVector>")
    if n_len == 0 or n_obs == 0:
        raise InputError(f"{src}: <AlphaVector>: vectorLength and numObsValue must be positive")
    rows, acts, obsv, sparse = [], [], [], 0
    for i, el in enumerate(av, start=1):
        where = f"vector {i} (<{el.tag}>)"
        if el.tag not in ("Vector", "SparseVector"):
            raise InputError(f"{src}: {where}: expected <Vector> or <SparseVector>")
        a = _int_attr(src, el, "action", where)
        o = _int_attr(src, el, "obsValue", where)
        if el.tag == "Vector":
            v = _floats(src, el.text or "", f"{where}, values")
            if len(v) != n_len:
                raise InputError(f"{src}: {where}: {len(v)} values, expected vectorLength = {n_len}")
        else:
            sparse += 1
            v = np.zeros(n_len)
            for j, ent in enumerate(el, start=1):
                if ent.tag != "Entry":
                    raise InputError(f"{src}: {where}, child {j}: expected <Entry>, got <{ent.tag}>")
                parts = (ent.text or "").split()
                if len(parts) != 2:
                    raise InputError(f"{src}: {where}, entry {j}: expected 'index value', got '{ent.text}'")
                try:
                    k, val = int(parts[0]), float(parts[1])
                except ValueError:
                    raise InputError(f"{src}: {where}, entry {j}: expected 'index value', got '{ent.text}'") from None
                if not 0 <= k < n_len:
                    raise InputError(f"{src}: {where}, entry {j}: index {k} outside 0..{n_len - 1} (vectorLength)")
                if not math.isfinite(val):
                    raise InputError(f"{src}: {where}, entry {j}: value is not finite")
                v[k] = val
        if o >= n_obs:
            raise InputError(f"{src}: {where}: obsValue {o} outside 0..{n_obs - 1} (numObsValue)")
        rows.append(v)
        acts.append(a)
        obsv.append(o)
    if not rows:
        raise InputError(f"{src}: <AlphaVector> holds no vectors")
    nv = av.get("numVectors")
    if nv is not None and nv.strip().isdigit() and int(nv) != len(rows):
        raise InputError(f"{src}: <AlphaVector>: numVectors = {nv} but {len(rows)} vectors are present (truncated?)")
    return ApplPolicy(source=src, sha256=digest, model_attr=root.get("model", ""), vector_length=n_len,
                      num_obs_value=n_obs, alpha=np.array(rows), action=np.array(acts, dtype=np.int64),
                      obs_value=np.array(obsv, dtype=np.int64), sparse=sparse)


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
