"""Proof that a generated C executor (`lifedet.executor`) is the policy that was verified.

`check_executor` proves a module in a folder equal to the policy in two steps.

1. **The text is the generator's.** The module is regenerated from the policy file (tables by
   `lifedet.executor.build_tables`, text by its templates) and both files must be *identical*
   to what the generator writes — byte for byte, except that CRLF line ends (a Windows
   checkout) count as LF. Three strings are taken from the module's own identity string, the
   policy's file name, the generating lifedet version and the recorded command: they are
   provenance only, and the generator escapes them into a comment and a string literal, so
   no value of them changes a token of the code or of a table. Identity, not token identity
   after reformatting, because the generator is deterministic (the same policy file writes the
   same bytes anywhere), so a reviewer can diff and hash the very bytes that fly, and a
   reformatted module is simply regenerated; a parser that tolerated layout would itself need
   proving. The first differing line is the finding (`file:line`, expected and found text). A
   module that differs is **never compiled or run**: the checker executes only code it wrote.
   Before that, the sources are read through `lifedet.fileio.read_input_bytes` (regular files
   inside the folder, bounded) and may include only their own header and `<stdint.h>`,
   `<float.h>`, `<limits.h>`, `<math.h>` (anything else — another file, a computed include,
   `__has_include`, `_Pragma` — is unusable input naming the file and line).
2. **The compiled code behaves as the verified policy, at every point.** The regenerated text
   is compiled in a private folder with the system C compiler (`cc -std=c99 -O2 -Wall -Wextra
   -Werror -pedantic`; no `-lm`, and the object must reference no external symbol), linked with
   a harness (`verify/templates/harness.c.j2`) and run under a CPU-time, wall-time and memory
   limit; compiler output is summarised, never echoed. Because the code is now known, the
   comparison below covers every input, not only the queried ones:

   * **Actions, over every double.** `<prefix>action(x, l)` against the exact regions of
     `verify.regions.exact` (rationals) at the real belief b = 1/(1 + e^−l), decided exactly
     here (correctly rounded `decimal` exponentials at growing precision, independent of the
     generator's logarithms). Queried at the doubles on both sides of every exact breakpoint
     and their neighbours, at every threshold of the compiled tables and its neighbours, at
     ±∞, ±0 and the prior, at every cell boundary of the verifier's abstraction
     (`Subject(model, policy).partition()`, with the spec thresholds `lifedet verify` cuts at)
     and inside every cell; at the prior the action must also be the one of the abstraction's
     prior cell. The generated lookup is a binary search on per-volume thresholds (checked
     sorted, −∞ first, +∞ last), so its value changes only at a threshold t or at the double
     after it; the exact action changes only at the first double above a breakpoint's
     log-odds (or at 0 and ±∞). Both sets are queried, so between two consecutive queried
     doubles neither function changes.
   * **Updates, bit for bit, for every outcome, volume and belief.** In the generated code
     `<prefix>update(a, x, k, &l)` depends on the volume x only through the range check and
     `informative[a][x]`, and for an informative use computes l + s with s =
     `group_llr[outcome_group[outcome_start[a] + k]]` — one IEEE-754 addition, the operation
     `lifedet.belief.update` performs — except where s and l are opposite infinities or the
     outcome is impossible under both classes (the mission's zero-likelihood rule). So it
     equals the reference at every (a, x, k, l) once (i) every outcome's s equals
     `log_likelihood_ratio` bit for bit (the tables are dumped from the binary and compared
     per outcome), (ii) `informative` and the action kinds equal the model's at every (a, x),
     and (iii) the compiler translates that addition and those branches faithfully. One volume
     would thus suffice; the harness nevertheless runs every outcome of every instrument at
     every volume from ±∞, ±0 and the prior (uninformative volumes must leave l unchanged),
     and at the last informative volume from both end doubles and the middle of every exact
     region, the extreme doubles and the prior: the log-odds must be *bit-identical* (ulp
     bound 0) and the status the reference's. Also resets on accumulation and declarations,
     and bad input.
   * **Identity.** The `<prefix>identity` string read from the compiled binary must name the
     policy file's sha256 and the model's fingerprint.

**Proved**: the module's tables and code are those the generator writes for the verified
policy, and, compiled by this compiler with these flags, its action equals the exact regions
at every double log-odds and its update equals `lifedet.belief.update` bit for bit for every
outcome, volume and belief. **Assumed**: the C compiler translates C99 faithfully — here its
translation is checked on every query above, not proved — and the flight build uses a C99
compiler with IEEE-754 doubles, round-to-nearest and `FLT_EVAL_METHOD == 0` (the module
refuses to compile otherwise); and the checker's own reference code (`lifedet.belief`,
`verify.regions.exact`), tested elsewhere.

Any difference makes the result fail (`lifedet check-executor` exits 1) and names the line, or
the volume, the belief, the expected and the actual action or update.
"""
from __future__ import annotations

