"""Proof that a generated C executor (`lifedet.executor`) is the policy that was verified.

`check_executor` compiles the module in a folder with the system C compiler (`cc -std=c99 -O2
-Wall -Wextra -Werror -pedantic`; no `-lm`, and the object must reference no external symbol:
no libm, no allocator, no library at all), links it with a generated harness, feeds the
harness its queries in bulk (hexadecimal floats on stdin) and compares:

* **Actions, over every double.** `<prefix>action(x, l)` against the exact regions of
  `verify.regions.exact` (rationals) at the real belief b = 1/(1 + e^−l), decided exactly here
  (correctly rounded `decimal` exponentials at growing precision, independent of the
  generator's logarithms). Queried at the doubles on both sides of every exact breakpoint and
  their neighbours (`nextafter` below and above; these are the ends of every region), at every
  threshold of the compiled tables and its neighbours, at ±∞, ±0 and the prior, at every cell
  boundary of the verifier's abstraction (`Subject(model, policy).partition()`, with the
  spec thresholds `lifedet verify` cuts at) and inside every cell; at the prior the action must
  also be the one of the abstraction's prior cell. This is a proof, not a sample: the C lookup is a binary
  search on per-volume thresholds (checked sorted, −∞ first, +∞ last), so its value changes
  only at a threshold t or at the double after it; the exact action changes only at the first
  double above a breakpoint's log-odds (or at 0 and ±∞, where a double lies on a breakpoint).
  Both sets are queried, so between two consecutive queried doubles neither function changes.
* **Updates, bit for bit.** `<prefix>update` against `lifedet.belief.update` (the Python
  reference) on every outcome of every instrument, from beliefs covering every region of
  every volume (both ends and the middle of each exact region, ±∞, ±0, the prior): the
  log-odds must be *bit-identical* (ulp bound 0; the verifier's 1e-9 log-odds widening is not
  needed for the executor) and the status must be the reference's (zero likelihood, the
  mission's rule). Also every outcome's tabled LLR against `log_likelihood_ratio`, the prior,
  informativeness at every volume, resets on accumulation and declarations, bad input.
* **Identity.** The `<prefix>identity` string read from the compiled binary must name the
  policy file's sha256 and the model's fingerprint.

Any difference makes the result fail (`lifedet check-executor` exits 1) and names the volume,
the belief, the expected and the actual action or update.
"""
from __future__ import annotations

import decimal
import math
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lifedet import belief as B
from lifedet import executor as E
from lifedet.errors import InputError
from lifedet.model import ActionKind, Model
from lifedet.policy import AlphaVectorPolicy
from verify.arithmetic import logit
from verify.regions.exact import ExactRegions, VolumeRegions

CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic")
ULP_BOUND = 0  # updates must be bit-identical to lifedet.belief.update
MAX_REPORTED = 25  # differences kept in the result (all are counted)
BULK_VALUES = 2_000_000  # updates per chunk read back from the harness (bounds the memory)
_TINY = 5e-324
_DBL_MAX = 1.7976931348623157e308


# ---------------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class Difference:
    """One place where the C executor differs from what was verified."""

    what: str  # action | abstraction | update | table | identity | build | symbols
    message: str
    volume: int | None = None
    logodds: float | None = None
    expected: str = ""
    actual: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"what": self.what, "message": self.message, "volume": self.volume,
                "logodds": None if self.logodds is None else _hex(self.logodds),
                "belief": None if self.logodds is None else _b(self.logodds),
                "expected": self.expected, "actual": self.actual}


