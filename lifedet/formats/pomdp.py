"""Cassandra's `.pomdp` text format: a streaming writer of the flat model and a reader.

Writer: the flat model of `lifedet.formats` (volume folded into state and observation), every
probability as `T: a : s : s' p` / `O: a : s' : o p` single entries (only nonzero ones),
rewards as `R: a : s : * : * r`, numbers in plain positional decimals that round-trip float64.
Written per action and per volume block, straight to a temporary file renamed at the end.

Reader: the subset APPL's example files use — `discount`, `values` (reward | cost),
`states` / `actions` / `observations` as a count or a list of names, `start` (a vector,
`uniform`, one state, `include:` / `exclude:` lists), `T` / `O` / `R` as single entries,
rows, whole matrices, `identity`, `uniform`, `*` wildcards in any position, and `#` comments.
Later specifications override earlier ones, as the format says. Numbers may be written in any
form Python reads (`.5`, `1e-05` too: the reader is more lenient than APPL). Rewards are folded
into the expected immediate reward R(a, s) = Σ T(s'|s,a) O(o|s',a) r(a, s, s', o), which is what
a solver uses. Every defect is an `InputError` naming the file, the line and what was expected.

`to_mission_text` turns a file whose hidden part fits lifedet's solvers into an equivalent
`kind = "tabular"` mission (see its docstring for what fits).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from lifedet.errors import InputError
from lifedet.fileio import atomic_path, read_input_bytes, refuse_claim
from lifedet.formats import FlatModel, flat_model, format_numbers, safe_names
from lifedet.model import Model

MAX_BYTES = 2 * 1024**3  # a larger .pomdp is refused before reading (and the estimate below
# refuses one whose text alone would take more than fileio.MAX_PARSE_BYTES to parse)
# What the reader allocates, for the estimate checked before allocating (`_Parser.fits`). Peak
# RSS above the imports, measured: `T: * uniform` on 1,000 and 2,000 states × 3 actions (3 M and
# 12 M entries) 210 and 810 MB, i.e. 70 bytes an entry; the default mission's flat export (35 MB,
# 580,750 observations, 807,417 entries) 236 MB, which the estimate puts at 294 MB.
BYTES_PER_ENTRY = 80  # a T/O entry: stored (3 × int32 + float64), joined, de-duplicated, as CSR
BYTES_PER_TEXT_BYTE = 4  # the file's bytes, its text, its lines and a line's tokens
BYTES_PER_NAME = 64  # a state / action / observation name (a str in a tuple; a dict entry if named)
BYTES_PER_ACTION_STATE = 80  # R(a, s), the rows of T[a] and O[a], their sums, the start vector
BYTES_PER_REWARD_PAIR = 250  # an (a, s) an R statement by end state or observation covers (300k: 74 MB)
SUM_TOL = 1e-5  # a T or O row may be off by this much (APPL's own check), then is renormalised
KEYWORDS = ("discount", "values", "states", "actions", "observations", "start", "T", "O", "R")


# ---------------------------------------------------------------------------------------------
# writer


@dataclass(frozen=True)
class WriteStats:
    path: str
    n_states: int
    n_actions: int
    n_observations: int
    entries: int  # T, O and R lines written
    bytes: int


def _wrap(tokens: list[str], per_line: int = 12, indent: str = "  ") -> str:
    return "\n".join(indent + " ".join(tokens[i:i + per_line]) for i in range(0, len(tokens), per_line))


def _entry_lines(head: str, a: int, r: np.ndarray, c: np.ndarray, vs: list[str]) -> str:
    pre = f"{head}: {a} : "
    return "".join([f"{pre}{i} : {j} {p}\n" for i, j, p in zip(r.tolist(), c.tolist(), vs)])


def write_pomdp(model: Model, path: str | Path, *, initial: str = "start", comment: str = "") -> WriteStats:
    """Write the flat model as a Cassandra `.pomdp` file, atomically and streamed."""
    fm: FlatModel = flat_model(model, initial)
    L = fm.layout
    m = L.per_volume
    entries = 0
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="ascii", newline="\n", buffering=1 << 20) as fh:
            head = [f"# {line}" if line else "#" for line in comment.splitlines()]
            head += [
                "# Flat form written by lifedet: state s = m*x + j (x = volume, j = hidden class"
                + (", j = m-1 the terminal state" if L.terminal else "") + f"), m = {m};",
                f"# observation o = K*x' + k (x' = volume after the action, k = outcome), K = {L.n_outcomes};",
                "# k = 0 is also the outcome of an uninformative use, accumulation, a declaration.",
                "",
                f"discount: {format_numbers(np.array([fm.discount]))[0]}",
                "values: reward",
                "states:", _wrap(list(fm.state_names), 8),
                "actions:", _wrap(list(fm.action_names), 8),
                f"observations: {L.n_observations}",
                "start:", _wrap(format_numbers(fm.start).tolist(), 12), "",
            ]
            fh.write("\n".join(head) + "\n")
            for a in range(model.n_actions):
                t = fm.T[a].tocoo()
                fh.write(f"# action {a} {fm.action_names[a]}: transitions\n")
                fh.write(_entry_lines("T", a, t.row, t.col, format_numbers(t.data).tolist()))
                entries += t.nnz
            for a in range(model.n_actions):
                fh.write(f"# action {a} {fm.action_names[a]}: observations by end state\n")
                O = fm.O[a]
                vs = format_numbers(O.data)  # each distinct value formatted once for all volumes
                rows = np.repeat(np.arange(L.n_states), np.diff(O.indptr))
                for x in range(L.n_volumes):  # one volume block at a time
                    lo, hi = O.indptr[x * m], O.indptr[(x + 1) * m]
                    fh.write(_entry_lines("O", a, rows[lo:hi], O.indices[lo:hi], vs[lo:hi].tolist()))
                    entries += int(hi - lo)
            fh.write("# immediate rewards R(a, s), on the start state\n")
            for a in range(model.n_actions):
                s = np.flatnonzero(fm.R[a])
                vs = format_numbers(fm.R[a, s]).tolist()
                fh.write("".join(f"R: {a} : {i} : * : * {v}\n" for i, v in zip(s.tolist(), vs)))
                entries += len(s)
        size = os.path.getsize(tmp)
    return WriteStats(path=str(path), n_states=L.n_states, n_actions=model.n_actions,
                      n_observations=L.n_observations, entries=entries, bytes=size)


# ---------------------------------------------------------------------------------------------
# reader


@dataclass(frozen=True)
class PomdpFile:
    """A parsed `.pomdp` file. T[a] is S × S (row = start state), O[a] is S × n_obs (row = end
    state), R (A × S) the expected immediate reward (negated cost when `values: cost`)."""

    source: str
    sha256: str
    discount: float
    values: str
    states: tuple[str, ...]
    actions: tuple[str, ...]
    observations: tuple[str, ...]
    named: dict[str, bool]  # were states / actions / observations given as names?
    start: np.ndarray
    T: tuple[sp.csr_matrix, ...]
    O: tuple[sp.csr_matrix, ...]
    R: np.ndarray

    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def n_actions(self) -> int:
        return len(self.actions)

    @property
    def n_observations(self) -> int:
        return len(self.observations)


class _Tokens:
    """Tokens with line numbers, a line at a time (`:` always splits, `#` starts a comment)."""

    def __init__(self, text: str, source: str):
        self.source = source
        self._lines = enumerate(text.split("\n"), start=1)
        self.buf: deque[tuple[str, int]] = deque()
        self.line = 0

    def raw_line(self) -> list[str] | None:
        """The tokens of the next non-empty line (only when nothing is buffered), or None."""
        for ln, line in self._lines:
            if "#" in line:
                line = line[:line.index("#")]
            toks = line.replace(":", " : ").split()
            if toks:
                self.line = ln
                return toks
        return None

    def _fill(self, n: int) -> bool:
        while len(self.buf) < n:
            toks = self.raw_line()
            if toks is None:
                return False
            ln = self.line
            self.buf.extend((t, ln) for t in toks)
        return True

    def peek(self, k: int = 0) -> str | None:
        return self.buf[k][0] if self._fill(k + 1) else None

    def next(self, what: str) -> str:
        if not self._fill(1):
            self.fail(f"expected {what}, found the end of the file (truncated?)")
        tok, self.line = self.buf.popleft()
        return tok

    def expect(self, tok: str, what: str) -> None:
        got = self.next(f"'{tok}' {what}")
        if got != tok:
            self.fail(f"expected '{tok}' {what}, got '{got}'")

    def at_statement(self) -> bool:
        """Is the next token the start of a new statement (a keyword followed by ':')?"""
        t = self.peek()
        if t not in KEYWORDS:
            return False
        t1 = self.peek(1)
        return t1 == ":" or (t == "start" and t1 in ("include", "exclude"))

    def fail(self, msg: str, line: int | None = None):
        raise InputError(f"{self.source}:{line or self.line}: {msg}")


def _number(tok: _Tokens, what: str) -> float:
    t = tok.next(what)
    try:
        v = float(t)
    except ValueError:
        tok.fail(f"expected {what} (a number), got '{t}'")
    if not math.isfinite(v):
        tok.fail(f"expected {what} (a finite number), got '{t}'")
    return v


def _numbers(tok: _Tokens, n: int, what: str, size: int) -> np.ndarray:
    if 2 * n - 1 > size:  # each number takes a character and a separator: refuse before allocating
        tok.fail(f"expected {n:,} numbers for {what}, but the whole file has {size:,} bytes "
                 "(truncated, or sizes declared larger than the file?)")
    out = np.empty(n)
    for i in range(n):
        if tok.peek() is None:
            tok.fail(f"expected {n} numbers for {what}, the file ends after {i} (truncated?)")
        if tok.at_statement():
            tok.fail(f"expected {n} numbers for {what}, got {i} before the next statement "
                     f"'{tok.peek()}'", tok.buf[0][1])
        out[i] = _number(tok, f"number {i + 1} of {n} for {what}")
    return out


class _Parser:
    def __init__(self, text: str, source: str):
        self.size = len(text)
        self.text_need = BYTES_PER_TEXT_BYTE * self.size + 64 * text.count("\n")
        refuse_claim(source, ".pomdp file", f"{self.size:,} characters of text", self.text_need)
        self.tok = _Tokens(text, source)
        self.source = source
        self.discount: float | None = None
        self.values = "reward"
        self.names: dict[str, tuple[str, ...]] = {}
        self.named: dict[str, bool] = {}
        self.index: dict[str, dict[str, int]] = {}
        self.start: np.ndarray | None = None
        # T/O entries in file order, in chunks (action, row, column: int32; value: float64);
        # later entries override. General statements flush the buffered plain entries of their
        # kind first, so the chunks of a kind are in file order.
        self.fast: dict[str, tuple[list, ...]] = {k: ([], [], [], [], []) for k in "TO"}
        self.chunks: dict[str, list[tuple[np.ndarray, ...]]] = {k: [] for k in "TO"}
        self.n_entries = {k: 0 for k in "TO"}
        self.r_records: list[tuple] = []
        self.r_pairs = 0  # (action, start state) pairs of R statements by end state / observation
        self.seq = 0

    # -- sizes and names -----------------------------------------------------------------------

    def n(self, kind: str) -> int:
        return len(self.names[kind])

    def fits(self, claim: str, more_entries: int = 0, counts: dict[str, int] | None = None) -> None:
        """Refuse (exit 2, naming the file, the line and `claim`) a file whose declared sizes
        or expanded entries would take more than `fileio.MAX_PARSE_BYTES` to read, before the
        reader allocates them: the estimate of what it allocates (the constants above)."""
        n = {k: len(v) for k, v in self.names.items()} | (counts or {})
        A, S, Ob = n.get("actions", 1), n.get("states", 1), n.get("observations", 0)
        entries = self.n_entries["T"] + self.n_entries["O"] + more_entries
        need = (self.text_need + BYTES_PER_NAME * (A + S + Ob) + BYTES_PER_ACTION_STATE * A * S
                + BYTES_PER_ENTRY * entries + BYTES_PER_REWARD_PAIR * self.r_pairs)
        refuse_claim(f"{self.source}:{self.tok.line}", ".pomdp file", claim, need)

    def resolve(self, kind: str, t: str, what: str) -> np.ndarray | None:
        """Index array of a name / number, None for the wildcard `*`."""
        if t == "*":
            return None
        if t.isdigit():
            i = int(t)
            if i >= self.n(kind):
                self.tok.fail(f"{what}: index {i} out of range (there are {self.n(kind)} {kind})")
            return np.array([i])
        j = self.index[kind].get(t)
        if j is None:
            self.tok.fail(f"{what}: unknown {kind[:-1]} '{t}'" + (
                "" if self.named[kind] else f" ({kind} were given as a count: use 0..{self.n(kind) - 1})"))
        return np.array([j])

    def full(self, kind: str, idx: np.ndarray | None) -> np.ndarray:
        return np.arange(self.n(kind)) if idx is None else idx

    # -- preamble ------------------------------------------------------------------------------

    def preamble_item(self, key: str) -> None:
        tok = self.tok
        tok.expect(":", f"after '{key}'")
        if key == "discount":
            self.discount = _number(tok, "the discount")
            if not 0.0 <= self.discount <= 1.0:
                tok.fail(f"discount must lie in [0, 1], got {self.discount}")
        elif key == "values":
            v = tok.next("'reward' or 'cost'")
            if v not in ("reward", "cost"):
                tok.fail(f"values: expected 'reward' or 'cost', got '{v}'")
            self.values = v
        else:
            if key in self.names:
                tok.fail(f"'{key}' is declared twice")
            first = tok.next(f"a count or a list of {key}")
            if first.isdigit():
                n = int(first)
                if n < 1:
                    tok.fail(f"{key}: expected at least one")
                self.fits(f"{key}: {n:,}", counts={key: n})  # before making n names
                self.names[key] = tuple(str(i) for i in range(n))
                self.named[key] = False
            else:
                lst = [first]
                while tok.peek() is not None and not tok.at_statement():
                    lst.append(tok.next(f"a name of {key}"))
                for nm in lst:
                    if not (nm[0].isalpha() or nm[0] == "_") or nm in (":", "*"):
                        tok.fail(f"{key}: expected a count or names that begin with a letter, got '{nm}'")
                if len(set(lst)) != len(lst):
                    dup = next(n for n in lst if lst.count(n) > 1)
                    tok.fail(f"{key}: the name '{dup}' appears twice")
                self.fits(f"{key}: {len(lst):,} names", counts={key: len(lst)})
                self.names[key] = tuple(lst)
                self.named[key] = True
            self.index[key] = {nm: i for i, nm in enumerate(self.names[key])} if self.named[key] else {}

    def need_sizes(self, what: str) -> None:
        missing = [k for k in ("states", "actions", "observations") if k not in self.names]
        if missing:
            self.tok.fail(f"{what} before the declaration of {', '.join(missing)} "
                          "(the preamble must come first)")

    def start_item(self) -> None:
        tok = self.tok
        self.need_sizes("'start'")
        S = self.n("states")
        mode = tok.next("':', 'include' or 'exclude' after 'start'")
        if mode in ("include", "exclude"):
            tok.expect(":", f"after 'start {mode}'")
            sel = np.zeros(S, dtype=bool)
            while tok.peek() is not None and not tok.at_statement():
                t = tok.next("a state")
                sel[self.full("states", self.resolve("states", t, f"start {mode}"))] = True
            if mode == "exclude":
                sel = ~sel
            if not sel.any():
                tok.fail(f"start {mode}: leaves no state")
            self.start = sel / sel.sum()
            return
        if mode != ":":
            tok.fail(f"expected ':', 'include' or 'exclude' after 'start', got '{mode}'")
        items: list[str] = []
        while tok.peek() is not None and not tok.at_statement():
            items.append(tok.next("the start distribution"))
        if items == ["uniform"]:
            self.start = np.full(S, 1.0 / S)
        elif len(items) == 1 and S > 1:  # one state, by name or index
            s = self.full("states", self.resolve("states", items[0], "start"))
            self.start = np.zeros(S)
            self.start[s] = 1.0
        elif len(items) == S and all(_is_float(t) for t in items):
            v = np.array([float(t) for t in items])
            if np.any(v < 0) or abs(v.sum() - 1.0) > SUM_TOL:
                tok.fail(f"start: expected {S} non-negative probabilities summing to 1, they sum to {float(v.sum())!r}")
            self.start = v / v.sum()
        else:
            tok.fail(f"start: expected {S} probabilities, 'uniform', a state, or 'include:'/'exclude:' "
                     f"lists; got {len(items)} item(s)")

    # -- T, O, R -------------------------------------------------------------------------------

    def _add(self, kind: str, a, r, c, v, what: str) -> None:
        """Entries a × r × c (broadcast) with values v; their count is checked against the
        memory estimate before they are expanded."""
        arrs = [np.asarray(z) for z in (a, r, c, v)]
        shape = np.broadcast_shapes(*(z.shape for z in arrs))
        n = math.prod(shape)
        before = self.n_entries["T"] + self.n_entries["O"]
        self.fits(f"'{what}', {n:,} {kind} entries" + (f" (after {before:,} others)" if before else ""), n)
        A, Rw, C = (np.broadcast_to(z, shape).astype(np.int32).ravel() for z in arrs[:3])
        self.chunks[kind].append((A, Rw, C, np.broadcast_to(arrs[3], shape).astype(float).ravel()))
        self.n_entries[kind] += n

    def prob_item(self, kind: str) -> None:
        """T: a [: s [: s' p | row]] | matrix   /   O: a [: s' [: o p | row]] | matrix."""
        tok = self.tok
        self.need_sizes(f"'{kind}'")
        what = "transition" if kind == "T" else "observation"
        cols_kind = "states" if kind == "T" else "observations"
        S, C = self.n("states"), self.n(cols_kind)
        tok.expect(":", f"after '{kind}'")
        at = tok.next("an action")
        a = self.full("actions", self.resolve("actions", at, f"{kind}: action"))
        if tok.peek() != ":":  # whole matrix
            t = tok.peek()
            if t in ("identity", "uniform"):
                tok.next(t)
                if t == "identity":
                    if kind == "O" and S != C:
                        tok.fail("O: 'identity' needs as many observations as states")
                    self._add(kind, a[:, None], np.arange(S)[None, :], np.arange(S)[None, :], 1.0,
                              f"{kind}: {at} identity")
                else:
                    self._add(kind, a[:, None, None], np.arange(S)[None, :, None],
                              np.arange(C)[None, None, :], 1.0 / C, f"{kind}: {at} uniform")
                return
            act = self.names["actions"][a[0]] if len(a) == 1 else "*"
            self.fits(f"'{kind}: {at}' with a {S:,} × {C:,} matrix", len(a) * S * C)
            mat = _numbers(tok, S * C, f"the {what} matrix of action '{act}'", self.size).reshape(S, C)
            self._add(kind, a[:, None, None], np.arange(S)[None, :, None], np.arange(C)[None, None, :],
                      mat[None, :, :], f"{kind}: {at} (matrix)")
            return
        tok.expect(":", "")
        row_kind = "states"
        st = tok.next("a state")
        r = self.full(row_kind, self.resolve(row_kind, st, f"{kind}: state"))
        if tok.peek() != ":":  # one row
            if tok.peek() == "uniform":
                tok.next("uniform")
                self._add(kind, a[:, None, None], r[None, :, None], np.arange(C)[None, None, :], 1.0 / C,
                          f"{kind}: {at} : {st} uniform")
                return
            if kind == "T" and tok.peek() == "identity":
                tok.fail("'identity' is for a whole matrix ('T: a identity'), not a row")
            self.fits(f"'{kind}: {at} : {st}' with a row of {C:,}", len(a) * len(r) * C)
            row = _numbers(tok, C, f"a {what} row", self.size)
            self._add(kind, a[:, None, None], r[None, :, None], np.arange(C)[None, None, :], row[None, None, :],
                      f"{kind}: {at} : {st} (row)")
            return
        tok.expect(":", "")
        ct = tok.next(f"an end {cols_kind[:-1]}")
        c = self.full(cols_kind, self.resolve(cols_kind, ct, f"{kind}: {cols_kind[:-1]}"))
        p = _number(tok, f"a {what} probability")
        self._add(kind, a[:, None, None], r[None, :, None], c[None, None, :], p, f"{kind}: {at} : {st} : {ct}")

    def reward_item(self) -> None:
        """R: a : s : s' : o v | R: a : s : s' row(O) | R: a : s matrix(S × O)."""
        tok = self.tok
        self.need_sizes("'R'")
        S, Ob = self.n("states"), self.n("observations")
        tok.expect(":", "after 'R'")
        at = tok.next("an action")
        a = self.full("actions", self.resolve("actions", at, "R: action"))
        tok.expect(":", "after the action of 'R' (R: action : start-state ...)")
        st = tok.next("a start state")
        s = self.full("states", self.resolve("states", st, "R: start state"))
        self.seq += 1
        if tok.peek() != ":" or tok.peek(1) != "*" or tok.peek(2) != ":" or tok.peek(3) != "*":
            # not `R: a : s : * : * v` (one value per (a, s)): every (a, s) pair is kept apart
            self.r_pairs += len(a) * len(s)
            self.fits(f"'R: {at} : {st} …', by end state or observation, for {len(a) * len(s):,} "
                      f"(action, start state) pairs ({self.r_pairs:,} in all)")
        if tok.peek() != ":":
            mat = _numbers(tok, S * Ob, "a reward matrix (end states × observations)", self.size).reshape(S, Ob)
            self.r_records.append((self.seq, a, s, None, None, mat, "matrix"))
            return
        tok.expect(":", "")
        s2 = self.resolve("states", tok.next("an end state"), "R: end state")
        if tok.peek() != ":":
            row = _numbers(tok, Ob, "a reward row (one per observation)", self.size)
            self.r_records.append((self.seq, a, s, s2, None, row, "row"))
            return
        tok.expect(":", "")
        o = self.resolve("observations", tok.next("an observation"), "R: observation")
        v = _number(tok, "a reward")
        self.r_records.append((self.seq, a, s, s2, o, v, "entry"))

    # -- the bulk of large files: `T: a : s : s' p` / `O: a : s' : o p` with plain indices -----

    FLUSH = 200_000

    def fast_flush(self, kind: str) -> None:
        """Convert the buffered fast entries of `kind` to arrays (numpy parses the strings)."""
        fa, fr, fc, fv, fl = self.fast[kind]
        if not fa:
            return
        lines = np.array(fl, dtype=np.int64)
        cols_kind = "states" if kind == "T" else "observations"
        ints = []
        for lst, k, what in ((fa, "actions", "action"), (fr, "states", "state"), (fc, cols_kind, cols_kind[:-1])):
            v = np.fromiter(map(int, lst), dtype=np.int64, count=len(lst))  # digits only: int() cannot fail
            bad = np.flatnonzero(v >= self.n(k))
            if len(bad):
                self.tok.fail(f"{kind}: {what} index {int(v[bad[0]])} out of range (there are "
                              f"{self.n(k)} {k})", int(lines[bad[0]]))
            ints.append(v)
        try:
            vals = np.fromiter(map(float, fv), dtype=float, count=len(fv))
        except ValueError:
            for i, t in enumerate(fv):
                if not _is_float(t):
                    self.tok.fail(f"expected a probability (a number), got '{t}'", int(lines[i]))
            raise
        bad = np.flatnonzero(~np.isfinite(vals))
        if len(bad):
            self.tok.fail(f"expected a finite probability, got '{fv[bad[0]]}'", int(lines[bad[0]]))
        self.chunks[kind].append((*(v.astype(np.int32) for v in ints), vals))
        self.n_entries[kind] += len(vals)
        for lst in self.fast[kind]:
            lst.clear()

    # -- driver --------------------------------------------------------------------------------

    def parse(self) -> None:
        tok = self.tok
        lines = tok._lines
        fast = self.fast
        sized = False
        pending = 0
        while True:
            if not tok.buf:
                for ln, line in lines:
                    if "#" in line:
                        line = line[:line.index("#")]
                    toks = line.replace(":", " : ").split()
                    if not toks:
                        continue
                    if (sized and len(toks) == 8 and toks[1] == ":" and toks[3] == ":" and toks[5] == ":"
                            and (toks[0] == "O" or toks[0] == "T") and toks[2].isdigit()
                            and toks[4].isdigit() and toks[6].isdigit()):
                        f = fast[toks[0]]
                        f[0].append(toks[2])
                        f[1].append(toks[4])
                        f[2].append(toks[6])
                        f[3].append(toks[7])
                        f[4].append(ln)
                        pending += 1
                        if pending >= self.FLUSH:
                            self.fast_flush("T")
                            self.fast_flush("O")
                            self.fits("more T/O entries than it can hold")
                            pending = 0
                        continue
                    tok.line = ln
                    tok.buf.extend((t, ln) for t in toks)
                    break
                else:
                    break
            key = tok.next("a statement")
            if key in ("discount", "values", "states", "actions", "observations"):
                if sized and key in ("states", "actions", "observations"):
                    tok.fail(f"'{key}' after T/O/R specifications (the preamble must come first)")
                self.preamble_item(key)
            elif key == "start":
                self.start_item()
            elif key in ("T", "O"):
                self.fast_flush(key)
                self.prob_item(key)
                sized = True
            elif key == "R":
                self.reward_item()
                sized = True
            else:
                tok.fail(f"expected a statement (one of {', '.join(KEYWORDS)}), got '{key}'")
            if not sized and all(k in self.names for k in ("states", "actions", "observations")):
                sized = True
        self.fast_flush("T")
        self.fast_flush("O")

    def entries(self, kind: str) -> tuple[np.ndarray, ...]:
        """(action, row, column, value) of every entry of `kind`, in file order (the chunks are
        released: each entry is held once more only while they are joined)."""
        parts, self.chunks[kind] = self.chunks[kind], []
        if not parts:
            return (np.zeros(0, np.int32),) * 3 + (np.zeros(0),)
        return tuple(np.concatenate([q[i] for q in parts]) for i in range(4))


def _is_float(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def _table(p: _Parser, kind: str, A: int, S: int, C: int) -> list[sp.csr_matrix]:
    """Per-action sparse tables from the entries, the last specification of a cell winning."""
    ea, er, ec, ev = p.entries(kind)
    key = (ea.astype(np.int64) * S + er) * C + ec  # < A·S·C: the size estimate keeps it in int64
    # last occurrence of each key: unique on the reversed order
    _, first_rev = np.unique(key[::-1], return_index=True)
    del key
    keep = len(ea) - 1 - first_rev
    del first_rev
    a, r, c, v = ea[keep], er[keep], ec[keep], ev[keep]
    del ea, er, ec, ev, keep
    nz = v != 0
    a, r, c, v = a[nz], r[nz], c[nz], v[nz]
    if np.any(v < 0) or np.any(v > 1 + SUM_TOL):
        i = int(np.flatnonzero((v < 0) | (v > 1 + SUM_TOL))[0])
        raise InputError(f"{p.source}: {kind}: action '{p.names['actions'][a[i]]}', "
                         f"{'start' if kind == 'T' else 'end'} state '{p.names['states'][r[i]]}': "
                         f"probability {float(v[i])!r} outside [0, 1]")
    out = []
    for act in range(A):
        sel = a == act
        m = sp.csr_matrix((v[sel], (r[sel], c[sel])), shape=(S, C))
        sums = np.asarray(m.sum(axis=1)).ravel()
        bad = np.flatnonzero(np.abs(sums - 1.0) > SUM_TOL)
        if len(bad):
            s = int(bad[0])
            what = "transition" if kind == "T" else "observation"
            raise InputError(f"{p.source}: {kind}: action '{p.names['actions'][act]}', "
                             f"{'start' if kind == 'T' else 'end'} state '{p.names['states'][s]}': "
                             f"{what} probabilities sum to {float(sums[s])!r}, expected 1 (within {SUM_TOL:g})"
                             + (" — none given" if sums[s] == 0 else "")
                             + (f"; {len(bad)} such rows" if len(bad) > 1 else ""))
        out.append(sp.csr_matrix(sp.diags(1.0 / sums) @ m))
    return out


def _rewards(p: _Parser, T: list[sp.csr_matrix], O: list[sp.csr_matrix]) -> np.ndarray:
    """Expected immediate reward R(a, s), the last specification of each (a, s, s', o) winning."""
    A, S = p.n("actions"), p.n("states")
    R = np.zeros((A, S))
    base_seq = np.zeros((A, S), dtype=np.int64)
    specific: dict[tuple[int, int], list[tuple]] = {}
    for seq, a, s, s2, o, v, form in p.r_records:
        if form == "entry" and s2 is None and o is None:
            R[np.ix_(a, s)] = v
            base_seq[np.ix_(a, s)] = seq
        else:
            for ai in a.tolist():
                for si in s.tolist():
                    specific.setdefault((ai, si), []).append((seq, s2, o, v, form))
    for (ai, si), recs in specific.items():
        base = R[ai, si]
        cells: dict[int, tuple[float | None, dict[int, float] | np.ndarray]] = {}
        for seq, s2, o, v, form in recs:
            if seq < base_seq[ai, si]:
                continue
            ends = range(S) if s2 is None else s2.tolist()
            for e in ends:
                if form == "matrix":
                    cells[e] = (None, np.asarray(v)[e])
                elif form == "row":
                    cells[e] = (None, np.asarray(v))
                elif o is None:
                    cells[e] = (float(v), {})
                else:
                    dflt, spec = cells.get(e, (None, {}))
                    if isinstance(spec, np.ndarray):
                        spec = spec.copy()
                        spec[o] = v
                    else:
                        spec = {**spec, **{int(k): float(v) for k in o.tolist()}}
                    cells[e] = (dflt, spec)
        total = base
        trow = T[ai].getrow(si)
        for e, (dflt, spec) in cells.items():
            pe = trow[0, e]
            if pe == 0:
                continue
            orow = O[ai].getrow(e).toarray().ravel()
            if isinstance(spec, np.ndarray):
                val = float(orow @ spec)
            else:
                d = base if dflt is None else dflt
                val = d + sum(orow[k] * (vk - d) for k, vk in spec.items())
            total += pe * (val - base)
        R[ai, si] = total
    return -R if p.values == "cost" else R


def read_pomdp(path: str | Path) -> PomdpFile:
    """Parse a `.pomdp` file (see the module docstring for the accepted subset)."""
    src = str(path)
    data = read_input_bytes(src, ".pomdp file", MAX_BYTES)
    digest = hashlib.sha256(data).hexdigest()
    if b"\x00" in data:
        off = data.index(b"\x00")
        line = data.count(b"\n", 0, off) + 1
        raise InputError(f"{src}:{line}: a NUL byte at offset {off}: binary data, expected a text "
                         ".pomdp file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise InputError(f"{src}:{line}: not UTF-8/ASCII text (byte {data[e.start]:#04x} at offset "
                         f"{e.start}): expected a text .pomdp file") from None
    del data
    p = _Parser(text, src)
    p.parse()
    missing = [k for k in ("discount", "states", "actions", "observations")
               if (k == "discount" and p.discount is None) or (k != "discount" and k not in p.names)]
    if missing:
        raise InputError(f"{src}: missing {', '.join(missing)} (expected the preamble 'discount:', "
                         "'values:', 'states:', 'actions:', 'observations:')")
    none = [k for k in "TO" if not p.n_entries[k]]
    if none:
        raise InputError(f"{src}: no {none[0]} specification: expected "
                         "transition and observation probabilities (truncated?)")
    A, S, Ob = p.n("actions"), p.n("states"), p.n("observations")
    T = _table(p, "T", A, S, S)
    O = _table(p, "O", A, S, Ob)
    R = _rewards(p, T, O)
    start = p.start if p.start is not None else np.full(S, 1.0 / S)
    assert p.discount is not None
    return PomdpFile(source=src, sha256=digest, discount=p.discount, values=p.values,
                     states=p.names["states"], actions=p.names["actions"],
                     observations=p.names["observations"], named=dict(p.named), start=start,
                     T=tuple(T), O=tuple(O), R=R)


# ---------------------------------------------------------------------------------------------
# a file as a lifedet mission


SUPPORTED = ("lifedet solves a .pomdp file whose non-absorbing states are exactly two hidden "
             "classes (absorbing = a self-loop with probability 1 and reward 0 under every action) "
             "and whose every action either keeps the hidden state (an observation), resets it to "
             "the start distribution, or ends in an absorbing state (a declaration); all "
             "declarations must reset, or all end")
TOL = 1e-9


def classify(pf: PomdpFile) -> dict:
    """How the file maps onto lifedet's tabular model, or an InputError saying what does not fit.

    Returns hidden (state indices), kinds (per action: 'observe' | 'reset' | 'terminal'),
    declaration ('reset' | 'terminal' | None), prior."""
    S, A = pf.n_states, pf.n_actions
    absorbing = np.ones(S, dtype=bool)  # a self-loop of probability 1 and reward 0 under every action
    for a in range(A):
        absorbing &= (np.abs(pf.T[a].diagonal() - 1.0) <= TOL) & (pf.R[a] == 0.0)
    hidden = np.flatnonzero(~absorbing)
    src = pf.source
    if len(hidden) != 2:
        raise InputError(f"{src}: {len(hidden)} non-absorbing states ({S} states, {int(absorbing.sum())} "
                         f"absorbing): not supported. {SUPPORTED}.")
    if pf.start[absorbing].sum() > TOL:
        raise InputError(f"{src}: the start distribution puts mass on an absorbing state: not supported. "
                         f"{SUPPORTED}.")
    prior = pf.start[hidden] / pf.start[hidden].sum()
    kinds = []
    for a in range(A):
        Th = pf.T[a][hidden].toarray()  # (2, S)
        name = pf.actions[a]
        if np.allclose(Th[:, hidden], np.eye(2), atol=TOL, rtol=0):
            kinds.append("observe")
        elif np.all(np.abs(Th[:, absorbing].sum(axis=1) - 1.0) <= TOL):
            kinds.append("terminal")
        elif np.allclose(Th[0], Th[1], atol=TOL, rtol=0) and Th[0, absorbing].sum() <= TOL:
            to = Th[0, hidden]
            if not np.allclose(to, prior, atol=TOL, rtol=0):
                raise InputError(f"{src}: action '{name}' resets the hidden state to {to.tolist()}, not "
                                 f"to the start distribution {prior.tolist()}: not supported. {SUPPORTED}.")
            Oh = pf.O[a][hidden].toarray()
            if not np.allclose(Oh[0], Oh[1], atol=TOL, rtol=0):
                raise InputError(f"{src}: action '{name}' resets the hidden state but its observation "
                                 f"depends on the new state: not supported. {SUPPORTED}.")
            kinds.append("reset")
        else:
            raise InputError(f"{src}: action '{name}' neither keeps the hidden state, resets it to the "
                             f"start distribution, nor ends in an absorbing state: not supported. {SUPPORTED}.")
    decl = {k for k in kinds if k != "observe"}
    if len(decl) > 1:
        raise InputError(f"{src}: some actions reset and others end the problem: not supported. {SUPPORTED}.")
    return {"hidden": hidden, "kinds": kinds, "declaration": decl.pop() if decl else None,
            "prior": prior}


def _toml_str(s: str) -> str:
    return json.dumps(s)  # a JSON string is a valid TOML basic string


def _toml_floats(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in np.asarray(v).ravel()) + "]"


def to_mission_text(pf: PomdpFile) -> str:
    """An equivalent `kind = "tabular"` mission (one volume level): observe actions with the
    file's outcome tables, declarations with their rewards (each declares the hidden class it
    rewards most), the start distribution as the prior, the file's discount. The sha256 of the
    source is recorded in the description."""
    info = classify(pf)
    hidden = info["hidden"]
    hnames = safe_names([pf.states[i] if pf.named["states"] else f"s{i}" for i in hidden], "s")
    anames = list(pf.actions) if pf.named["actions"] else [f"a{i}" for i in range(pf.n_actions)]
    onames = list(pf.observations) if pf.named["observations"] else [f"o{i}" for i in range(pf.n_observations)]
    stem = Path(pf.source).stem or "pomdp"
    lines = [
        f"# Generated by lifedet from {pf.source} (sha256 {pf.sha256}).",
        "# A flat .pomdp file with two hidden states, as a tabular mission: rebuilds the same model.",
        "format_version = 1",
        'kind = "tabular"',
        f"name = {_toml_str(stem)}",
        f"description = {_toml_str(f'from {Path(pf.source).name} (sha256 {pf.sha256[:16]})')}",
        f"discount = {float(pf.discount)!r}",
        f"hidden_states = [{', '.join(_toml_str(h) for h in hnames)}]",
        f"prior = {_toml_floats(info['prior'])}",
    ]
    if info["declaration"] is not None:
        lines += ["", "[choices]", f"declaration = {_toml_str(info['declaration'])}"]
    for a, kind in enumerate(info["kinds"]):
        rew = pf.R[a, hidden]
        lines += ["", "[[actions]]", f"name = {_toml_str(anames[a])}"]
        if kind == "observe":
            lik = pf.O[a][hidden].toarray()
            lik = lik / lik.sum(axis=1, keepdims=True)
            lines += ['kind = "observe"', f"outcomes = [{', '.join(_toml_str(o) for o in onames)}]",
                      "likelihood = [" + ", ".join(_toml_floats(r) for r in lik) + "]"]
        else:
            lines += ['kind = "declare"', f"declares = {_toml_str(hnames[int(np.argmax(rew))])}"]
        lines.append(f"reward = {_toml_floats(rew)}")
    return "\n".join(lines) + "\n"


def load_mission(path: str | Path):
    """(Mission, PomdpFile): the file as a tabular mission, validated by lifedet's loader."""
    from lifedet import mission as M

    pf = read_pomdp(path)
    text = to_mission_text(pf)
    return M.loads(text, source=f"{pf.source} (as a tabular mission)"), pf