import dataclasses
import decimal
import math
import re
import shutil
import subprocess
import tempfile
import threading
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
STD_HEADERS = ("stdint.h", "float.h", "limits.h", "math.h")  # all the generated module includes
# limits of every child process: (CPU seconds, wall seconds, address space in bytes)
COMPILE_LIMITS = (120, 240, 4 * 2**30)
RUN_LIMITS = (120, 240, 1 * 2**30)
TOOL_LIMITS = (20, 40, 1 * 2**30)  # cc --version, nm, size
_TINY = 5e-324
_DBL_MAX = 1.7976931348623157e308

PROVED = ("the module's tables and code are byte for byte those the generator writes for the verified "
          "policy", "compiled: its action equals the exact regions at every double log-odds of every "
          "volume, and its update equals lifedet.belief.update bit for bit for every outcome, volume and belief")
ASSUMED = ("the C compiler translates C99 faithfully (its translation is checked on every query, not "
           "proved); the flight build uses IEEE-754 doubles with round-to-nearest and FLT_EVAL_METHOD == 0 "
           "(the module refuses to compile otherwise)",)


# ---------------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class Difference:
    """One place where the C executor differs from what was verified."""

    what: str  # code | action | abstraction | update | table | identity | build | symbols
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
    code_equal: bool = False  # the text is the generator's (only then is it compiled)
    code_lines: int = 0  # lines of the two files compared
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
    text_seconds: float = 0.0  # reading, regenerating and comparing the text (of `seconds`)
    notes: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return self.n_differences == 0 and self.code_equal

    @property
    def proved(self) -> tuple[str, ...]:
        """What this result establishes (nothing when it fails)."""
        return PROVED if self.ok else ()

    @property
    def assumed(self) -> tuple[str, ...]:
        return ASSUMED

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "directory": self.directory, "files": list(self.files),
                "sha256": self.sha256, "policy": self.policy, "policy_sha256": self.policy_sha256,
                "model_fingerprint": self.model_fingerprint, "identity": self.identity,
                "compiler": self.compiler, "flags": list(self.flags),
                "code_equal": self.code_equal, "code_lines": self.code_lines,
                "action_queries": self.action_queries, "update_queries": self.update_queries,
                "breakpoints": self.breakpoints, "cell_boundaries": self.cell_boundaries,
                "ulp_bound": self.ulp_bound, "code_bytes": self.code_bytes,
                "table_bytes": self.table_bytes, "n_differences": self.n_differences,
                "differences": [d.as_dict() for d in self.differences],
                "proved": list(self.proved), "assumed": list(self.assumed),
                "seconds": round(self.seconds, 3), "text_seconds": round(self.text_seconds, 3),
                "notes": list(self.notes)}

    def render(self) -> str:
        code = (f"IDENTICAL to the generator's output for this policy ({self.code_lines:,} lines)"
                if self.code_equal else "DIFFERENT from the generator's output for this policy (not compiled)")
        head = (f"executor {', '.join(self.files)} in {self.directory}\n"
                f"  sha256 {self.sha256}\n"
                f"  policy {self.policy} sha256 {self.policy_sha256}\n"
                f"  code {code}\n"
                + (f"  compiled with {self.compiler}: {' '.join(self.flags)}\n" if self.code_equal else ""))
        tail = [f"  note: {n}" for n in self.notes] + [f"  assumed: {a}" for a in self.assumed]
        if self.ok:
            return "\n".join([head + (f"EQUAL to the verified regions and the reference update: "
                                      f"{self.action_queries:,} action queries ({self.breakpoints:,} exact "
                                      f"breakpoints and their neighbours, {self.cell_boundaries:,} cell "
                                      f"boundaries), {self.update_queries:,} updates bit-identical "
                                      f"({self.seconds:.1f} s)")]
                             + [f"  proved: {p}" for p in self.proved] + tail)
        lines = [head + f"DIFFERENT: {self.n_differences:,} difference(s)"
                 + (f", the first {len(self.differences)}:" if self.n_differences > len(self.differences) else ":")]
        lines += [f"  {d.what}: {d.message}" for d in self.differences]
        return "\n".join(lines + tail)

    def report_rows(self) -> dict[str, Any]:
        """The report's 'Onboard executor' table (`lifedet report --executor`)."""
        return {"equal": "yes" if self.ok else "NO", "module sha256": self.sha256, "files": ", ".join(self.files),
                "checker": "tables and code identical to the generator's output, compiled behaviour equal to "
                           "the verified regions and update" if self.ok else
                           f"{self.n_differences} differences — the module does NOT implement the policy"
                           + ("" if self.code_equal else " (its text is not the generator's; not compiled)"),
                "proved": "; ".join(self.proved) or "nothing (the check failed)",
                "assumed": "; ".join(self.assumed),
                "action queries": self.action_queries, "update queries": self.update_queries,
                "compiler": f"{self.compiler} {' '.join(self.flags)}",
                "identity in the binary": self.identity}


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
# the module's text: what it may include, and whether it is the generator's


