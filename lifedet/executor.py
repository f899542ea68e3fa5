"""The onboard executor as generated C99: the policy that flies is the policy that was proved.

`export_executor` writes a self-contained module `<prefix>executor.h` + `<prefix>executor.c`
for a two-class policy and its model: the action lookup (the exact regions of
`lifedet.policy`) and the belief update (`lifedet.belief`), as constant tables and two small
functions, with no dynamic memory, no recursion and no library call at all (`<math.h>` is
included for the constant `INFINITY` only, so nothing needs libm). `verify.executor` compiles
it and proves it equal to the verified regions and to the Python update.

Design, and why:

* **Log-odds, not probability.** The executor carries the belief as log-odds l, as the solvers
  and the simulator do: a Bayes update is one addition of a tabled log-likelihood ratio, and
  the lookup compares l with tabled thresholds, so the flight code needs neither `exp` nor
  `log` and every operation is one IEEE-754 addition or comparison, identical on any C99
  platform with double evaluated as double (`FLT_EVAL_METHOD == 0`, checked at compile time).
  Probability breakpoints would need b = 1/(1 + e^−l) onboard, an `exp` whose last bit varies
  between libms and would make the lookup unprovable bit for bit.
* **Exact thresholds.** The regions are recomputed here in rational arithmetic
  (`exact_envelope`: the sweep and tie rule of `lifedet.policy.envelope`, in
  `fractions.Fraction`; alpha entries are floats, so exact dyadic rationals, and so is every
  crossing). The float breakpoints of `lifedet.policy.Regions` are not used: they are certified
  only to 1e-9 in b, and b as a double cannot resolve a region within 1e-16 of b = 1 that a
  log-odds double can. Each breakpoint p's log-odds L = log(p / (1 − p)) is rounded *up* to a
  double, t = the least double above L (decided with correctly rounded `decimal` logarithms
  at growing precision), so a double l lies below the breakpoint iff l < t, exactly. L is
  irrational unless p = 1/2 (e^q is irrational for rational q ≠ 0, Lindemann), so no double
  lies *on* an interior breakpoint except l = 0 at p = 1/2: the point regions a double can
  hit are b = 0 (l = −∞), b = 1/2 (l = ±0) and b = 1 (l = +∞), where the row is the exact
  point row (the lowest row among those tied there).
* **Table layout.** Per volume x the entries region_start[x] .. region_start[x+1]−1 hold
  thresholds t_0 = −∞ < t_1 ≤ … < t_n = +∞ with `at_action[k]` (the action when l == t_k, the
  exact point row where a double lies on the breakpoint, else the region to the right) and
  `above_action[k]` (the action on t_k < l < t_{k+1}: the region's open row). The lookup is a
  binary search for the last t_k ≤ l. Neighbouring regions with the same action (different
  rows) are merged, so every threshold in the table separates two actions and an altered one
  changes behaviour; the comments keep the rows and the exact breakpoint of every entry.
* **Outcome groups, bit-exact.** Per instrument, outcome k maps to a group whose LLR is the
  double `lifedet.belief.log_likelihood_ratio` gives for k; outcomes are grouped only when
  their LLRs are the *same double* (not the 1e-10 rounding of `belief.group_outcomes`), so
  the update l + llr is bit-identical to `lifedet.belief.update` for every outcome: HRMS has
  5750 outcomes but ~1,100 distinct LLRs, so a 2-byte outcome → group table plus the LLRs is
  under half the size of a full table of doubles. ±∞ for outcomes impossible under one
  class; a reserved group for outcomes impossible under both.
* **Zero likelihood** (l + llr = ∞ − ∞, or an outcome impossible under both classes) follows
  the mission's rule, compiled in: `keep_belief` leaves l, `reset_prior` sets the prior.
  Accumulation and declarations set the prior log-odds `lifedet.belief.prior_logodds`.
* **Provenance.** A header comment and the `<prefix>identity` string (readable in the binary
  with `strings`) carry the policy file's sha256, the model fingerprint, the lifedet version
  and the (normalised) command. The output is deterministic: the same policy file gives
  byte-identical files wherever they are written (paths are recorded by base name only).

Every float in the tables is a C hexadecimal literal (`float.hex`): no decimal rounding. The C
text is in jinja2 templates beside this module (`lifedet/templates/executor/*.c.j2`), filled by
`render` from `_view` (the tables sliced per volume and action) through `c_environment`: no HTML
autoescape, but every printed value must pass a C filter — an exact literal, an escaped string,
comment text that cannot end or open a comment or form a trigraph, a checked identifier — so a
mission or action name, whatever it holds, lands only inside a comment or a string literal.
`verify.executor` regenerates the module and requires the files to be identical before it
compiles anything, which is why the output must stay byte-for-byte deterministic.
"""
from __future__ import annotations

