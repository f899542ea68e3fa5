"""APPL's `.pomdpx` XML: the model as a MOMDP, streamed to disk; and a reader of the TBL subset.

Variables (names as written):

* `vol_0` / `vol_1` — the volume level, `fullyObs="true"`, values `v0 … vV`;
* `life_0` / `life_1` — hidden, values = the mission's hidden classes (in mission order), plus
  `terminal` when declarations end the problem. APPL's vectors have one entry per value of it;
* `outcome` — `none` (uninformative use, accumulation, declaration, terminal) then `o0 … o{K-1}`
  (the joint outcome index of an instrument, `lifedet.model` convention);
* `action` — the mission's actions in model order (APPL's action index = lifedet's);
* `reward` — R(action, vol_0, life_0), charged on the pre-transition state.

`vol_1` depends on (action, vol_0, life_0) — a terminal state keeps its volume, so it is
absorbing as APPL detects it (probability-1 self-loop and reward 0 under every action);
`life_1` on (action, life_0); `outcome` on (action, vol_1, life_1), with `*` for the volume
wherever the instrument's table does not depend on it. Only nonzero entries are written, each
`<Entry>` one cell, every distribution cleaned as in `lifedet.formats` (PROB_FLOOR, renormalised)
— except where an instrument is uninformative at a few end volumes only (`post_volume`): its
table is written once for `*` and those volumes' cells are then overridden with explicit zeros
(the last entry of a cell wins, in APPL's parser as in the format), 50× smaller than a table
per volume.

APPL's parser removes every entry with |value| <= 1e-6 and does not renormalise (it only warns
about sums off by more than 1e-6); `write_pomdpx` reports how many such entries it wrote and
their mass (`WriteStats.small_*`) so that the command can warn.

The initial belief: `start` (default) = volume 0 at the prior, APPL's single root;
`uniform` = every volume equally likely at the prior, which APPL turns into one root per volume.
"""
from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np
import scipy.sparse as sp

from lifedet.errors import InputError
from lifedet.fileio import atomic_path, read_input_bytes, refuse_claim
from lifedet.formats import (
    APPL_DROP,
    clean_distribution,
    format_numbers,
    informative_end,
    initial_distribution,
    life_names,
    safe_names,
)
from lifedet.model import ActionKind, Model

VOL, LIFE, OBS, ACT, REW = "vol", "life", "outcome", "action", "reward"
MAX_BYTES = 2 * 1024**3
BYTES_PER_XML_BYTE = 12  # the element tree of a document, per byte of it
BYTES_PER_CELL = 16  # an expanded table cell, per index array (meshgrid and its flat copy)


@dataclass
class WriteStats:
    path: str = ""
    bytes: int = 0
    entries: int = 0
    small_count: int = 0  # probabilities 0 < p <= APPL_DROP written
    small_mass: float = 0.0  # their sum, as written
    small_row_mass: float = 0.0  # the largest sum of such entries in one distribution
    small_rewards: int = 0  # rewards 0 < |r| <= APPL_DROP written (APPL drops them too)


class _Out:
    """Buffered entry writer that keeps the counts."""

    def __init__(self, fh, stats: WriteStats):
        self.fh, self.stats = fh, stats

    def probs(self, instances: list[str], values: np.ndarray) -> None:
        if not instances:
            return
        vs = format_numbers(values).tolist()
        self.fh.write("".join([f"<Entry><Instance>{i}</Instance><ProbTable>{v}</ProbTable></Entry>\n"
                               for i, v in zip(instances, vs)]))
        self.stats.entries += len(instances)
        small = (values > 0) & (values <= APPL_DROP)
        self.stats.small_count += int(small.sum())
        self.stats.small_mass += float(values[small].sum())

    def rewards(self, instances: list[str], values: np.ndarray) -> None:
        if not instances:
            return
        vs = format_numbers(values).tolist()
        self.fh.write("".join([f"<Entry><Instance>{i}</Instance><ValueTable>{v}</ValueTable></Entry>\n"
                               for i, v in zip(instances, vs)]))
        self.stats.entries += len(instances)
        self.stats.small_rewards += int(((values != 0) & (np.abs(values) <= APPL_DROP)).sum())

    def row_mass(self, row: np.ndarray) -> None:
        small = (row > 0) & (row <= APPL_DROP)
        self.stats.small_row_mass = max(self.stats.small_row_mass, float(row[small].sum()))


def _cond_open(var: str, parents: str) -> str:
    return (f"<CondProb>\n<Var>{var}</Var>\n<Parent>{parents}</Parent>\n"
            '<Parameter type="TBL">\n')