_TRIGRAPHS = {"=": "#", "(": "[", "/": "\\", ")": "]", "'": "^", "<": "{", "!": "|", ">": "}", "-": "~"}
_INCLUDES = ("include", "include_next", "import", "embed")  # the directives that read a file
_FILE_NAMING = re.compile(r"\b(__has_include(?:_next)?|_Pragma)\b")
_STRINGS = re.compile(r'"(?:\\.|[^"\\])*"' r"|'(?:\\.|[^'\\])*'")


def _logical_lines(text: str) -> list[tuple[int, str]]:
    """(first physical line, text) of each logical line as the preprocessor sees it: trigraphs
    replaced, backslash-newlines spliced, each comment replaced by one space (so a directive
    after a comment that spans lines belongs to the line the comment began on)."""
    text = re.sub(r"\?\?([=(/)'<!>-])", lambda m: _TRIGRAPHS[m.group(1)], text.replace("\r\n", "\n"))
    out: list[tuple[int, str]] = []
    cur: list[str] = []
    line = start = 1
    state = ""  # "" code, "/*" block comment, "//" line comment, '"' or "'" a literal
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c == "\\" and text.startswith("\n", i + 1):  # splice, in every state
            i, line = i + 2, line + 1
            continue
        if state == "/*":
            if text.startswith("*/", i):
                state, i = "", i + 2
                continue
            line += c == "\n"
            i += 1
            continue
        if c == "\n":
            if state in ("", "//", '"', "'"):  # a literal cannot span lines: the compiler refuses it
                out.append((start, "".join(cur)))
                cur, state, line, start = [], "", line + 1, line + 1
            i += 1
            continue
        if state == "//":
            i += 1
        elif state in ('"', "'"):
            step = 2 if c == "\\" and i + 1 < n and text[i + 1] != "\n" else 1
            cur.append(text[i:i + step])
            state = "" if c == state else state
            i += step
        elif text.startswith("/*", i) or text.startswith("//", i):
            state = text[i:i + 2]
            cur.append(" ")
            i += 2
        else:
            state = c if c in "\"'" else ""
            cur.append(c)
            i += 1
    out.append((start, "".join(cur)))
    return out


def _printable(text: str, limit: int = 160) -> str:
    """Module text safe to print on one line (escaped, shortened)."""
    t = text.encode("ascii", "backslashreplace").decode("ascii")
    t = "".join(ch if 32 <= ord(ch) < 127 else f"\\x{ord(ch):02x}" for ch in t)
    return t if len(t) <= limit else t[:limit] + "..."


def check_includes(name: str, text: str, prefix: str) -> None:
    """An InputError naming `name:line` if the text includes anything but the module's own
    header and the standard headers it needs, or names a file some other way."""
    allowed = {f'"{prefix}executor.h"'} | {f"<{h}>" for h in STD_HEADERS}
    for line, t in _logical_lines(text):
        m = re.match(r"\s*(?:#|%:)\s*([A-Za-z_]\w*)\s*(.*)", t, flags=re.S)
        if m and m.group(1) in _INCLUDES and (m.group(1) != "include" or m.group(2).strip() not in allowed):
            raise InputError(f"{name}:{line}: #{m.group(1)} {_printable(m.group(2).strip())}: the module may "
                             f"include only its own header {prefix}executor.h and <{'>, <'.join(STD_HEADERS)}>")
        if m and m.group(1) == "pragma":
            raise InputError(f"{name}:{line}: #pragma: the generated module has none (a pragma can name a file)")
        f = _FILE_NAMING.search(_STRINGS.sub('""', t))
        if f:
            raise InputError(f"{name}:{line}: {f.group(1)}: the generated module has none (it names another file)")


def _context(lines: list[str], i: int) -> str:
    """The declaration a line belongs to: the nearest line above it that starts a definition."""
    if lines[i][:1].isalpha() or lines[i].startswith("#"):
        return ""
    for ln in reversed(lines[:i]):
        if ln[:1].isalpha() or ln.startswith("#"):
            return f" (in `{_printable(ln.rstrip(' {'), 80)}`)"
    return ""