import decimal
import hashlib
import importlib.metadata
import math
import os
import re
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from lifedet import belief as B
from lifedet.errors import InputError
from lifedet.fileio import read_input_bytes, refuse_overwrite, write_text
from lifedet.model import ActionKind, Model
from lifedet.policy import AlphaVectorPolicy

FORMAT_VERSION = 1
DEFAULT_PREFIX = "lifedet_"
MARKER = "lifedet-executor"  # first word of the generated files (how the checker finds them)

# status codes of <prefix>update (the header defines them as macros)
UPDATED = 0  # an informative outcome: l += llr
UNINFORMATIVE = 1  # an instrument used where it is not informative: belief unchanged
RESET = 2  # accumulation or a declaration: the prior (a new sample)
ZERO_LIKELIHOOD = 3  # the outcome has probability 0 under the belief: the mission's rule applied
BAD_INPUT = -1  # action, volume or outcome out of range, NaN or null belief: nothing changed
STATUS_NAMES = {UPDATED: "UPDATED", UNINFORMATIVE: "UNINFORMATIVE", RESET: "RESET",
                ZERO_LIKELIHOOD: "ZERO_LIKELIHOOD", BAD_INPUT: "BAD_INPUT"}

_PREFIX_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,30}")


# ---------------------------------------------------------------------------------------------
# exact thresholds


def _ln_bounds(n: int, prec: int) -> tuple[Fraction, Fraction]:
    """An interval holding ln(n) for a positive integer n (decimal's ln is correctly rounded,
    so one unit in the last place on each side is a safe margin)."""
    if n == 1:
        return Fraction(0), Fraction(0)
    ctx = decimal.Context(prec=prec, Emax=decimal.MAX_EMAX, Emin=decimal.MIN_EMIN)
    v = ctx.ln(decimal.Decimal(n))
    ulp = Fraction(10) ** (v.adjusted() - prec + 1)
    return Fraction(v) - ulp, Fraction(v) + ulp


def logodds_above(c: float, p: Fraction) -> bool:
    """Is the double c strictly above log(p / (1 − p)), for a rational 0 < p < 1? Exact: the
    logarithm is bracketed with growing precision until the bracket excludes c (it always does
    unless p = 1/2, handled exactly)."""
    n, m = p.numerator, p.denominator - p.numerator
    if n == m:
        return c > 0.0
    cf = Fraction(c)
    prec = 40
    while prec <= 5120:
        lo_n, hi_n = _ln_bounds(n, prec)
        lo_m, hi_m = _ln_bounds(m, prec)
        if cf > hi_n - lo_m:
            return True
        if cf < lo_n - hi_m:
            return False
        prec *= 2
    raise ArithmeticError(f"cannot separate {c!r} from logit({p}) at {prec // 2} digits")


def ceil_logodds(p: Fraction) -> float:
    """The least double t with t ≥ log(p / (1 − p)) (= 0.0 at p = 1/2; ±inf at 1 and 0): a
    double l lies below the breakpoint p iff l < t."""
    if p <= 0:
        return -math.inf
    if p >= 1:
        return math.inf
    if 2 * p == 1:
        return 0.0
    n, m = p.numerator, p.denominator - p.numerator
    ctx = decimal.Context(prec=60, Emax=decimal.MAX_EMAX, Emin=decimal.MIN_EMIN)
    c = float(ctx.ln(ctx.divide(decimal.Decimal(n), decimal.Decimal(m))))  # an ulp or so off
    for _ in range(1000):  # the estimate is within an ulp or two; the bound only stops a bug
        if not logodds_above(c, p):
            c = math.nextafter(c, math.inf)
        elif logodds_above(math.nextafter(c, -math.inf), p):
            c = math.nextafter(c, -math.inf)
        else:
            return c
    raise ArithmeticError(f"no double found next to logit({p})")


# ---------------------------------------------------------------------------------------------
# tables