_COND_CLOSE = "</Parameter>\n</CondProb>\n"


def write_pomdpx(model: Model, path: str | Path, *, initial: str = "start", description: str = "") -> WriteStats:
    """Write the model as a MOMDP `.pomdpx` file, atomically (see the module docstring)."""
    X, ny = model.n_volumes, model.n_hidden
    terminal = model.declaration == "terminal"
    vols = [f"v{x}" for x in range(X)]
    lives = life_names(model)
    hidden = lives[:ny]
    T_ = lives[ny] if terminal else None
    acts = safe_names(model.action_names, "a")
    K = max([0, *(model.obs[a].shape[0] for a in model.instruments)])
    outcomes = ["none"] + [f"o{k}" for k in range(K)]
    prior = clean_distribution(model.prior)
    kernel = clean_distribution(model.acc_kernel.dense())  # interop files are dense per row anyway
    inf_end = informative_end(model)
    init = initial_distribution(model, initial)
    stats = WriteStats(path=str(path))
    x_all = np.arange(X)
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="ascii", newline="\n", buffering=1 << 20) as fh:
            out = _Out(fh, stats)
            fh.write("<?xml version='1.0' encoding='ISO-8859-1'?>\n"
                     f"<pomdpx version='0.1' id='{escape(safe_names([model.name], 'm')[0])}' "
                     "xmlns:xsi='http://www.w3.org/2001/XMLSchema-instance' "
                     "xsi:noNamespaceSchemaLocation='pomdpx.xsd'>\n")
            fh.write(f"<Description>{escape(description or model.name)}</Description>\n")
            fh.write(f"<Discount>{format_numbers(np.array([model.discount]))[0]}</Discount>\n")
            fh.write("<Variable>\n"
                     f'<StateVar vnamePrev="{VOL}_0" vnameCurr="{VOL}_1" fullyObs="true">\n'
                     f"<ValueEnum>{' '.join(vols)}</ValueEnum>\n</StateVar>\n"
                     f'<StateVar vnamePrev="{LIFE}_0" vnameCurr="{LIFE}_1" fullyObs="false">\n'
                     f"<ValueEnum>{' '.join(lives)}</ValueEnum>\n</StateVar>\n"
                     f'<ObsVar vname="{OBS}">\n<ValueEnum>{" ".join(outcomes)}</ValueEnum>\n</ObsVar>\n'
                     f'<ActionVar vname="{ACT}">\n<ValueEnum>{" ".join(acts)}</ValueEnum>\n</ActionVar>\n'
                     f'<RewardVar vname="{REW}"/>\n</Variable>\n')

            # -- initial belief: volume and life independent ------------------------------------
            fh.write("<InitialStateBelief>\n")
            vol0 = init.sum(axis=1)
            fh.write(_cond_open(f"{VOL}_0", "null"))
            nz = np.flatnonzero(vol0)
            out.probs([vols[x] for x in nz], vol0[nz])
            fh.write(_COND_CLOSE)
            fh.write(_cond_open(f"{LIFE}_0", "null"))
            nz = np.flatnonzero(prior)
            out.probs([hidden[y] for y in nz], prior[nz])
            out.row_mass(prior)
            fh.write(_COND_CLOSE + "</InitialStateBelief>\n")

            # -- transitions --------------------------------------------------------------------
            fh.write("<StateTransitionFunction>\n")
            fh.write(_cond_open(f"{VOL}_1", f"{ACT} {VOL}_0 {LIFE}_0"))
            for a in range(model.n_actions):
                kind = model.kind[a]
                if kind == ActionKind.ACCUMULATE:
                    xi, xj = np.nonzero(kernel)
                    vals = kernel[xi, xj]
                    for row in kernel:
                        out.row_mass(row)
                else:
                    xi = x_all
                    xj = model.next_volume[a] if kind == ActionKind.INSTRUMENT else x_all
                    vals = np.ones(X)
                for y in range(ny):
                    out.probs([f"{acts[a]} {vols[i]} {hidden[y]} {vols[j]}" for i, j in zip(xi.tolist(), xj.tolist())],
                              vals)
            if terminal:
                out.probs([f"* {v} {T_} {v}" for v in vols], np.ones(X))
            fh.write(_COND_CLOSE)
            fh.write(_cond_open(f"{LIFE}_1", f"{ACT} {LIFE}_0"))
            for a in range(model.n_actions):
                kind = model.kind[a]
                if kind == ActionKind.INSTRUMENT:
                    out.probs([f"{acts[a]} {h} {h}" for h in hidden], np.ones(ny))
                elif kind == ActionKind.DECLARE and terminal:
                    out.probs([f"{acts[a]} {h} {T_}" for h in hidden], np.ones(ny))
                else:  # accumulate, reset declaration: a new sample from the prior
                    nz = np.flatnonzero(prior)
                    out.probs([f"{acts[a]} {h} {hidden[y]}" for h in hidden for y in nz],
                              np.tile(prior[nz], ny))
            if terminal:
                out.probs([f"* {T_} {T_}"], np.ones(1))
            fh.write(_COND_CLOSE + "</StateTransitionFunction>\n")

            # -- observations -------------------------------------------------------------------
            fh.write("<ObsFunction>\n")
            fh.write(_cond_open(OBS, f"{ACT} {VOL}_1 {LIFE}_1"))
            for a in range(model.n_actions):
                if model.kind[a] != ActionKind.INSTRUMENT or not inf_end[a].any():
                    out.probs([f"{acts[a]} * * none"], np.ones(1))
                    continue
                table = clean_distribution(model.obs[a].T)  # (ny, K_a)
                for row in table:
                    out.row_mass(row)
                nz = [np.flatnonzero(table[y]) for y in range(ny)]
                nnz = sum(int(k.size) for k in nz) + int(terminal)
                inf, unf = np.flatnonzero(inf_end[a]), np.flatnonzero(~inf_end[a])
                # the table for each informative end volume, or (smaller when few volumes are
                # uninformative, e.g. post_volume) the table for `*` and explicit zeros for the
                # others: the last entry of a cell wins, in APPL as in the format
                override = len(unf) > 0 and nnz + len(unf) * (nnz + 1) < len(inf) * nnz + len(unf)
                where = ["*"] if (len(unf) == 0 or override) else [vols[x] for x in inf]
                for v in where:
                    for y in range(ny):
                        k = nz[y]
                        out.probs([f"{acts[a]} {v} {hidden[y]} {outcomes[kk + 1]}" for kk in k.tolist()],
                                  table[y, k])
                    if terminal:
                        out.probs([f"{acts[a]} {v} {T_} none"], np.ones(1))
                if override:
                    for x in unf:
                        for y in range(ny):
                            out.probs([f"{acts[a]} {vols[x]} {hidden[y]} {outcomes[kk + 1]}"
                                       for kk in nz[y].tolist()], np.zeros(len(nz[y])))
                if len(unf):
                    out.probs([f"{acts[a]} {vols[x]} * none" for x in unf], np.ones(len(unf)))
            fh.write(_COND_CLOSE + "</ObsFunction>\n")

            # -- rewards ------------------------------------------------------------------------
            fh.write("<RewardFunction>\n<Func>\n"
                     f"<Var>{REW}</Var>\n<Parent>{ACT} {VOL}_0 {LIFE}_0</Parent>\n"
                     '<Parameter type="TBL">\n')
            for a in range(model.n_actions):
                xs, ys = np.nonzero(model.reward[a])
                out.rewards([f"{acts[a]} {vols[x]} {hidden[y]}" for x, y in zip(xs.tolist(), ys.tolist())],
                            model.reward[a, xs, ys])
            fh.write("</Parameter>\n</Func>\n</RewardFunction>\n</pomdpx>\n")
        stats.bytes = os.path.getsize(tmp)
    return stats