def compare_text(name: str, expected: str, actual: bytes) -> Difference | None:
    """The first line where the module's file differs from the generator's text (CRLF line
    ends read as LF), or None when they are identical."""
    try:
        got = actual.decode("utf-8").replace("\r\n", "\n")
    except UnicodeDecodeError as e:
        return Difference("code", f"{name}: not UTF-8 text at byte {e.start} (the generator writes ASCII)")
    if got == expected:
        return None
    exp_l, got_l = expected.split("\n"), got.split("\n")
    i = next((k for k, (u, v) in enumerate(zip(exp_l, got_l)) if u != v), min(len(exp_l), len(got_l)))
    if i >= len(got_l):
        msg = f"{name}:{i + 1}: the file ends here; the generator writes {len(exp_l):,} lines"
        e_txt, g_txt = exp_l[i], ""
    elif i >= len(exp_l):
        msg = f"{name}:{i + 1}: the generator's text ends at line {len(exp_l):,}; the file goes on"
        e_txt, g_txt = "", got_l[i]
    else:
        e_txt, g_txt = exp_l[i], got_l[i]
        msg = (f"{name}:{i + 1} differs from the generator's output for this policy{_context(exp_l, i)}: "
               f"expected `{_printable(e_txt)}`, found `{_printable(g_txt)}`")
    return Difference("code", msg, expected=_printable(e_txt), actual=_printable(g_txt))


# ---------------------------------------------------------------------------------------------
# the harness, and child processes under limits


def _harness(prefix: str) -> str:
    """A C99 driver for the module (`verify/templates/harness.c.j2`): modes identity | tables |
    actions | updates | bulk."""
    env = E.c_environment("verify", "templates")
    return env.get_template("harness.c.j2").render(p=E.c_ident(prefix), P=E.c_ident(prefix.upper()))