@dataclass(frozen=True)
class Tables:
    """Everything the C module holds, as arrays (the generator's single source)."""

    region_start: np.ndarray  # (X+1,) entries of volume x: region_start[x]:region_start[x+1]
    threshold: np.ndarray  # (P,) log-odds, −inf first and +inf last per volume
    at_action: np.ndarray  # (P,) action when l == threshold
    above_action: np.ndarray  # (P,) action on (threshold[k], threshold[k+1])
    at_row: np.ndarray  # (P,) policy rows behind the actions (for comments)
    above_rows: tuple[tuple[int, ...], ...]  # (P,) rows of the merged regions above each entry
    breakpoint: tuple[Fraction, ...]  # (P,) the exact breakpoint b of each entry
    prior_logodds: float
    kind: np.ndarray  # (A,) ActionKind
    informative: np.ndarray  # (A, X) bool (false for non-instruments)
    outcome_start: np.ndarray  # (A+1,) outcomes of action a: outcome_start[a]:outcome_start[a+1]
    outcome_group: np.ndarray  # (K,) global group index, -1: impossible under both classes
    group_llr: np.ndarray  # (G,) grouped LLRs, per instrument ascending, ±inf included
    group_start: np.ndarray  # (A+1,) groups of action a
    zero_likelihood: str
    action_names: tuple[str, ...]
    # a product state only (None without; `lifedet.observed`): its sizes (volumes, energies,
    # ages, outcome-counter levels) and where an instrument run loses the sample (the update
    # then resets, as a declaration)
    space: tuple[int, int, int, int] | None = None
    lost: np.ndarray | None = None  # (A, X) bool

    @property
    def n_volumes(self) -> int:
        return len(self.region_start) - 1


def exact_envelope(alpha: np.ndarray, rows: range) -> tuple[list[Fraction], list[int], list[int]]:
    """The regions of one volume in rational arithmetic: (points, point_row, open_row) as in
    `lifedet.policy.Regions`, with its tie rule (at a point the lowest row among those tied
    there; on an open interval the line maximal just right of its left end: the steepest of
    those tied there, then the lowest row). A sweep from b = 0 to the nearest crossing with a
    steeper line, every crossing exact (rows are floats, hence dyadic rationals)."""
    rr = list(rows)
    a0 = [Fraction(float(alpha[r, 0])) for r in rr]
    sl = [Fraction(float(alpha[r, 1])) - a for r, a in zip(rr, a0)]
    idx = range(len(rr))

    def lowest(ii: list[int]) -> int:
        return min(ii, key=lambda i: rr[i])

    def steepest(ii: list[int]) -> int:
        top = max(sl[i] for i in ii)
        return lowest([i for i in ii if sl[i] == top])

    top0 = max(a0)
    tied = [i for i in idx if a0[i] == top0]
    points, point_row, open_row = [Fraction(0)], [rr[lowest(tied)]], []
    cur, b = steepest(tied), Fraction(0)
    while True:
        best: Fraction | None = None
        crossing: list[int] = []
        for i in idx:
            if sl[i] > sl[cur]:
                c = (a0[cur] - a0[i]) / (sl[i] - sl[cur])
                if c > b and (best is None or c <= best):
                    crossing = [i] if best is None or c < best else crossing + [i]
                    best = c
        open_row.append(rr[cur])
        if best is None or best >= 1:
            v1 = [a0[i] + sl[i] for i in idx]
            top1 = max(v1)
            points.append(Fraction(1))
            point_row.append(rr[lowest([i for i in idx if v1[i] == top1])])
            return points, point_row, open_row
        points.append(best)
        point_row.append(rr[lowest(crossing + [cur])])
        cur, b = steepest(crossing), best


def exact_valid_envelope(alpha: np.ndarray, rows: range, lo: np.ndarray,
                         hi: np.ndarray) -> tuple[list[Fraction], list[int], list[int]]:
    """`exact_envelope` of vectors valid only on [lo[r], hi[r]] (a policy planned inside flight
    rules), in rational arithmetic: every validity end is a point region (the lowest row among
    the best valid there); between ends, the vectors valid on the whole segment are swept with
    the same tie rule."""
    rr = list(rows)
    a0 = {r: Fraction(float(alpha[r, 0])) for r in rr}
    sl = {r: Fraction(float(alpha[r, 1])) - a0[r] for r in rr}
    vlo = {r: Fraction(float(lo[r])) for r in rr}
    vhi = {r: Fraction(float(hi[r])) for r in rr}
    ends = sorted({Fraction(0), Fraction(1)} | {v for v in vlo.values()} | {v for v in vhi.values()})

    def val(r: int, b: Fraction) -> Fraction:
        return a0[r] + sl[r] * b

    points: list[Fraction] = []
    point_row: list[int] = []
    open_row: list[int] = []
    for k, e in enumerate(ends):
        at = [r for r in rr if vlo[r] <= e <= vhi[r]]
        top = max(val(r, e) for r in at)
        points.append(e)
        point_row.append(min(r for r in at if val(r, e) == top))
        if k == len(ends) - 1:
            break
        s1 = ends[k + 1]
        seg = [r for r in rr if vlo[r] <= e and vhi[r] >= s1]
        top = max(val(r, e) for r in seg)
        tied = [r for r in seg if val(r, e) == top]
        steep = max(sl[r] for r in tied)
        cur, b = min(r for r in tied if sl[r] == steep), e
        while True:
            best: Fraction | None = None
            crossing: list[int] = []
            for r in seg:
                if sl[r] > sl[cur]:
                    c = (a0[cur] - a0[r]) / (sl[r] - sl[cur])
                    if b < c < s1 and (best is None or c <= best):
                        crossing = [r] if best is None or c < best else crossing + [r]
                        best = c
            open_row.append(cur)
            if best is None:
                break
            points.append(best)
            point_row.append(min(crossing + [cur]))
            steep = max(sl[r] for r in crossing)
            cur, b = min(r for r in crossing if sl[r] == steep), best
    return points, point_row, open_row