@dataclass(frozen=True)
class ExecutorCheck:
    """The checker's result for one module and one policy (what a report shows)."""

    directory: str
    files: tuple[str, ...]
    sha256: str  # of the module: header bytes then source bytes
    policy: str
    policy_sha256: str
    model_fingerprint: str
    identity: str  # as read from the compiled binary
    compiler: str
    flags: tuple[str, ...] = CFLAGS
    action_queries: int = 0
    update_queries: int = 0
    breakpoints: int = 0  # exact interior breakpoints
    cell_boundaries: int = 0
    ulp_bound: int = ULP_BOUND
    code_bytes: int | None = None  # .text of the module's object
    table_bytes: int | None = None  # read-only data of the module's object
    differences: tuple[Difference, ...] = ()
    n_differences: int = 0
    seconds: float = 0.0
    notes: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return self.n_differences == 0

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "directory": self.directory, "files": list(self.files),
                "sha256": self.sha256, "policy": self.policy, "policy_sha256": self.policy_sha256,
                "model_fingerprint": self.model_fingerprint, "identity": self.identity,
                "compiler": self.compiler, "flags": list(self.flags),
                "action_queries": self.action_queries, "update_queries": self.update_queries,
                "breakpoints": self.breakpoints, "cell_boundaries": self.cell_boundaries,
                "ulp_bound": self.ulp_bound, "code_bytes": self.code_bytes,
                "table_bytes": self.table_bytes, "n_differences": self.n_differences,
                "differences": [d.as_dict() for d in self.differences],
                "seconds": round(self.seconds, 3), "notes": list(self.notes)}

    def render(self) -> str:
        head = (f"executor {', '.join(self.files)} in {self.directory}\n"
                f"  sha256 {self.sha256}\n"
                f"  policy {self.policy} sha256 {self.policy_sha256}\n"
                f"  compiled with {self.compiler}: {' '.join(self.flags)}\n")
        if self.ok:
            return head + (f"EQUAL to the verified regions and the reference update: "
                           f"{self.action_queries:,} action queries ({self.breakpoints:,} exact "
                           f"breakpoints and their neighbours, {self.cell_boundaries:,} cell "
                           f"boundaries), {self.update_queries:,} updates bit-identical "
                           f"({self.seconds:.1f} s)") + "".join(f"\n  note: {n}" for n in self.notes)
        lines = [head + f"DIFFERENT: {self.n_differences:,} difference(s)"
                 + (f", the first {len(self.differences)}:" if self.n_differences > len(self.differences) else ":")]
        lines += [f"  {d.what}: {d.message}" for d in self.differences]
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


class _Found:
    """Differences as they are found (all counted, the first MAX_REPORTED kept)."""

    def __init__(self) -> None:
        self.items: list[Difference] = []
        self.count = 0

    def add(self, d: Difference) -> None:
        self.count += 1
        if len(self.items) < MAX_REPORTED:
            self.items.append(d)


# ---------------------------------------------------------------------------------------------
# exact comparison of a double log-odds with a rational belief


def _hex(v: float) -> str:
    return float(v).hex() if math.isfinite(v) else repr(float(v))


def _b(l: float) -> float:
    if l == math.inf:
        return 1.0
    if l == -math.inf:
        return 0.0
    return 1.0 / (1.0 + math.exp(-l)) if l > -700 else math.exp(l)


def _sign(l: float, n: int, m: int) -> int:
    """sign(1/(1 + e^−l) − n/(n + m)) exactly, for a finite double l and positive n, m: the
    sign of e^l·m − n, with e^l bracketed by a correctly rounded decimal exponential
    D·10^q (so e^l lies within (D ± 1)·10^q), compared in integers."""
    if l == 0.0:
        return (m > n) - (m < n)
    d = decimal.Decimal(l)  # exact
    prec = 40
    while prec <= 5120:
        ctx = decimal.Context(prec=prec, Emax=decimal.MAX_EMAX, Emin=decimal.MIN_EMIN)
        _, digits, q = ctx.exp(d).as_tuple()
        D = int("".join(map(str, digits)))
        lo, hi = (D - 1) * m, (D + 1) * m  # e^l·m in (lo, hi)·10^q
        nn = n
        if q >= 0:
            lo, hi = lo * 10 ** q, hi * 10 ** q
        else:
            nn = n * 10 ** (-q)
        if lo > nn:
            return 1
        if hi < nn:
            return -1
        prec *= 2
    raise ArithmeticError(f"cannot compare e^{l!r} with {n}/{m} at {prec // 2} digits")