# ---------------------------------------------------------------------------------------------
# reader (the TBL subset: what lifedet writes and APPL's example files use)


@dataclass(frozen=True)
class Table:
    """A CondProb or Func: `parents` (variable names, `action` included), the variable, and the
    cells as a sparse matrix rows = C-order index over the parents' values, cols = the
    variable's values (one column for a reward)."""

    var: str
    parents: tuple[str, ...]
    cells: sp.csr_matrix


@dataclass(frozen=True)
class PomdpxFile:
    source: str
    discount: float
    values: dict[str, tuple[str, ...]]  # every variable (prev and curr names), actions, observations
    fully_observed: dict[str, bool]  # per state variable (prev name)
    state_vars: tuple[tuple[str, str], ...]  # (prev, curr) names in file order
    initial: dict[str, Table] = field(repr=False)
    transition: dict[str, Table] = field(repr=False)
    observation: dict[str, Table] = field(repr=False)
    reward: dict[str, Table] = field(repr=False)


def _fail(src: str, msg: str) -> None:
    raise InputError(f"{src}: {msg}")


def _table(src: str, el: ET.Element, values: dict[str, tuple[str, ...]], kind: str) -> Table:
    var = (el.findtext("Var") or "").strip()
    parents = tuple((el.findtext("Parent") or "null").split())
    if parents == ("null",):
        parents = ()
    for n in (var, *parents):
        if n not in values and not (kind == "reward" and n == var):
            _fail(src, f"<{el.tag}> of '{var}': unknown variable '{n}'")
    ncol = 1 if kind == "reward" else len(values[var])
    dims = [len(values[p]) for p in parents]
    nrow = math.prod(dims)
    refuse_claim(src, ".pomdpx file", f"a table of '{var}' with {nrow:,} rows (its parents' values)",
                 8.0 * nrow)
    expanded = 0  # cells of the general entries so far (the memory check before each one)
    rows_l: list[np.ndarray] = []
    cols_l: list[np.ndarray] = []
    vals_l: list[np.ndarray] = []
    single: tuple[list[int], list[int], list[float], list[int]] = ([], [], [], [])
    lookup = {n: {v: i for i, v in enumerate(values[n])} for n in (*parents, var) if n in values}
    par = el.find("Parameter")
    if par is None or par.get("type", "TBL") != "TBL":
        _fail(src, f"<{el.tag}> of '{var}': expected <Parameter type=\"TBL\"> (DD parameters are not supported)")
    assert par is not None
    for e, entry in enumerate(par.findall("Entry"), start=1):
        toks = (entry.findtext("Instance") or "").split()
        slots = [*parents] + ([] if kind == "reward" else [var])
        if len(toks) != len(slots):
            _fail(src, f"<{el.tag}> of '{var}', entry {e}: <Instance> has {len(toks)} values, expected "
                       f"{len(slots)} ({' '.join(slots)})")
        if "*" not in toks and "-" not in toks:  # one cell: the bulk of lifedet's files
            ids = [lookup[name].get(t) for t, name in zip(toks, slots)]
            text1 = (entry.findtext("ValueTable" if kind == "reward" else "ProbTable") or "").split()
            if None not in ids and len(text1) == 1 and _is_number(text1[0]):
                ids_i = [int(i) for i in ids if i is not None]
                if kind == "reward":
                    r1, c1 = (int(np.ravel_multi_index(ids_i, dims)) if dims else 0), 0
                else:
                    r1 = int(np.ravel_multi_index(ids_i[:-1], dims)) if dims else 0
                    c1 = ids_i[-1]
                single[0].append(r1)
                single[1].append(c1)
                single[2].append(float(text1[0]))
                single[3].append(len(rows_l))  # keeps file order against the general entries
                continue
        idx, dash = [], []
        for pos, (t, name) in enumerate(zip(toks, slots)):
            vals = values[name]
            if t in ("*", "-"):
                idx.append(np.arange(len(vals)))
                if t == "-":
                    dash.append(pos)
            else:
                i = lookup[name].get(t)
                if i is None:
                    _fail(src, f"<{el.tag}> of '{var}', entry {e}: '{t}' is not a value of '{name}'")
                idx.append(np.array([i]))
        text = (entry.findtext("ValueTable" if kind == "reward" else "ProbTable") or "").split()
        cells = math.prod(len(i) for i in idx)
        expanded += cells
        refuse_claim(src, ".pomdpx file", f"<Instance>{' '.join(toks)}</Instance> of '{var}', {cells:,} "
                     "cells", 8.0 * nrow + BYTES_PER_CELL * (len(idx) + 1) * expanded)
        grids = np.meshgrid(*idx, indexing="ij")
        flat = [g.ravel() for g in grids]
        if text in (["identity"], ["uniform"]):
            if text == ["identity"]:
                if len(dash) != 2:
                    _fail(src, f"<{el.tag}> of '{var}', entry {e}: 'identity' needs two '-' positions")
                v = (flat[dash[0]] == flat[dash[1]]).astype(float)
            else:
                v = np.full(flat[0].shape if flat else (1,), 1.0 / ncol)
        else:
            try:
                nums = np.array([float(t) for t in text])
            except ValueError:
                _fail(src, f"<{el.tag}> of '{var}', entry {e}: expected numbers, got '{' '.join(text[:4])}'")
            need = int(np.prod([len(idx[d]) for d in dash])) if dash else 1
            if len(nums) != need:
                _fail(src, f"<{el.tag}> of '{var}', entry {e}: {len(nums)} numbers, expected {need}")
            if dash:
                di = np.ravel_multi_index([grids[d].ravel() for d in dash], [len(idx[d]) for d in dash])
                v = nums[di]
            else:
                v = np.full(flat[0].shape if flat else (1,), nums[0])
        if kind == "reward":
            r = np.ravel_multi_index(flat, dims) if dims else np.zeros_like(v, dtype=np.int64)
            c = np.zeros_like(r)
        else:
            r = np.ravel_multi_index(flat[:-1], dims) if dims else np.zeros_like(flat[-1])
            c = flat[-1]
        rows_l.append(np.asarray(r, dtype=np.int64))
        cols_l.append(np.asarray(c, dtype=np.int64))
        vals_l.append(np.asarray(v, dtype=float))
    # single cells and expanded entries, merged in file order: a single cell recorded after k
    # general entries sorts between general entry k-1 and k
    keys = [np.full(len(x), 2 * i + 1) for i, x in enumerate(rows_l)]
    rows_l.append(np.array(single[0], dtype=np.int64))
    cols_l.append(np.array(single[1], dtype=np.int64))
    vals_l.append(np.array(single[2], dtype=float))
    keys.append(2 * np.array(single[3], dtype=np.int64))
    order = np.argsort(np.concatenate(keys), kind="stable")
    r, c, v = (np.concatenate(z)[order] for z in (rows_l, cols_l, vals_l))
    if not len(r):
        return Table(var, parents, sp.csr_matrix((nrow, ncol)))
    key = r * ncol + c
    _, first_rev = np.unique(key[::-1], return_index=True)  # the last entry of a cell wins
    keep = len(key) - 1 - first_rev
    r, c, v = r[keep], c[keep], v[keep]
    nz = v != 0
    return Table(var, parents, sp.csr_matrix((v[nz], (r[nz], c[nz])), shape=(nrow, ncol)))