def build_tables(policy: AlphaVectorPolicy, model: Model, source: str = "<policy>") -> Tables:
    """The executor's tables for `policy` on `model` (an InputError naming `source` unless the
    policy is a two-class policy of this model). The regions are computed here, exactly, not
    taken from the float regions of `lifedet.policy` (certified only to 1e-9 in b, and blind
    to regions within 1e-16 of b = 1, which log-odds doubles resolve)."""
    if model.n_hidden != 2 or policy.n_hidden != 2:
        raise InputError(f"{source}: the C executor needs two hidden classes (a log-odds belief); "
                         f"the model has {model.n_hidden}")
    policy.check_model(model, source)
    alpha = policy.alpha
    act = np.asarray(policy.action, dtype=np.int64)
    starts: list[int] = [0]
    thr: list[float] = []
    at_r: list[int] = []
    bps: list[Fraction] = []
    ab_r: list[tuple[int, ...]] = []
    for x in range(policy.n_volumes):
        rows = range(int(policy.start[x]), int(policy.start[x + 1]))
        if policy.valid_lo is not None and policy.valid_hi is not None:
            pts, prow, orow = exact_valid_envelope(alpha, rows, policy.valid_lo, policy.valid_hi)
        else:
            pts, prow, orow = exact_envelope(alpha, rows)
        # one entry per breakpoint, merged where the action does not change: every threshold
        # left in the table separates two actions (so each one matters)
        n0 = len(thr)
        for k, p in enumerate(pts):
            last = k == len(pts) - 1
            # l == t_k: on the breakpoint if a double lies there (b = 0, 1/2, 1), else right of it
            at = prow[k] if (p == 0 or p == 1 or 2 * p == 1) else orow[k]
            above = orow[k] if not last else at
            if (len(thr) > n0 and not last and act[at] == act[ab_r[-1][-1]]
                    and act[above] == act[ab_r[-1][-1]]):
                ab_r[-1] = ab_r[-1] + (above,)
                continue
            thr.append(ceil_logodds(p))
            at_r.append(at)
            ab_r.append((above,))
            bps.append(p)
        starts.append(len(thr))
    at_r_a = np.array(at_r, dtype=np.int64)
    ab_r_a = np.array([r[0] for r in ab_r], dtype=np.int64)

    A, X = model.n_actions, model.n_volumes
    o_start, g_start, groups, llrs = [0], [0], [], []
    informative = np.zeros((A, X), dtype=bool)
    for a in range(A):
        if model.kind[a] != ActionKind.INSTRUMENT:
            o_start.append(o_start[-1])
            g_start.append(g_start[-1])
            continue
        informative[a] = model.informative[a]
        llr = np.asarray(B.log_likelihood_ratio(model.obs[a]), dtype=np.float64)
        ok = ~np.isnan(llr)
        # distinct doubles, by bit pattern (−0.0 cannot occur: log(x) − log(y) of equal x, y is +0.0)
        vals = np.unique(llr[ok])
        gid = np.full(len(llr), -1, dtype=np.int64)
        gid[ok] = g_start[-1] + np.searchsorted(vals, llr[ok])
        groups.append(gid)
        llrs.append(vals)
        o_start.append(o_start[-1] + len(llr))
        g_start.append(g_start[-1] + len(vals))
    return Tables(region_start=np.array(starts, dtype=np.int64), threshold=np.array(thr, dtype=np.float64),
                  at_action=act[at_r_a], above_action=act[ab_r_a], at_row=at_r_a, above_rows=tuple(ab_r),
                  breakpoint=tuple(bps), prior_logodds=float(B.prior_logodds(model.prior)),
                  kind=np.asarray(model.kind, dtype=np.int64), informative=informative,
                  outcome_start=np.array(o_start, dtype=np.int64),
                  outcome_group=np.concatenate(groups) if groups else np.zeros(0, dtype=np.int64),
                  group_llr=np.concatenate(llrs) if llrs else np.zeros(0),
                  group_start=np.array(g_start, dtype=np.int64), zero_likelihood=model.zero_likelihood,
                  action_names=tuple(model.action_names),
                  space=None if model.states is None else
                  (model.states.n_volume, model.states.n_energy, model.states.n_age, model.states.n_count),
                  lost=None if model.ends is None else model.ends & (model.kind == ActionKind.INSTRUMENT)[:, None])