class _Line:
    """The exact regions of one volume on the log-odds line, with exact queries.

    For every interior breakpoint p_j the two doubles around its log-odds L_j are found
    exactly: F_j < L_j < C_j, adjacent (L_j is irrational unless p_j = 1/2, where F = C = 0).
    A double l then lies above the breakpoint iff C_j ≤ l: the region of any double follows
    from one sorted search, with no further arithmetic."""

    def __init__(self, vr: VolumeRegions):
        self.vr = vr
        self.nm = [(p.numerator, p.denominator - p.numerator) for p in vr.points[1:-1]]
        sides = [self._side(n, m) for n, m in self.nm]
        self.floor = np.array([f for f, _ in sides], dtype=float)
        self.ceil = np.array([c for _, c in sides], dtype=float)
        half = [j for j, (n, m) in enumerate(self.nm) if n == m]
        self.half = half[0] if half else -1

    @staticmethod
    def _side(n: int, m: int) -> tuple[float, float]:
        if n == m:
            return 0.0, 0.0
        c = _logit_estimate(n, m)
        for _ in range(1000):  # the estimate is within an ulp or two; the bound only stops a bug
            if _sign(c, n, m) < 0:
                c = math.nextafter(c, math.inf)
            elif _sign(math.nextafter(c, -math.inf), n, m) > 0:
                c = math.nextafter(c, -math.inf)
            else:
                return math.nextafter(c, -math.inf), c
        raise ArithmeticError(f"no double found next to log({n}/{m})")

    def rows(self, L: np.ndarray) -> np.ndarray:
        """The exact region row at each double log-odds in L (tie rule of the exact regions)."""
        vr = self.vr
        open_row, point_row = np.array(vr.open_row), np.array(vr.point_row)
        L = np.asarray(L, dtype=float)
        count = np.searchsorted(self.ceil, L, side="right")  # breakpoints below l
        rows = open_row[np.minimum(count, len(open_row) - 1)]
        if self.half >= 0:  # b = 1/2 exactly at l = ±0
            rows = np.where(L == 0.0, point_row[self.half + 1], rows)
        rows = np.where(L == -np.inf, point_row[0], rows)
        return np.where(L == np.inf, point_row[-1], rows)

    @property
    def sides(self) -> np.ndarray:
        """(floor, ceil) doubles of every interior breakpoint's log-odds, shape (n, 2)."""
        return np.stack([self.floor, self.ceil], axis=1)


def _logit_estimate(n: int, m: int) -> float:
    """log(n / m) to about 40 significant digits, also near n = m (the ratio is rounded, not
    the two logarithms subtracted): a start for the exact search, which decides."""
    ctx = decimal.Context(prec=40, Emax=decimal.MAX_EMAX, Emin=decimal.MIN_EMIN)
    return float(ctx.ln(ctx.divide(decimal.Decimal(n), decimal.Decimal(m))))


def _neighbours(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    with np.errstate(over="ignore"):  # nextafter(DBL_MAX, inf) = inf, as wanted
        return np.concatenate([np.nextafter(v, -np.inf), v, np.nextafter(v, np.inf)])


def _unique_bits(v: np.ndarray) -> np.ndarray:
    """Distinct doubles by bit pattern (keeps −0.0 beside 0.0), NaN dropped, sorted by value."""
    v = np.asarray(v, dtype=np.float64)
    v = v[~np.isnan(v)]
    u = np.unique(v.view(np.uint64)).view(np.float64)
    return u[np.argsort(u, kind="stable")]


# ---------------------------------------------------------------------------------------------
# the harness


def _harness(prefix: str) -> str:
    """A C99 driver for the module (`verify/templates/harness.c.j2`): modes identity | tables |
    actions | updates | bulk."""
    env = E.c_environment("verify", "templates")
    return env.get_template("harness.c.j2").render(p=E.c_ident(prefix), P=E.c_ident(prefix.upper()))


class _Build:
    """The compiled module and harness in a temporary folder."""

    def __init__(self, cc: str, files: E.ExecutorFiles, tmp: Path, found: _Found, notes: list[str]):
        self.ok = False
        self.code_bytes: int | None = None
        self.table_bytes: int | None = None
        self.exe = tmp / "harness"
        obj = tmp / "module.o"
        r = _run([cc, *CFLAGS, "-c", str(files.source), "-I", str(files.directory), "-o", str(obj)])
        if r.returncode != 0:
            found.add(Difference("build", f"{files.source.name} does not compile warning-free with "
                                 f"{cc} {' '.join(CFLAGS)}:\n{_tail(r.stderr)}"))
            return
        self._sizes(obj, notes)
        self._symbols(obj, files, found, notes)
        (tmp / "harness.c").write_text(_harness(files.prefix), encoding="utf-8")
        r = _run([cc, *CFLAGS, "-I", str(files.directory), str(tmp / "harness.c"), str(obj), "-o", str(self.exe)])
        if r.returncode != 0:
            found.add(Difference("build", f"the module does not provide the interface of "
                                 f"{files.header.name} (harness build failed):\n{_tail(r.stderr)}"))
            return
        self.ok = True

    def _sizes(self, obj: Path, notes: list[str]) -> None:
        size = shutil.which("size")
        if not size:
            return
        r = _run([size, "-A", str(obj)])
        if r.returncode != 0:
            return
        code = tables = 0
        for ln in r.stdout.splitlines():
            parts = ln.split()
            if len(parts) >= 2 and parts[1].isdigit():
                if parts[0].startswith(".text"):
                    code += int(parts[1])
                elif parts[0].startswith((".rodata", ".data")):
                    tables += int(parts[1])
        self.code_bytes, self.table_bytes = code, tables

    def _symbols(self, obj: Path, files: E.ExecutorFiles, found: _Found, notes: list[str]) -> None:
        nm = shutil.which("nm")
        if not nm:
            notes.append("nm not found: the check that the module calls no library function was skipped")
            return
        r = _run([nm, "-u", str(obj)])
        und = sorted({ln.split()[-1] for ln in r.stdout.splitlines() if ln.strip()})
        und = [s for s in und if not s.startswith(("_GLOBAL_OFFSET_TABLE_", "__stack_chk"))]
        if und:
            found.add(Difference("symbols", f"{files.source.name} is not self-contained: it calls "
                                 f"{', '.join(und)} (no library, allocator or libm call is allowed)"))

    def run(self, mode: str, text: str = "") -> str:
        r = subprocess.run([str(self.exe), mode], input=text, capture_output=True, text=True)
        if r.returncode != 0:
            raise _Crash(mode, r.returncode, r.stderr)
        return r.stdout


class _Crash(Exception):
    def __init__(self, mode: str, code: int, err: str):
        super().__init__(f"the harness crashed in mode '{mode}' (exit {code}){': ' + err.strip() if err.strip() else ''}")


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True)