def _is_number(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def read_pomdpx(path: str | Path) -> PomdpxFile:
    """Parse a `.pomdpx` file with TBL parameters (ValueEnum or NumValues variables)."""
    src = str(path)
    data = read_input_bytes(src, ".pomdpx file", MAX_BYTES)
    # ElementTree holds the whole document: ~9 bytes per byte of XML measured (the default
    # mission's 1.47 MB export parses into 13.5 MB)
    refuse_claim(src, ".pomdpx file", f"{len(data):,} bytes of XML", BYTES_PER_XML_BYTE * len(data))
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        line, col = e.position
        raise InputError(f"{src}:{line}: not well-formed XML (column {col}): {e}") from None
    if root.tag != "pomdpx":
        _fail(src, f"expected a <pomdpx> document, got <{root.tag}>")
    values: dict[str, tuple[str, ...]] = {}
    fully: dict[str, bool] = {}
    svars = []
    var = root.find("Variable")
    if var is None:
        _fail(src, "missing <Variable>")
    assert var is not None

    def enum(el: ET.Element) -> tuple[str, ...]:
        ve = el.findtext("ValueEnum")
        if ve is not None:
            return tuple(ve.split())
        nv = el.findtext("NumValues")
        if nv is not None and nv.strip().isdigit():
            refuse_claim(src, ".pomdpx file", f"<NumValues>{int(nv):,}</NumValues>", 64.0 * int(nv))
            return tuple(f"s{i}" for i in range(int(nv)))
        _fail(src, f"<{el.tag}>: expected <ValueEnum> or <NumValues>")
        return ()

    for el in var:
        if el.tag == "StateVar":
            prev, curr = el.get("vnamePrev", ""), el.get("vnameCurr", "")
            values[prev] = values[curr] = enum(el)
            fully[prev] = el.get("fullyObs", "false").lower() == "true"
            svars.append((prev, curr))
        elif el.tag in ("ObsVar", "ActionVar"):
            values[el.get("vname", "")] = enum(el)
    try:
        discount = float(root.findtext("Discount") or "")
    except ValueError:
        _fail(src, "<Discount>: expected a number")

    def tables(section: str, tag: str, kind: str) -> dict[str, Table]:
        sec = root.find(section)
        if sec is None:
            return {}
        return {t.var: t for t in (_table(src, el, values, kind) for el in sec.findall(tag))}

    return PomdpxFile(source=src, discount=discount, values=values, fully_observed=fully,
                      state_vars=tuple(svars), initial=tables("InitialStateBelief", "CondProb", "prob"),
                      transition=tables("StateTransitionFunction", "CondProb", "prob"),
                      observation=tables("ObsFunction", "CondProb", "prob"),
                      reward=tables("RewardFunction", "Func", "reward"))


def dense(t: Table, values: dict[str, tuple[str, ...]], order: tuple[str, ...]) -> np.ndarray:
    """A table as a dense array over `order` (a permutation of its parents) × its variable."""
    shape = [len(values[p]) for p in t.parents] + [t.cells.shape[1]]
    arr = t.cells.toarray().reshape(shape)
    perm = [t.parents.index(p) for p in order] + [len(t.parents)]
    return arr.transpose(perm)