# ---------------------------------------------------------------------------------------------
# C text


def hexlit(v: float) -> str:
    """A double as a C99 literal that reads back bit for bit: hexadecimal, or ±INFINITY."""
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    if math.isnan(v):
        raise ValueError("NaN has no place in the executor's tables")
    h = float(v).hex()  # e.g. '-0x1.8000000000000p+1'
    mant, exp = h.split("p")
    if "." in mant:
        mant = mant.rstrip("0").rstrip(".")
    return f"{mant}p{exp}"


def _ctype(max_value: int) -> str:
    for bits in (8, 16, 32):
        if max_value < 2 ** bits:
            return f"uint{bits}_t"
    raise InputError(f"the executor's tables need indices up to {max_value}, beyond 32 bits")


def _c_string(text: str) -> str:
    """A C string literal: printable ASCII as is, everything else as 3-digit octal escapes
    (trigraph-safe: '?' is escaped)."""
    out = []
    for byte in text.encode("utf-8"):
        ch = chr(byte)
        if ch in '"\\?':
            out.append("\\" + ch)
        elif 32 <= byte < 127:
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def _comment_text(text: str) -> str:
    """Text safe inside a C comment: printable ASCII only (control characters and the rest
    escaped, so the file stays plain text for review and diff), no comment end, no comment
    start (`-Wcomment`, an error under -Werror), no trigraphs."""
    t = text.encode("ascii", "backslashreplace").decode("ascii")
    t = "".join(ch if 32 <= ord(ch) < 127 else f"\\x{ord(ch):02x}" for ch in t)
    return t.replace("*/", "* /").replace("/*", "/ *").replace("??", "? ?")


def _macro_names(names: tuple[str, ...]) -> list[str]:
    out, seen = [], set()
    for i, n in enumerate(names):
        m = re.sub(r"[^A-Za-z0-9]+", "_", n).strip("_").upper() or f"A{i}"
        if m in seen:
            m = f"{m}_{i}"
        seen.add(m)
        out.append(m)
    return out


def _rows_text(rows: tuple[int, ...]) -> str:
    """'row 4', 'rows 4-22', 'rows 3, 7-9': the policy rows of merged regions."""
    if len(rows) == 1:
        return f"row {rows[0]}"
    runs: list[list[int]] = []
    for r in rows:
        if runs and r == runs[-1][1] + 1:
            runs[-1][1] = r
        else:
            runs.append([r, r])
    return "rows " + ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


def _b_text(p: Fraction) -> str:
    if p == 0 or p == 1 or 2 * p == 1:
        return f"b = {p} exactly"
    return f"b ~ {float(p):.17g}"


@dataclass(frozen=True)
class Provenance:
    """What the header comment and the identity string record."""

    policy_name: str
    policy_sha256: str
    model_fingerprint: str
    mission_name: str
    solver: str
    lifedet_version: str
    command: str

    def identity(self) -> str:
        return (f"{MARKER} {FORMAT_VERSION}; policy {self.policy_name} sha256 {self.policy_sha256}; "
                f"model fingerprint {self.model_fingerprint}; lifedet {self.lifedet_version}; "
                f"command: {self.command}")


_IDENTITY_RE = re.compile(rf"{MARKER} (\d+); policy (.*) sha256 ([0-9a-f]{{64}}); model fingerprint (\S*); "
                          r"lifedet (.*?); command: (.*)", re.S)