def _tail(text: str, n: int = 12) -> str:
    lines = text.strip().splitlines()
    return "\n".join(("    " + ln) for ln in lines[:n]) + ("\n    ..." if len(lines) > n else "")


def _compiler_version(cc: str) -> str:
    r = _run([cc, "--version"])
    first = (r.stdout or r.stderr).strip().splitlines()
    return first[0] if first else cc


# ---------------------------------------------------------------------------------------------
# the checks


@dataclass
class _Dump:
    prior: float
    volumes: list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # threshold, at, above per volume
    kind: list[int]
    informative: list[str]
    shift: list[np.ndarray]  # per action: per outcome LLR, NaN = impossible


def _parse_tables(text: str) -> _Dump:
    it = iter(text.splitlines())
    prior = float.fromhex(next(it).split()[1])
    vols, kind, inf, shift = [], [], [], []
    for ln in it:
        f = ln.split()
        if f[0] == "volume":
            n = int(f[2])
            rows = [next(it).split() for _ in range(n)]
            vols.append((np.array([float.fromhex(r[0]) for r in rows]),
                         np.array([int(r[1]) for r in rows]), np.array([int(r[2]) for r in rows])))
        elif f[0] == "action":
            kind.append(int(f[2]))
            n = int(f[3])
            inf.append(f[4] if len(f) > 4 else "")
            shift.append(np.array([math.nan if v == "impossible" else float.fromhex(v)
                                   for v in (next(it).strip() for _ in range(n))]))
    return _Dump(prior, vols, kind, inf, shift)


def _check_tables(d: _Dump, model: Model, found: _Found) -> None:
    """Table contents the behaviour depends on: sorted thresholds, the prior, action kinds,
    informativeness, and every outcome's LLR bit for bit."""
    names = model.action_names
    prior_ref = B.prior_logodds(model.prior)
    if not _same(d.prior, prior_ref):
        found.add(Difference("table", f"prior log-odds: expected {_hex(prior_ref)}, C has {_hex(d.prior)}",
                             expected=_hex(prior_ref), actual=_hex(d.prior)))
    if len(d.volumes) != model.n_volumes or len(d.kind) != model.n_actions:
        found.add(Difference("table", f"the module has {len(d.volumes)} volume levels and {len(d.kind)} "
                             f"actions, the model {model.n_volumes} and {model.n_actions}"))
        return
    for x, (t, _, _) in enumerate(d.volumes):
        if len(t) < 2 or t[0] != -np.inf or t[-1] != np.inf or np.any(np.diff(t) < 0) or np.any(np.isnan(t)):
            found.add(Difference("table", f"volume {x}: thresholds are not sorted from -inf to +inf "
                                 "(the binary search would be meaningless)", volume=x))
    for a in range(model.n_actions):
        if d.kind[a] != int(model.kind[a]):
            found.add(Difference("table", f"action {a} {names[a]}: kind {d.kind[a]}, the model's is "
                                 f"{int(model.kind[a])}", expected=str(int(model.kind[a])), actual=str(d.kind[a])))
        inst = model.kind[a] == ActionKind.INSTRUMENT
        want = "".join("1" if inst and v else "0" for v in model.informative[a])
        if d.informative[a] != want:
            x = next((i for i, (u, v) in enumerate(zip(d.informative[a], want)) if u != v), None)
            found.add(Difference("table", f"action {a} {names[a]}: informative at volume {x} is "
                                 f"{d.informative[a][x:x + 1] or '?'} in C, {want[x:x + 1]} in the model", volume=x))
        ref = B.log_likelihood_ratio(model.obs[a]) if inst else np.zeros(0)
        got = d.shift[a]
        if len(got) != len(ref):
            found.add(Difference("table", f"{names[a]}: {len(got)} outcomes in C, {len(ref)} in the model"))
            continue
        bad = np.flatnonzero(~_same_arr(got, ref))
        for k in bad:
            found.add(Difference("table", f"{names[a]} outcome {k} ({model.outcome_label(a, int(k))}): "
                                 f"log-likelihood ratio {_hex(ref[k])} expected, C has {_hex(got[k])}",
                                 expected=_hex(ref[k]), actual=_hex(got[k])))