def _limiter(limits: tuple[int, int, int]):
    """A preexec function setting the CPU-time and address-space limits (POSIX; elsewhere only
    the wall-time limit applies). Never above the limits the checker itself runs under."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        return None
    cpu, _, memory = limits
    todo = []
    for kind, want in ((resource.RLIMIT_CPU, cpu), (resource.RLIMIT_AS, memory), (resource.RLIMIT_CORE, 0)):
        _, hard = resource.getrlimit(kind)
        v = want if hard == resource.RLIM_INFINITY else min(want, hard)
        todo.append((kind, v))

    def set_limits() -> None:
        for kind, v in todo:
            resource.setrlimit(kind, (v, v))
    return set_limits


class _Crash(Exception):
    def __init__(self, mode: str, code: int, err: str):
        super().__init__(f"the harness crashed in mode '{mode}' (exit {code}){': ' + err.strip() if err.strip() else ''}")


def _run(cmd: list[str], limits: tuple[int, int, int], text: str | None = None,
         cwd: Path | None = None) -> subprocess.CompletedProcess:
    """`cmd` with its output captured, under `limits`; a child over its time is killed and
    reported as exit code -9 with a line saying so on stderr."""
    try:
        return subprocess.run(cmd, input=text, capture_output=True, text=True, cwd=cwd, timeout=limits[1],
                              preexec_fn=_limiter(limits))
    except subprocess.TimeoutExpired:
        return subprocess.CompletedProcess(cmd, -9, "", f"killed after the wall-time limit of {limits[1]} s")


def _limit_text(code: int, limits: tuple[int, int, int]) -> str:
    if code in (-9, -24):  # SIGKILL (CPU hard limit, our timeout), SIGXCPU
        return f" (killed: over the limit of {limits[0]} s CPU / {limits[1]} s wall time)"
    return ""


_DIAG = re.compile(r"^(?P<file>[^:\n]+):(?P<line>\d+):(?:(?P<col>\d+):)? (?P<kind>fatal error|error|warning|note): (?P<msg>.*)$")


def compiler_summary(output: str, build: Path, names: tuple[str, ...], shown: int = 8) -> str:
    """The compiler's diagnostics reduced to those located in the module's (or the harness's)
    own files, re-labelled with the file name; everything else — lines quoting system headers
    or any other file — is only counted, never printed."""
    keep: list[str] = []
    other, n = 0, {"error": 0, "warning": 0}
    for ln in output.splitlines():
        m = _DIAG.match(ln)
        if m is None:
            other += bool(ln.strip())
            continue
        kind = "error" if m["kind"].endswith("error") else m["kind"]
        if kind in n:
            n[kind] += 1
        p = Path(m["file"])
        inside = p.name in names and (not p.is_absolute() or p.parent == build)
        if inside and kind != "note" and len(keep) < shown:
            keep.append(f"    {p.name}:{m['line']}: {kind}: {_printable(m['msg'])}")
        elif not inside:
            other += 1
    head = f"    {n['error']} error(s), {n['warning']} warning(s)"
    tail = [f"    ({other} other line(s) of compiler output not shown)"] if other else []
    return "\n".join([head, *keep, *tail])


class _Build:
    """The module's (verified) text compiled with the harness in a private temporary folder:
    nothing of the user's folder is on the include path."""

    def __init__(self, cc: str, prefix: str, texts: dict[str, str], tmp: Path, found: _Found, notes: list[str]):
        self.ok = False
        self.code_bytes: int | None = None
        self.table_bytes: int | None = None
        self.exe = tmp / "harness"
        for name, text in texts.items():
            (tmp / name).write_text(text, encoding="utf-8")
        (tmp / "harness.c").write_text(_harness(prefix), encoding="utf-8")
        names = (*texts, "harness.c")
        src = f"{prefix}executor.c"
        obj = tmp / "module.o"
        r = _run([cc, *CFLAGS, "-c", src, "-I", ".", "-o", obj.name], COMPILE_LIMITS, cwd=tmp)
        if r.returncode != 0:
            found.add(Difference("build", f"{src} does not compile warning-free with {cc} {' '.join(CFLAGS)}"
                                 f"{_limit_text(r.returncode, COMPILE_LIMITS)}:\n"
                                 f"{compiler_summary(r.stderr + r.stdout, tmp, names)}"))
            return
        self._sizes(obj)
        if not self._symbols(obj, src, found, notes):
            return  # calls a library: not run
        r = _run([cc, *CFLAGS, "-I", ".", "harness.c", obj.name, "-o", self.exe.name], COMPILE_LIMITS, cwd=tmp)
        if r.returncode != 0:
            found.add(Difference("build", f"the module does not provide the interface of {prefix}executor.h "
                                 f"(harness build failed{_limit_text(r.returncode, COMPILE_LIMITS)}):\n"
                                 f"{compiler_summary(r.stderr + r.stdout, tmp, names)}"))
            return
        self.ok = True

    def _sizes(self, obj: Path) -> None:
        size = shutil.which("size")
        if not size:
            return
        r = _run([size, "-A", str(obj)], TOOL_LIMITS)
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

    def _symbols(self, obj: Path, src: str, found: _Found, notes: list[str]) -> bool:
        nm = shutil.which("nm")
        if not nm:
            notes.append("nm not found: the check that the module calls no library function was skipped")
            return True
        r = _run([nm, "-u", str(obj)], TOOL_LIMITS)
        und = sorted({ln.split()[-1] for ln in r.stdout.splitlines() if ln.strip()})
        und = [s for s in und if not s.startswith(("_GLOBAL_OFFSET_TABLE_", "__stack_chk"))]
        if und:
            found.add(Difference("symbols", f"{src} is not self-contained: it calls "
                                 f"{', '.join(_printable(s, 60) for s in und)} (no library, allocator or libm "
                                 "call is allowed)"))
        return not und

    def run(self, mode: str, text: str = "") -> str:
        r = _run([str(self.exe), mode], RUN_LIMITS, text=text)
        if r.returncode != 0:
            raise _Crash(mode, r.returncode, _limit_text(r.returncode, RUN_LIMITS) or _printable(r.stderr))
        return r.stdout

    def stream(self, mode: str, stdin) -> subprocess.Popen:
        """The harness reading `stdin` (a file), its stdout a pipe, killed at the wall-time limit."""
        proc = subprocess.Popen([str(self.exe), mode], stdin=stdin, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, preexec_fn=_limiter(RUN_LIMITS))
        timer = threading.Timer(RUN_LIMITS[1], proc.kill)
        timer.daemon = True
        timer.start()
        proc.timer = timer  # type: ignore[attr-defined]
        return proc


def _compiler_version(cc: str) -> str:
    r = _run([cc, "--version"], TOOL_LIMITS)
    first = (r.stdout or r.stderr).strip().splitlines()
    return _printable(first[0], 120) if first else cc


# ---------------------------------------------------------------------------------------------
# the checks


@dataclass
class _Dump:
    prior: float
    volumes: list[tuple[np.ndarray, np.ndarray, np.ndarray]]  # threshold, at, above per volume
    kind: list[int]
    informative: list[str]
    shift: list[np.ndarray]  # per action: per outcome LLR, NaN = impossible
    lost: list[str]  # per action: '1' where a run loses the sample ('' without resources)


def _parse_tables(text: str) -> _Dump:
    it = iter(text.splitlines())
    prior = float.fromhex(next(it).split()[1])
    vols, kind, inf, shift, lost = [], [], [], [], []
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
            lost.append(f[5] if len(f) > 5 else "")
            shift.append(np.array([math.nan if v == "impossible" else float.fromhex(v)
                                   for v in (next(it).strip() for _ in range(n))]))
    return _Dump(prior, vols, kind, inf, shift, lost)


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
        if model.states is not None:  # where a run loses the sample (age): the update resets
            want = "".join("1" if inst and model.ends_at(a, x) else "0" for x in range(model.n_volumes))
            if d.lost[a] != want:
                x = next((i for i, (u, v) in enumerate(zip(d.lost[a], want)) if u != v), len(want))
                found.add(Difference("table", f"action {a} {names[a]}: sample lost at volume {x} is "
                                     f"{d.lost[a][x:x + 1] or '?'} in C, {want[x:x + 1]} in the model", volume=x))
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


def _check_states(build: "_Build", model: Model, found: _Found) -> None:
    """`state(v, e, g[, c])` on every (volume, energy, age[, counter]) and one step beyond each
    end: the model's index inside, BAD_INPUT outside. With a counter also `outcomes_after` on
    every status and counter level (`_check_counts`)."""
    sp = model.space
    got = [int(v) for v in build.run("states").split()]
    want = []
    counts = range(-1, sp.n_count + 1) if sp.has_count else (None,)
    for v in range(-1, sp.n_volume + 1):
        for e in range(-1, sp.n_energy + 1):
            for g in range(-1, sp.n_age + 1):
                for c in counts:
                    inside = (0 <= v < sp.n_volume and 0 <= e < sp.n_energy and 0 <= g < sp.n_age
                              and (c is None or 0 <= c < sp.n_count))
                    want.append(int(sp.encode(v, e, g, c or 0)) if inside else E.BAD_INPUT)
    if got != want:
        i = next((i for i, (u, w) in enumerate(zip(got, want)) if u != w), min(len(got), len(want)))
        found.add(Difference("table", f"state(): query {i} gives {got[i:i + 1] or '?'}, the model's "
                             f"index is {want[i:i + 1] or '?'} ({len(got)} answers to {len(want)} queries)"))
    if sp.has_count:
        _check_counts(build, model, found)


def _check_counts(build: "_Build", model: Model, found: _Found) -> None:
    """`outcomes_after(status, c)` on statuses −2..5 and counters −1..levels: the rule of
    `lifedet.rules.counter_next`; and that rule, fed the status the update returns for each
    instrument run (`_reference_update`'s cases), gives the counter of the model's successor
    state, at every state: the caller that follows the header's instructions carries the
    model's counter."""
    sp = model.space
    n = sp.n_count

    def rule(st: int, c: int) -> int:
        if not 0 <= c < n or st not in (E.RESET, E.UNINFORMATIVE, E.UPDATED, E.ZERO_LIKELIHOOD):
            return E.BAD_INPUT
        return 0 if st == E.RESET else c if st == E.UNINFORMATIVE else min(c + 1, n - 1)

    got = [int(v) for v in build.run("counts").split()]
    want = [rule(st, c) for st in range(-2, 6) for c in range(-1, n + 1)]
    if got != want:
        i = next((i for i, (u, w) in enumerate(zip(got, want)) if u != w), min(len(got), len(want)))
        found.add(Difference("table", f"outcomes_after(): query {i} gives {got[i:i + 1] or '?'}, the "
                             f"counter rule gives {want[i:i + 1] or '?'}"))
        return
    for a in model.instruments:  # the C answers are the rule's: check the rule against the model
        for x in range(model.n_volumes):
            st = (E.RESET if model.ends_at(a, x) else E.UPDATED if model.informative[a, x]
                  else E.UNINFORMATIVE)
            after, c_next = rule(st, int(sp.count[x])), int(sp.count[int(model.next_volume[a, x])])
            if after != c_next:
                found.add(Difference("table", f"{model.action_names[a]} at {sp.label(x)}: the counter "
                                     f"after the update is {after}, the model's successor has {c_next}"))
                return


def _reference_update(model: Model, a: int, x: int, k: int, l: float, llr) -> tuple[int, float]:
    """What lifedet.belief says `update(a, x, k, &l)` must return: (status, l')."""
    prior_l, prior_b = B.prior_logodds(model.prior), float(model.prior[1])
    if math.isnan(l) or not (0 <= a < model.n_actions and 0 <= x < model.n_volumes):
        return E.BAD_INPUT, l
    if model.kind[a] != ActionKind.INSTRUMENT or model.ends_at(a, x):  # a new sample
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


def _sweep_beliefs(model: Model) -> np.ndarray:
    """The beliefs every outcome is updated from at every volume: both infinities and zeros
    (the branches of the update) and the prior (where every sample starts)."""
    return _unique_bits(np.array([-np.inf, np.inf, 0.0, -0.0, B.prior_logodds(model.prior)]))


def _bulk_jobs(model: Model, llr, beliefs: np.ndarray) -> list[tuple[int, int, np.ndarray]]:
    """(instrument, volume, beliefs) for the bulk comparison: every instrument at every volume
    from `_sweep_beliefs`, and at its last informative volume from `beliefs` (every region)."""
    sweep = _sweep_beliefs(model)
    jobs = []
    for a in model.instruments:
        a = int(a)
        if not len(llr[a]):
            continue
        inf = np.flatnonzero(model.informative[a])
        if len(inf):
            jobs.append((a, int(inf[-1]), beliefs))
        jobs += [(a, x, sweep) for x in range(model.n_volumes)]
    return jobs


def _check_bulk_updates(build: _Build, model: Model, llr, jobs: list[tuple[int, int, np.ndarray]],
                        found: _Found) -> int:
    """Every outcome of the job's instrument at its volume from each of its beliefs, compared
    bit for bit with `lifedet.belief.update` (an uninformative use must leave the belief
    unchanged), streamed back in binary, chunk by chunk."""
    prior_l, prior_b = B.prior_logodds(model.prior), float(model.prior[1])
    names = model.action_names
    text = "".join([f"{a} {x} {h}\n" for a, x, bl in jobs for h in [v.hex() for v in bl.tolist()]])
    total = 0
    with tempfile.TemporaryFile() as fin:
        fin.write(text.encode("ascii"))
        fin.seek(0)
        proc = build.stream("bulk", fin)
        assert proc.stdout is not None
        try:
            for a, x, beliefs in jobs:
                K = len(llr[a])
                per = max(1, BULK_VALUES // K)
                for s in range(0, len(beliefs), per):
                    l = beliefs[s:s + per]
                    raw = proc.stdout.read(len(l) * K * 9)
                    if len(raw) != len(l) * K * 9:
                        code = proc.wait()
                        raise _Crash("bulk", code, _limit_text(code, RUN_LIMITS) or "short output")
                    buf = np.frombuffer(raw, dtype=np.uint8).reshape(len(l), 9 * K)
                    got_l = np.ascontiguousarray(buf[:, :8 * K]).view(np.float64)
                    got_s = buf[:, 8 * K:].view(np.int8).astype(np.int64)
                    L = np.ascontiguousarray(np.broadcast_to(l[:, None], (len(l), K)))
                    if model.ends_at(a, x):  # the sample is lost: every outcome resets
                        exp_l = np.full(L.shape, prior_l)
                        exp_s = np.full(L.shape, E.RESET)
                    elif model.informative[a, x]:
                        with np.errstate(invalid="ignore"):
                            exp_l, _, zero = B.update(L, L, llr[a][None, :], model.zero_likelihood,
                                                      prior_l, prior_b)
                        exp_s = np.where(zero, E.ZERO_LIKELIHOOD, E.UPDATED)
                    else:
                        exp_l, exp_s = L, np.full(L.shape, E.UNINFORMATIVE)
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
            proc.timer.cancel()  # type: ignore[attr-defined]
    if code != 0:
        raise _Crash("bulk", code, _limit_text(code, RUN_LIMITS))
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


def _expected_text(files: E.ExecutorFiles, rec: dict[str, str] | None, policy: AlphaVectorPolicy, policy_path: str,
                   policy_sha: str, mission, model: Model, mission_path: str | None) -> dict[str, str]:
    """The two files as the generator writes them for this policy, with the provenance strings
    the module records (file name, lifedet version, command: comments and a string literal
    only, escaped by the generator, so they change no token of code or tables)."""
    prov = E.provenance(policy, policy_path, mission, model, mission_path, files.prefix, policy_sha256=policy_sha)
    if rec is not None:
        prov = dataclasses.replace(prov, policy_name=rec["policy_name"], lifedet_version=rec["lifedet_version"],
                                   command=rec["command"])
    return E.render(E.build_tables(policy, model, policy_path), prov, model, files.prefix)


def _recorded_identity(rec: dict[str, str] | None, policy_sha: str, model: Model, found: _Found) -> None:
    """The sha256 and fingerprint the module's text records, against the policy's and the model's
    (named before the text comparison, which then shows the line)."""
    if rec is None:
        return
    if rec["policy_sha256"] != policy_sha:
        found.add(Difference("identity", f"the module was generated from policy sha256 {rec['policy_sha256']}, "
                             f"the policy file's is {policy_sha}", expected=policy_sha, actual=rec["policy_sha256"]))
    if rec["model_fingerprint"] != model.fingerprint:
        found.add(Difference("identity", f"the module names model fingerprint {_printable(rec['model_fingerprint'])}, "
                             f"the model's is {model.fingerprint}", expected=model.fingerprint,
                             actual=_printable(rec["model_fingerprint"])))


def check_executor(directory: str | Path, case, *, thresholds: tuple[float, ...] = (),
                   cc: str = "cc") -> ExecutorCheck:
    """Prove the module in `directory` equal to the opened policy `case` (a
    `lifedet.policy.PolicyCase`): its text identical to the
    generator's, then its compiled behaviour equal to the verified regions and the reference
    update (see the module docstring). `thresholds` (beliefs) are cut into the abstraction's
    cells as `lifedet verify` does for its spec set. Unusable input (no module, a file that is
    not a regular file in the folder, a forbidden include, a bad policy, no compiler) raises
    InputError; a difference is a failing result, never an exception."""
    from verify.subject import Subject

    t0 = time.perf_counter()
    files = E.find_module(directory)
    header, source = files.read()
    for path, data in ((files.header, header), (files.source, source)):
        check_includes(str(path), data.decode("utf-8", "replace"), files.prefix)
    p, mission_path = case.source, case.mission_path
    policy, mission, model = case.policy, case.mission, case.model
    if model.n_hidden != 2:
        raise InputError(f"{p}: the C executor is defined for two hidden classes")
    exe = shutil.which(cc)
    if exe is None:
        raise InputError(f"no C compiler: '{cc}' is not on PATH (install one, e.g. gcc)")
    policy_sha = case.sha256
    found, notes = _Found(), []
    rec = E.recorded_provenance(source.decode("utf-8", "replace").replace("\r\n", "\n"), files.prefix)
    _recorded_identity(rec, policy_sha, model, found)
    if rec is not None and rec["lifedet_version"] != E.lifedet_version():
        notes.append(f"the module was generated by lifedet {_printable(rec['lifedet_version'], 40)}, this is "
                     f"{E.lifedet_version()}: it is compared with what this version writes")
    expected = _expected_text(files, rec, policy, p, policy_sha, mission, model, mission_path)
    code_diffs = [d for d in (compare_text(files.header.name, expected[files.header.name], header),
                              compare_text(files.source.name, expected[files.source.name], source)) if d]
    for d in code_diffs:
        found.add(d)
    code_lines = sum(t.count("\n") for t in expected.values())
    base = dict(directory=str(files.directory), files=(files.header.name, files.source.name),
                sha256=E.module_sha256(header, source), policy=p, policy_sha256=policy_sha,
                model_fingerprint=model.fingerprint, compiler=_compiler_version(cc), code_lines=code_lines,
                text_seconds=time.perf_counter() - t0)
    if code_diffs:
        notes.append("not compiled: check-executor compiles and runs only the generator's own text "
                     "(regenerate the module with lifedet export-executor)")
        return ExecutorCheck(**base, identity="", code_equal=False, differences=tuple(found.items),
                             n_differences=found.count, seconds=time.perf_counter() - t0, notes=tuple(notes))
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
        build = _Build(exe, files.prefix, expected, Path(tmp), found, notes)
        if build.ok:
            try:
                ident = _check_identity(build, policy_sha, model, found)
                dump = _parse_tables(build.run("tables"))
                _check_tables(dump, model, found)
                if model.states is not None:
                    _check_states(build, model, found)
                n_act, n_bnd = _check_actions(build, lines, er, dump, part, model, found, notes)
                n_upd = _check_point_updates(build, model, llr, found)
                n_upd += _check_bulk_updates(build, model, llr, _bulk_jobs(model, llr, _update_beliefs(lines, model)),
                                             found)
            except _Crash as e:
                found.add(Difference("build", f"the executor failed at run time: {e}"))
    return ExecutorCheck(**base, identity=ident, code_equal=True, action_queries=n_act, update_queries=n_upd,
                         breakpoints=sum(len(ln.nm) for ln in lines), cell_boundaries=n_bnd,
                         code_bytes=build.code_bytes, table_bytes=build.table_bytes,
                         differences=tuple(found.items), n_differences=found.count,
                         seconds=time.perf_counter() - t0, notes=tuple(notes))