def _c_string_value(literal: str) -> str | None:
    """The text of a string literal as `_c_string` writes it (None for anything else)."""
    m = re.fullmatch(r'"((?:[ !#-\[\]-~]|\\[0-7]{3}|\\["\\?])*)"', literal)
    if m is None:
        return None
    raw = re.sub(r"\\([0-7]{3}|.)", lambda e: chr(int(e.group(1), 8)) if len(e.group(1)) == 3 else e.group(1),
                 m.group(1))
    try:
        return raw.encode("latin-1").decode("utf-8")
    except (UnicodeEncodeError, UnicodeDecodeError):
        return None


def recorded_provenance(source: str, prefix: str) -> dict[str, str] | None:
    """The provenance a generated source records in its `<prefix>identity` string (policy_name,
    policy_sha256, model_fingerprint, lifedet_version, command), None if there is none."""
    m = re.search(rf"^const char {re.escape(prefix)}identity\[\] = (.*);$", source, flags=re.M)
    text = _c_string_value(m.group(1)) if m else None
    f = _IDENTITY_RE.fullmatch(text) if text is not None else None
    if f is None:
        return None
    return {"policy_name": f.group(2), "policy_sha256": f.group(3), "model_fingerprint": f.group(4),
            "lifedet_version": f.group(5), "command": f.group(6)}


def lifedet_version() -> str:
    try:
        return importlib.metadata.version("lifedet")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - run from a source tree
        return "unknown"


# ---------------------------------------------------------------------------------------------
# the C templates (lifedet/templates/executor/*.c.j2)


class CText(str):
    """Text a C filter made fit for its place in C: a literal, an identifier, comment text."""


_IDENT_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def c_ident(text: str) -> CText:
    """An identifier (or a fragment of one, e.g. a type or a prefix), checked, not escaped."""
    if not _IDENT_RE.fullmatch(str(text)):
        raise ValueError(f"not a C identifier: {text!r}")
    return CText(text)


def _c_value(v) -> CText:
    """A value as printed by a template: filtered text as is, an integer in decimal; anything
    else (a str, a float) is a template bug — it must name its place in C through a filter."""
    if isinstance(v, CText):
        return v
    if isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)):
        return CText(str(int(v)))
    raise TypeError(f"a C template printed {v!r} without a C filter (c_double, c_string, c_comment, c_ident)")


def _c_rows(values, per_line: int, indent: str = "    ") -> list[CText]:
    """Initialiser lines of `per_line` values each, every value followed by a comma."""
    vals = [_c_value(v) for v in values]
    return [CText(indent + ", ".join(vals[i:i + per_line]) + ",") for i in range(0, len(vals), per_line)]


def _c_item(literal: CText, width: int) -> CText:
    """One initialiser value and its comma, padded to `width` (the comment column)."""
    return CText((_c_value(literal) + ",").ljust(width))


def c_environment(package: str, folder: str):
    """A jinja2 environment for C templates: no HTML autoescape (this is C), but every `{{ }}`
    must pass a C filter — `c_double` (exact hexadecimal literal), `c_string` (escaped string
    literal), `c_comment` (text that cannot end the comment or form a trigraph), `c_ident`
    (a checked identifier) — or be an integer; a bare string or float is refused
    (`_c_value`), so a hostile mission or action name can only ever land escaped."""
    import jinja2

    env = jinja2.Environment(loader=jinja2.PackageLoader(package, folder), autoescape=False,
                             undefined=jinja2.StrictUndefined, finalize=_c_value, trim_blocks=True,
                             lstrip_blocks=True, keep_trailing_newline=True)
    env.filters.update(c_double=lambda v: CText(hexlit(float(v))), c_string=lambda v: CText(_c_string(str(v))),
                       c_comment=lambda v: CText(_comment_text(str(v))), c_ident=c_ident, c_rows=_c_rows,
                       c_item=_c_item, c_list=lambda vs: CText(", ".join(_c_value(v) for v in vs)))
    return env