def _same(u: float, v: float) -> bool:
    return bool(_same_arr(np.array([u]), np.array([v]))[0])


def _same_arr(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bit-identical doubles (any NaN equals any NaN)."""
    u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    return (u.view(np.uint64) == v.view(np.uint64)) | (np.isnan(u) & np.isnan(v))


def _action_queries(lines: list[_Line], d: _Dump, part, model: Model) -> tuple[list[np.ndarray], int]:
    """Per volume, the doubles where the action is compared (see the module docstring)."""
    prior_l = B.prior_logodds(model.prior)
    specials = np.array([-np.inf, np.inf, 0.0, -0.0, _TINY, -_TINY, _DBL_MAX, -_DBL_MAX, 1.0, -1.0,
                         745.0, -745.0, 1e300, -1e300, prior_l, logit(part.prior_belief)])
    out, n_bnd = [], 0
    for x, ln in enumerate(lines):
        parts = [specials, _neighbours(specials[np.isfinite(specials)])]
        fc = ln.sides
        if len(fc):
            parts += [_neighbours(fc[:, 0]), _neighbours(fc[:, 1])]
            anchors = np.concatenate([[fc[0, 0] - 1.0], fc.mean(axis=1), [fc[-1, 1] + 1.0]])
            parts.append(0.5 * (anchors[:-1] + anchors[1:]))  # inside every region
        if x < len(d.volumes):
            t = d.volumes[x][0]
            parts.append(_neighbours(t[np.isfinite(t)]))
        a, e = int(part.start[x]), int(part.start[x + 1])
        ends = np.concatenate([part.lo[a:e], part.hi[a:e]])
        ends = ends[np.isfinite(ends)]
        n_bnd += len(np.unique(ends))
        parts.append(ends)
        out.append(_unique_bits(np.concatenate(parts)))
    return out, n_bnd


def _cell_interiors(part, x: int) -> tuple[np.ndarray, np.ndarray]:
    """A double inside every open cell of volume x, with the cell's action."""
    a, e = int(part.start[x]), int(part.start[x + 1])
    lo, hi, act = part.lo[a:e], part.hi[a:e], part.action[a:e]
    opn = lo < hi
    lo, hi, act = lo[opn], hi[opn], act[opn]
    with np.errstate(invalid="ignore"):
        mid = np.where(np.isinf(lo) & np.isfinite(hi), hi - 1.0,
                       np.where(np.isinf(hi) & np.isfinite(lo), lo + 1.0, 0.5 * (lo + hi)))
    ok = np.isfinite(mid) & (mid > lo) & (mid < hi)
    return mid[ok], act[ok]


def _check_actions(build: _Build, lines: list[_Line], er: ExactRegions, d: _Dump, part, model: Model,
                   found: _Found, notes: list[str]) -> tuple[int, int]:
    """Compare the C action with the exact regions at every query (and, at the prior, with the
    abstraction's prior cell); returns (queries, distinct cell boundaries among them). Where a
    cell's interior disagrees with the exact regions the abstraction, not the executor, is off
    (by less than its 1e-9 widening): a note, not a difference."""
    queries, n_bnd = _action_queries(lines, d, part, model)
    names = model.action_names
    xs, ls, exp_a, rows_all = [], [], [], []
    n_cell_off = 0
    for x, q in enumerate(queries):
        mid, cell_act = _cell_interiors(part, x)
        q = np.concatenate([q, mid, [d.prior]])
        rows = lines[x].rows(q)
        acts = er.action_of_row[rows]
        n_cell_off += int(np.sum(acts[len(q) - len(mid) - 1:-1] != cell_act))
        xs.append(np.full(len(q), x))
        ls.append(q)
        exp_a.append(acts)
        rows_all.append(rows)
        # the verifier's prior cell stands for the exact prior: the C, at its prior log-odds,
        # must take that action too (the start of every sample)
        want = int(part.action[part.prior_cell[x]])
        if want != int(acts[-1]):
            found.add(Difference("abstraction", f"volume {x}: at the prior log-odds {_hex(d.prior)} the "
                                 f"exact regions give {names[int(acts[-1])]}, at the exact prior "
                                 f"{names[want]} (a breakpoint lies between them)", volume=x,
                                 logodds=d.prior, expected=names[want], actual=names[int(acts[-1])]))
    if n_cell_off:
        notes.append(f"{n_cell_off} abstraction cell(s) whose interior lies in another exact region "
                     "than the cell's action (within the verifier's 1e-9 widening)")
    X, L, A_exp, R = np.concatenate(xs), np.concatenate(ls), np.concatenate(exp_a), np.concatenate(rows_all)
    text = "".join([f"{x} {l.hex()}\n" for x, l in zip(X.tolist(), L.tolist())])  # 'inf' for inf
    got = np.array(build.run("actions", text).split(), dtype=np.int64)
    if len(got) != len(L):
        raise _Crash("actions", 0, f"{len(got)} answers to {len(L)} queries")
    for i in np.flatnonzero(got != A_exp):
        x, l, ea, ga = int(X[i]), float(L[i]), int(A_exp[i]), int(got[i])
        gname = names[ga] if 0 <= ga < len(names) else f"status {ga}"
        found.add(Difference("action", f"volume {x}, log-odds {_hex(l)} (b = {_b(l):.17g}): expected "
                             f"{names[ea]} (action {ea}, exact region row {int(R[i])}), C gives {gname} "
                             f"(action {ga})", volume=x, logodds=l, expected=names[ea], actual=gname))
    return len(L), n_bnd


def _reference_update(model: Model, a: int, x: int, k: int, l: float, llr) -> tuple[int, float]:
    """What lifedet.belief says `update(a, x, k, &l)` must return: (status, l')."""
    prior_l, prior_b = B.prior_logodds(model.prior), float(model.prior[1])
    if math.isnan(l) or not (0 <= a < model.n_actions and 0 <= x < model.n_volumes):
        return E.BAD_INPUT, l
    if model.kind[a] != ActionKind.INSTRUMENT:
        return E.RESET, prior_l
    if not model.informative[a, x]:
        return E.UNINFORMATIVE, l
    if not 0 <= k < len(llr[a]):
        return E.BAD_INPUT, l
    new, _, zero = B.update_one(l, 0.0, float(llr[a][k]), model.zero_likelihood, prior_l, prior_b)
    return (E.ZERO_LIKELIHOOD if zero else E.UPDATED), new


def _fmt_l(l: float) -> str:
    return _hex(l) if math.isfinite(l) else ("nan" if math.isnan(l) else ("inf" if l > 0 else "-inf"))


def _check_point_updates(build: _Build, model: Model, llr, found: _Found) -> int:
    """Every action at every volume from a few beliefs, outcomes at and beyond the ends, bad input."""
    A, X = model.n_actions, model.n_volumes
    beliefs = [B.prior_logodds(model.prior), 1.5, -math.inf, math.inf]
    q: list[tuple[int, int, int, float]] = []
    for a in range(A):
        ks = [0] if model.kind[a] != ActionKind.INSTRUMENT else [0, len(llr[a]) - 1, len(llr[a]), -1]
        for x in range(X):
            q += [(a, x, k, l) for k in ks for l in beliefs]
    q += [(-1, 0, 0, 0.0), (A, 0, 0, 0.0), (0, -1, 0, 0.0), (0, X, 0, 0.0), (0, 0, 0, math.nan),
          (A - 1, X - 1, 0, math.nan)]
    out = build.run("updates", "".join(f"{a} {x} {k} {_fmt_l(l)}\n" for a, x, k, l in q)).splitlines()
    if len(out) != len(q):
        raise _Crash("updates", 0, f"{len(out)} answers to {len(q)} queries")
    names = model.action_names
    for (a, x, k, l), ln in zip(q, out):
        s, v = ln.split()
        got_s, got_l = int(s), float.fromhex(v)
        exp_s, exp_l = _reference_update(model, a, x, k, l, llr)
        if got_s != exp_s or not _same(got_l, exp_l):
            an = names[a] if 0 <= a < A else f"action {a}"
            found.add(Difference("update", f"{an} at volume {x}, outcome {k}, from log-odds {_fmt_l(l)}: "
                                 f"expected {E.STATUS_NAMES.get(exp_s, exp_s)} {_fmt_l(exp_l)}, C gives "
                                 f"{E.STATUS_NAMES.get(got_s, got_s)} {_fmt_l(got_l)}",
                                 volume=x, logodds=l, expected=f"{E.STATUS_NAMES.get(exp_s)} {_fmt_l(exp_l)}",
                                 actual=f"{E.STATUS_NAMES.get(got_s, got_s)} {_fmt_l(got_l)}"))
    return len(q)


def _update_beliefs(lines: list[_Line], model: Model) -> np.ndarray:
    """Beliefs covering every region of every volume: both end doubles and the middle of each
    exact region, and the special values."""
    parts = [np.array([-np.inf, np.inf, 0.0, -0.0, _DBL_MAX, -_DBL_MAX, _TINY, -_TINY,
                       B.prior_logodds(model.prior)])]
    for ln in lines:
        fc = ln.sides
        if len(fc):
            anchors = np.concatenate([[fc[0, 0] - 1.0], fc.mean(axis=1), [fc[-1, 1] + 1.0]])
            parts += [fc.ravel(), 0.5 * (anchors[:-1] + anchors[1:])]
    return _unique_bits(np.concatenate(parts))


def _check_bulk_updates(build: _Build, model: Model, llr, beliefs: np.ndarray, found: _Found) -> int:
    """Every outcome of every instrument from every belief, compared bit for bit with
    `lifedet.belief.update` (streamed back in binary, chunk by chunk)."""
    prior_l, prior_b = B.prior_logodds(model.prior), float(model.prior[1])
    names = model.action_names
    order: list[tuple[int, int]] = []
    for a in model.instruments:
        inf = np.flatnonzero(model.informative[a])
        if len(inf) and len(llr[a]):
            order.append((int(a), int(inf[-1])))
    bl = [l.hex() for l in beliefs.tolist()]
    text = "".join([f"{a} {x} {h}\n" for a, x in order for h in bl])
    total = 0
    with tempfile.TemporaryFile() as fin:
        fin.write(text.encode("ascii"))
        fin.seek(0)
        proc = subprocess.Popen([str(build.exe), "bulk"], stdin=fin, stdout=subprocess.PIPE)
        assert proc.stdout is not None
        try:
            for a, x in order:
                K = len(llr[a])
                per = max(1, BULK_VALUES // K)
                for s in range(0, len(beliefs), per):
                    l = beliefs[s:s + per]
                    raw = proc.stdout.read(len(l) * K * 9)
                    if len(raw) != len(l) * K * 9:
                        raise _Crash("bulk", proc.wait(), "short output")
                    buf = np.frombuffer(raw, dtype=np.uint8).reshape(len(l), 9 * K)
                    got_l = np.ascontiguousarray(buf[:, :8 * K]).view(np.float64)
                    got_s = buf[:, 8 * K:].view(np.int8).astype(np.int64)
                    L = np.broadcast_to(l[:, None], (len(l), K))
                    with np.errstate(invalid="ignore"):
                        exp_l, _, zero = B.update(L, L, llr[a][None, :], model.zero_likelihood,
                                                  prior_l, prior_b)
                    exp_s = np.where(zero, E.ZERO_LIKELIHOOD, E.UPDATED)
                    bad = ~_same_arr(got_l, exp_l) | (got_s != exp_s)
                    for i, k in zip(*np.nonzero(bad)):
                        found.add(Difference(
                            "update", f"{names[a]} outcome {k} ({model.outcome_label(a, int(k))}) at volume {x} "
                            f"from log-odds {_fmt_l(float(l[i]))}: expected {E.STATUS_NAMES[int(exp_s[i, k])]} "
                            f"{_fmt_l(float(exp_l[i, k]))}, C gives {E.STATUS_NAMES.get(int(got_s[i, k]), got_s[i, k])} "
                            f"{_fmt_l(float(got_l[i, k]))}", volume=x, logodds=float(l[i]),
                            expected=_fmt_l(float(exp_l[i, k])), actual=_fmt_l(float(got_l[i, k]))))
                    total += len(l) * K
        finally:
            proc.stdout.close()
            code = proc.wait()
    if code != 0:
        raise _Crash("bulk", code, "")
    return total


def _check_identity(build: _Build, policy_sha: str, model: Model, found: _Found) -> str:
    ident = build.run("identity")
    m = re.search(r"sha256 ([0-9a-f]{64})", ident)
    f = re.search(r"model fingerprint ([0-9a-f]{64})", ident)
    if not m or m.group(1) != policy_sha:
        found.add(Difference("identity", f"the binary says it was generated from policy sha256 "
                             f"{m.group(1) if m else '(none)'}, the policy file's is {policy_sha}",
                             expected=policy_sha, actual=m.group(1) if m else ""))
    if not f or f.group(1) != model.fingerprint:
        found.add(Difference("identity", f"the binary names model fingerprint {f.group(1) if f else '(none)'}, "
                             f"the model's is {model.fingerprint}", expected=model.fingerprint,
                             actual=f.group(1) if f else ""))
    return ident


def _version_note(ident: str) -> list[str]:
    m = re.search(r"; lifedet (\S+);", ident)
    if m and m.group(1) != E.lifedet_version():
        return [f"the module was generated by lifedet {m.group(1)}, this is {E.lifedet_version()}: tables "
                "follow the model as this version computes it (regenerate with the version that verified)"]
    return []


def check_executor(directory: str | Path, policy_path: str | Path, *, mission_path: str | None = None,
                   thresholds: tuple[float, ...] = (), cc: str = "cc") -> ExecutorCheck:
    """Compile the module in `directory` and compare it with the verified regions of the policy
    and the reference update. `thresholds` (beliefs) are cut into the abstraction's cells as
    `lifedet verify` does for its spec set. Unusable input (no module, a bad policy, no
    compiler) raises InputError; a difference is a failing result, never an exception."""
    from lifedet.policy import rebuild_model
    from verify.subject import Subject

    t0 = time.perf_counter()
    files = E.find_module(directory)
    p = str(policy_path)
    policy = AlphaVectorPolicy.load(p)
    _, model = rebuild_model(policy, p, mission_path)
    if model.n_hidden != 2:
        raise InputError(f"{p}: the C executor is defined for two hidden classes")
    exe = shutil.which(cc)
    if exe is None:
        raise InputError(f"no C compiler: '{cc}' is not on PATH (install one, e.g. gcc)")
    policy_sha = E.sha256_file(p)
    found, notes = _Found(), []
    subject = Subject(model, policy, thresholds=tuple(thresholds))
    er = subject.regions  # verify.regions.exact.certify
    notes += [f"lifedet.policy float regions: {m}" for m in er.mismatches]
    lines = [_Line(vr) for vr in er.volumes]
    part = subject.partition()
    llr = [B.log_likelihood_ratio(o) if model.kind[a] == ActionKind.INSTRUMENT else np.zeros(0)
           for a, o in enumerate(model.obs)]
    n_act = n_upd = n_bnd = 0
    ident = ""
    with tempfile.TemporaryDirectory(prefix="lifedet-check-executor-") as tmp:
        build = _Build(exe, files, Path(tmp), found, notes)
        if build.ok:
            try:
                ident = _check_identity(build, policy_sha, model, found)
                notes += _version_note(ident)
                dump = _parse_tables(build.run("tables"))
                _check_tables(dump, model, found)
                n_act, n_bnd = _check_actions(build, lines, er, dump, part, model, found, notes)
                n_upd = _check_point_updates(build, model, llr, found)
                n_upd += _check_bulk_updates(build, model, llr, _update_beliefs(lines, model), found)
            except _Crash as e:
                found.add(Difference("build", f"the executor failed at run time: {e}"))
    return ExecutorCheck(directory=str(files.directory), files=(files.header.name, files.source.name),
                         sha256=files.sha256, policy=p, policy_sha256=policy_sha,
                         model_fingerprint=model.fingerprint, identity=ident,
                         compiler=_compiler_version(cc), action_queries=n_act, update_queries=n_upd,
                         breakpoints=sum(len(ln.nm) for ln in lines), cell_boundaries=n_bnd,
                         code_bytes=build.code_bytes, table_bytes=build.table_bytes,
                         differences=tuple(found.items), n_differences=found.count,
                         seconds=time.perf_counter() - t0, notes=tuple(notes))