def _view(t: Tables, prov: Provenance, model: Model, prefix: str) -> dict:
    """What the templates print, every table sliced per volume and per action."""
    A, X = len(t.action_names), t.n_volumes
    n_entries, n_outcomes, n_groups = len(t.threshold), int(t.outcome_start[-1]), len(t.group_llr)
    max_k = int(np.max(np.diff(t.outcome_start))) if A else 0
    group_t = _ctype(n_groups)  # the largest value of the type is the impossible marker
    impossible = CText({"uint8_t": "255u", "uint16_t": "65535u", "uint32_t": "4294967295u"}[group_t])  # > every index
    names = t.action_names
    volumes = []
    for x in range(X):
        s, e = int(t.region_start[x]), int(t.region_start[x + 1])
        volumes.append({"x": x, "at_action": t.at_action[s:e].tolist(), "above_action": t.above_action[s:e].tolist(),
                        "entries": [{"k": k, "threshold": float(t.threshold[k]), "b_text": _b_text(t.breakpoint[k]),
                                     "at_name": names[t.at_action[k]], "at_row": int(t.at_row[k]),
                                     "above_name": names[t.above_action[k]], "above_rows": _rows_text(t.above_rows[k])}
                                    for k in range(s, e)]})
    actions = []
    for i, (macro, name) in enumerate(zip(_macro_names(names), names)):
        s, e = int(t.outcome_start[i]), int(t.outcome_start[i + 1])
        gs, ge = int(t.group_start[i]), int(t.group_start[i + 1])
        actions.append({"index": i, "name": name, "macro": macro, "informative": t.informative[i].astype(int).tolist(),
                        "lost": None if t.lost is None else t.lost[i].astype(int).tolist(),
                        "groups": [impossible if v < 0 else int(v) for v in t.outcome_group[s:e]],
                        "group_first": gs, "llr": t.group_llr[gs:ge].tolist()})
    return {
        "p": c_ident(prefix), "P": c_ident(prefix.upper()), "marker": MARKER, "format_version": FORMAT_VERSION,
        "prov": prov, "identity": prov.identity(), "declaration": model.declaration,
        "classes": ", ".join(model.hidden_states), "zero_likelihood": t.zero_likelihood,
        "zero_likelihood_words": t.zero_likelihood.replace("_", " "),
        "n_volumes": X, "n_actions": A, "n_entries": n_entries, "n_outcomes": n_outcomes, "n_groups": n_groups,
        "max_outcomes": max_k, "max_index": max(max_k, X, A), "impossible": impossible,
        "kinds": {k.name: int(k) for k in ActionKind}, "status": {v: k for k, v in STATUS_NAMES.items()},
        "types": {k: c_ident(v) for k, v in (("action", _ctype(max(A - 1, 0))), ("start", _ctype(n_entries)),
                                             ("ostart", _ctype(n_outcomes)), ("group", group_t))},
        "prior_logodds": t.prior_logodds, "prior_logodds_repr": repr(t.prior_logodds),
        "action_kind": [int(k) for k in t.kind], "region_start": t.region_start.tolist(),
        "outcome_start": t.outcome_start.tolist(), "volumes": volumes, "actions": actions,
        "space": None if t.space is None else dict(zip(("volumes", "energies", "ages", "counts"), t.space)),
        "lost": t.lost is not None,
    }


def render(t: Tables, prov: Provenance, model: Model, prefix: str = DEFAULT_PREFIX) -> dict[str, str]:
    """The two files, name -> text (templates `executor.h.j2` and `executor.c.j2`)."""
    if t.zero_likelihood not in B.ZERO_LIKELIHOOD_RULES:
        raise InputError(f"model: unknown zero-likelihood rule '{t.zero_likelihood}'")
    env = c_environment("lifedet", "templates/executor")
    view = _view(t, prov, model, check_prefix(prefix))
    return {f"{prefix}executor.{ext}": env.get_template(f"executor.{ext}.j2").render(view) for ext in ("h", "c")}


# ---------------------------------------------------------------------------------------------
# files


def check_prefix(prefix: str) -> str:
    if not _PREFIX_RE.fullmatch(prefix):
        raise InputError(f"--prefix: expected a C identifier prefix (a letter, then letters, digits "
                         f"or '_', at most 31 characters), got '{prefix}'")
    return prefix


def sha256_file(path: str | Path, what: str = "policy file") -> str:
    """sha256 of an input file's bytes (read through the guarded reader: a regular file of
    bounded size)."""
    return hashlib.sha256(read_input_bytes(path, what)).hexdigest()


def module_sha256(header: bytes, source: bytes) -> str:
    """The executor's sha256: of the header's bytes followed by the source's
    (`cat PREFIXexecutor.h PREFIXexecutor.c | sha256sum`)."""
    return hashlib.sha256(header + source).hexdigest()


MAX_MODULE_BYTES = 16 * 2**20  # the default mission's module is ~140 kB; tables grow with outcomes


@dataclass(frozen=True)
class ExecutorFiles:
    """A generated module on disk."""

    directory: Path
    prefix: str
    header: Path
    source: Path

    def read(self) -> tuple[bytes, bytes]:
        """The bytes of the header and the source, each a regular file inside the folder (a
        symbolic link out of it is refused: its text is not the module's) of bounded size."""
        out = []
        root = os.path.realpath(self.directory)
        for path, what in ((self.header, "executor header"), (self.source, "executor source")):
            real = os.path.realpath(path)
            if os.path.dirname(real) != root:
                raise InputError(f"{path}: a link to {real}, outside the module folder {self.directory} "
                                 f"(expected the {what} itself)")
            out.append(read_input_bytes(path, what, MAX_MODULE_BYTES))
        return out[0], out[1]

    @property
    def sha256(self) -> str:
        return module_sha256(*self.read())


def find_module(directory: str | Path) -> ExecutorFiles:
    """The module `export_executor` wrote into `directory` (found by the marker on the first line
    of its header); an InputError naming the folder when there is none or more than one."""
    d = Path(directory)
    if not d.is_dir():
        raise InputError(f"{d}: not a directory (expected the folder written by lifedet export-executor)")
    found = []
    for h in sorted(d.glob("*executor.h")):
        first = read_input_bytes(h, "executor header", MAX_MODULE_BYTES).split(b"\n", 1)[0]
        m = re.match(rf"/\* {MARKER} (\d+) prefix=(\S+)", first.decode("ascii", "replace"))
        if m and _PREFIX_RE.fullmatch(m.group(2)) and h.name == f"{m.group(2)}executor.h":
            found.append((m.group(2), h))
    if len(found) != 1:
        what = "no" if not found else f"{len(found)}"
        raise InputError(f"{d}: {what} lifedet executor modules (expected one PREFIXexecutor.h + "
                         "PREFIXexecutor.c written by lifedet export-executor)")
    prefix, h = found[0]
    c = d / f"{prefix}executor.c"
    if not c.exists():
        raise InputError(f"{c}: file not found (the module's source beside {h.name})")
    return ExecutorFiles(d, prefix, h, c)


def normalised_command(policy_path: str | Path, mission: str | None, prefix: str) -> str:
    """The command as recorded: base names only, so the text does not depend on where it ran."""
    parts = ["lifedet", "export-executor", Path(policy_path).name]
    if mission is not None:
        parts += ["--mission", Path(mission).name]
    parts += ["-o", "DIR"]
    if prefix != DEFAULT_PREFIX:
        parts += ["--prefix", prefix]
    return " ".join(parts)


def _solver_text(policy: AlphaVectorPolicy) -> str:
    s = policy.solver or {}
    out = [str(s.get("name", "unknown"))]
    if "version" in s:
        out.append(f"version {s['version']}")
    if s.get("lambda") is not None:
        out.append(f"lambda {s['lambda']!r}")
    if s.get("root_gap") is not None:
        out.append(f"root gap {s['root_gap']!r}")
    return ", ".join(out)


def provenance(policy: AlphaVectorPolicy, policy_path: str | Path, mission, model: Model,
               mission_path: str | None, prefix: str, policy_sha256: str | None = None) -> Provenance:
    """What the generator records for `policy` (read from `policy_path`) on `model`."""
    p = Path(policy_path)
    sha = sha256_file(p) if policy_sha256 is None else policy_sha256
    return Provenance(policy_name=p.name, policy_sha256=sha, model_fingerprint=model.fingerprint,
                      mission_name=str(mission.name), solver=_solver_text(policy),
                      lifedet_version=lifedet_version(), command=normalised_command(p, mission_path, prefix))


def export_executor(case, out_dir: str | Path, prefix: str = DEFAULT_PREFIX) -> ExecutorFiles:
    """Generate the module for an opened policy (`lifedet.policy.PolicyCase`) and write both
    files atomically into `out_dir`. An output folder that cannot be used (a file, read-only,
    under a file) or an output that would replace an input is an InputError naming -o, before
    anything is written."""
    check_prefix(prefix)
    p, mission_path = case.source, case.mission_path
    out = Path(out_dir)
    names = (f"{prefix}executor.h", f"{prefix}executor.c")
    for n in names:
        refuse_overwrite({"-o": out / n}, {"POLICY": p, "--mission": mission_path})
    policy, mission, model = case.policy, case.mission, case.model
    tables = build_tables(policy, model, p)
    files = render(tables, provenance(policy, p, mission, model, mission_path, prefix, case.sha256), model, prefix)
    if out.exists() and not out.is_dir():
        raise InputError(f"-o {out}: exists and is not a directory (expected a folder for the module)")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name, text in files.items():
            write_text(out / name, text)
    except OSError as e:
        raise InputError(f"-o {out}: cannot write the module there ({e.strerror or e}); choose another folder") from None
    return ExecutorFiles(out, prefix, out / names[0], out / names[1])
