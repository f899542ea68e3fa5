"""z3 encodings of region properties, for any number of hidden classes.

For two classes `verify.regions` (the exact envelope) is the engine and these queries are the
second opinion; for more classes they are the engine. Every query is a conjunction of linear
constraints plus at most one short disjunction over the rows of one action:

* a belief b in the simplex (b ≥ 0, Σ b = 1), or a scaled belief c = θ·b for segment queries;
* a max variable M constrained by every vector of the competing actions (M ≥ α_s·b), and
  "some row of action a reaches M" — the tie-conservative encoding (ties count as possible
  wins). Disjunctions over all rows or quantifiers are 10–100× slower (measured: 0.07–0.8 s
  for 300 two-dimensional vectors with this encoding, 6–45 s with a disjunction, minutes with
  `ForAll`).

A satisfying belief is read as exact rationals and re-checked with `exact_winner` (Fraction
arithmetic, lowest row wins ties, as onboard). If a tie made the conservative answer spurious,
the query is repeated with strict inequalities, and finally with the exact per-row tie rule,
so the final answer is exact.
"""
from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

Belief = tuple[Fraction, ...]


@dataclass(frozen=True)
class SmtWitness:
    beliefs: tuple[Belief, ...]
    tier: str  # 'conservative' | 'strict' | 'exact': which encoding produced it

    def as_dict(self) -> dict:
        return {"beliefs": [[str(v) for v in b] for b in self.beliefs],
                "beliefs_float": [[float(v) for v in b] for b in self.beliefs], "tier": self.tier}


Valid = tuple[np.ndarray, np.ndarray] | None  # (lo, hi) per local row: P(class 1) where it may act


def exact_winner(alpha: np.ndarray, actions: np.ndarray, b: Sequence[Fraction],
                 valid: Valid = None) -> tuple[int, int]:
    """(local row, action) of the onboard argmax at an exact belief: lowest row among ties,
    among the rows valid there (a policy planned inside flight rules)."""
    best, bv = -1, None
    for r in range(len(alpha)):
        if valid is not None and not Fraction(float(valid[0][r])) <= b[-1] <= Fraction(float(valid[1][r])):
            continue
        v = sum((Fraction(float(a)) * y for a, y in zip(alpha[r], b)), Fraction(0))
        if bv is None or v > bv:
            best, bv = r, v
    return best, int(actions[best])


# ---------------------------------------------------------------------------------------------
# encoding helpers: each query is SMT-LIB text, parsed and solved inside z3 in a z3 context of
# the calling thread (building it as z3 Python objects cost more than solving it, and held the
# interpreter lock throughout; a background thread can now run the queries beside the
# verifier's numpy work)


_local = threading.local()


def _ctx():
    """This thread's z3 context (z3 is thread-safe with one context per thread)."""
    ctx = getattr(_local, "ctx", None)
    if ctx is None:
        import z3

        ctx = _local.ctx = z3.Context()
    return ctx


@functools.lru_cache(maxsize=1 << 16)
def _num(v: Fraction) -> str:
    """An exact rational as an SMT-LIB real term (the same alpha entries recur in every query)."""
    n, d = abs(v.numerator), v.denominator
    t = f"{n}.0" if d == 1 else f"(/ {n}.0 {d}.0)"
    return f"(- {t})" if v < 0 else t


@functools.lru_cache(maxsize=1 << 16)
def _q(v: float) -> str:
    """The double `v` as an exact SMT-LIB rational."""
    return _num(Fraction(float(v)))


class _Query:
    """SMT-LIB text of one query: declarations and assertions, then solved and read."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def real(self, name: str) -> str:
        self.lines.append(f"(declare-const {name} Real)")
        return name

    def add(self, *terms: str) -> None:
        for t in terms:
            self.lines.append(f"(assert {t})")

    def simplex(self, name: str, n: int, total: str = "1.0") -> "_Vec":
        """A (scaled) belief: n non-negative reals summing to `total`. Two classes need one
        variable (b0 = total − b1): the queries are then two-dimensional, ~1.5× faster."""
        if n == 2:
            x = self.real(f"{name}1")
            self.add(f"(>= {x} 0.0)", f"(<= {x} {total})")
            return _Vec([f"(- {total} {x})", x], total, (None, x))
        b = [self.real(f"{name}{i}") for i in range(n)]
        self.add(*[f"(>= {y} 0.0)" for y in b])
        self.add(f"(= (+ {' '.join(b)}) {total})" if n > 1 else f"(= {b[0]} {total})")
        return _Vec(b, total, tuple(b))

    def solve(self):
        """(z3 result, model or None) of the query in this thread's context."""
        import z3

        # equalities eliminated first (the simplex sums): ~1.4× faster than the default solver
        s = z3.Then("simplify", "solve-eqs", "smt", ctx=_ctx()).solver()
        s.from_string("\n".join(self.lines))
        r = s.check()
        return r, (s.model() if r == z3.sat else None)


@dataclass(frozen=True)
class _Vec:
    """A (scaled) belief in a query: its coordinates as terms, their sum `total`, and the
    declared variable behind each coordinate (None where it is derived)."""

    terms: list[str]
    total: str
    names: tuple[str | None, ...]

    def __getitem__(self, i: int) -> str:
        return self.terms[i]

    def __add__(self, other: "_Vec") -> "_Vec":
        return _Vec([f"(+ {u} {v})" for u, v in zip(self.terms, other.terms)],
                    f"(+ {self.total} {other.total})", (None,) * len(self.terms))

    def read(self, val: Callable, total: Fraction = Fraction(1)) -> tuple[Fraction, ...]:
        """The coordinates' values in a model (`total`: the value of the sum)."""
        if len(self.terms) == 2 and self.names[0] is None:
            x = val(self.names[1])
            return (total - x, x)
        return tuple(val(y) for y in self.names)


def _dot(row: np.ndarray, b: _Vec) -> str:
    if len(b.terms) == 2:  # a0·(t − x) + a1·x = a0·t + (a1 − a0)·x, exactly
        a0 = Fraction(float(row[0]))
        slope = _num(Fraction(float(row[1])) - a0)
        head = _q(row[0]) if b.total == "1.0" else f"(* {_q(row[0])} {b.total})"
        return f"(+ {head} (* {slope} {b.terms[1]}))"
    return "(+ " + " ".join(f"(* {_q(a)} {y})" for a, y in zip(row, b.terms)) + ")"


def _value(m) -> Callable:
    import z3

    ctx = _ctx()

    def val(name: str) -> Fraction:
        r = m.eval(z3.Real(name, ctx), model_completion=True)
        return Fraction(r.numerator_as_long(), r.denominator_as_long())
    return val


def _any(terms: list[str]) -> str:
    return terms[0] if len(terms) == 1 else "(or " + " ".join(terms) + ")"


def _all(terms: list[str]) -> str:
    if not terms:
        return "true"
    return terms[0] if len(terms) == 1 else "(and " + " ".join(terms) + ")"


def _valid(b: _Vec, valid: Valid, r: int) -> str | None:
    """"row r is valid at (scaled) belief b": lo·total ≤ b[1] ≤ hi·total (None: always)."""
    if valid is None:
        return None
    lo, hi = Fraction(float(valid[0][r])), Fraction(float(valid[1][r]))
    if lo == 0 and hi == 1:
        return None
    scale = (lambda v: _num(v)) if b.total == "1.0" else (lambda v: f"(* {_num(v)} {b.total})")
    return f"(and (>= {b[1]} {scale(lo)}) (<= {b[1]} {scale(hi)}))"


def _wins(s: _Query, alpha: np.ndarray, actions: np.ndarray, a_set: set[int], b: _Vec,
          tier: str, tag: str, valid: Valid = None) -> None:
    """Constrain "the winner at (scaled) belief b has an action in a_set" in one of three tiers,
    among the rows valid at b (`valid`: a policy planned inside flight rules).

    conservative: some valid a_set row ≥ M ≥ every other valid row (ties count as wins);
    strict: some valid a_set row > M ≥ every other valid row (no ties with other actions);
    exact: some valid a_set row r beats every lower valid row strictly and every higher one weakly."""
    mine = [r for r in range(len(alpha)) if int(actions[r]) in a_set]
    other = [r for r in range(len(alpha)) if int(actions[r]) not in a_set]
    if not mine:
        s.add("false")
        return
    vals = [_dot(alpha[r], b) for r in range(len(alpha))]
    ok = [_valid(b, valid, r) for r in range(len(alpha))]

    def given(r: int, term: str) -> str:  # term, required only where row r is valid
        return term if ok[r] is None else f"(=> {ok[r]} {term})"

    def mine_and(r: int, term: str) -> str:
        return term if ok[r] is None else f"(and {ok[r]} {term})"

    if tier == "exact":
        s.add(_any([mine_and(r, _all([given(t, f"(> {vals[r]} {vals[t]})") for t in range(r)] +
                                     [given(t, f"(>= {vals[r]} {vals[t]})") for t in range(r + 1, len(alpha))]))
                    for r in mine]))
        return
    m = s.real(f"M_{tag}")
    s.add(*[given(t, f"(>= {m} {vals[t]})") for t in other])
    op = ">" if tier == "strict" else ">="
    s.add(_any([mine_and(r, f"({op} {vals[r]} {m})") for r in mine]))


def _tiers(build: Callable[[str], tuple], confirm: Callable[[tuple], bool]) -> SmtWitness | None:
    """Run a query conservatively, then strictly, then exactly; return the first witness that
    the exact re-check confirms, None if the exact tier is unsatisfiable."""
    import z3

    for tier in ("conservative", "strict", "exact"):
        s, read = build(tier)
        r, m = s.solve()
        if r == z3.unsat:
            if tier == "conservative":
                return None  # the conservative encoding over-approximates: nothing anywhere
            continue
        if r != z3.sat:
            raise RuntimeError(f"z3 returned {r} on a linear real query")
        w = read(_value(m))
        if confirm(w):
            return SmtWitness(w, tier)
    return None


# ---------------------------------------------------------------------------------------------
# queries


def find_action(alpha: np.ndarray, actions: np.ndarray, a: int | set[int],
                below: tuple[int, Fraction] | None = None,
                above: tuple[int, Fraction] | None = None, valid: Valid = None) -> SmtWitness | None:
    """A belief where the policy (vectors `alpha` of one volume, local rows) takes action `a`
    (or any action of a set), optionally with b[y] < t (`below=(y, t)`) or b[y] > t
    (`above=(y, t)`); None if there is none."""
    n = alpha.shape[1]
    a_set = {a} if isinstance(a, (int, np.integer)) else set(a)

    def build(tier):
        s = _Query()
        b = s.simplex("b", n)
        if below is not None:
            s.add(f"(< {b[below[0]]} {_num(Fraction(below[1]))})")
        if above is not None:
            s.add(f"(> {b[above[0]]} {_num(Fraction(above[1]))})")
        _wins(s, alpha, actions, a_set, b, tier, "a", valid)
        return s, lambda val: (b.read(val),)

    def confirm(w):
        (bb,) = w
        ok = exact_winner(alpha, actions, bb, valid)[1] in a_set
        if below is not None:
            ok &= bb[below[0]] < below[1]
        if above is not None:
            ok &= bb[above[0]] > above[1]
        return ok

    return _tiers(build, confirm)


def find_nonconvex(alpha: np.ndarray, actions: np.ndarray, a: int, valid: Valid = None) -> SmtWitness | None:
    """Beliefs b1, b3 where action a acts and a point b2 on the segment between them where it
    does not (the region of a is not convex); None if it is convex.

    Scaled beliefs c1 = θ·b1 and c3 = (1 − θ)·b3 keep it linear: b2 = c1 + c3, and "a wins at
    b1" is homogeneous in b1, so it holds at c1."""
    n = alpha.shape[1]
    others = {int(v) for v in actions} - {a}

    def build(tier):
        s = _Query()
        th = s.real("theta")
        s.add(f"(> {th} 0.0)", f"(< {th} 1.0)")
        c1 = s.simplex("c", n, th)
        c3 = s.simplex("d", n, f"(- 1.0 {th})")
        c2 = c1 + c3
        _wins(s, alpha, actions, {a}, c1, tier, "1", valid)
        _wins(s, alpha, actions, {a}, c3, tier, "3", valid)
        _wins(s, alpha, actions, others, c2, tier, "2", valid)

        def read(val):
            t = val(th)
            b1 = tuple(v / t for v in c1.read(val, t))
            b3 = tuple(v / (1 - t) for v in c3.read(val, 1 - t))
            b2 = tuple(t * u + (1 - t) * v for u, v in zip(b1, b3))
            return b1, b2, b3
        return s, read

    def confirm(w):
        b1, b2, b3 = w
        return (exact_winner(alpha, actions, b1, valid)[1] == a and exact_winner(alpha, actions, b3, valid)[1] == a
                and exact_winner(alpha, actions, b2, valid)[1] != a)

    return _tiers(build, confirm)


def find_order_defect(alpha: np.ndarray, actions: np.ndarray, d: int, y: int,
                      valid: Valid = None) -> SmtWitness | None:
    """Two classes: beliefs b_on, b_off with d acting at b_on and another action at b_off,
    b_on < b_off if y = 1 (the region of d is not an upper interval), b_on > b_off if y = 0
    (not a lower interval). Returns (b_on, b_off) or None."""
    others = {int(v) for v in actions} - {d}

    def build(tier):
        s = _Query()
        on, off = s.simplex("p", 2), s.simplex("q", 2)
        s.add(f"(< {on[1]} {off[1]})" if y == 1 else f"(> {on[1]} {off[1]})")
        _wins(s, alpha, actions, {d}, on, tier, "on", valid)
        _wins(s, alpha, actions, others, off, tier, "off", valid)
        return s, lambda val: (on.read(val), off.read(val))

    def confirm(w):
        b_on, b_off = w
        return (exact_winner(alpha, actions, b_on, valid)[1] == d
                and exact_winner(alpha, actions, b_off, valid)[1] != d)

    return _tiers(build, confirm)


def threshold_defect(alpha: np.ndarray, actions: np.ndarray, d: int, y: int,
                     valid: Valid = None) -> SmtWitness | None:
    """The region of declaration d (of class y) must be convex and, if not empty, contain the
    vertex "certainly y" — for two classes exactly "an upper (y = 1) or lower (y = 0)
    interval", queried directly as an order defect. Returns witness beliefs, or None."""
    n = alpha.shape[1]
    if n == 2:
        return find_order_defect(alpha, actions, d, y, valid)
    vertex = tuple(Fraction(int(i == y)) for i in range(n))
    if exact_winner(alpha, actions, vertex, valid)[1] != d:
        w = find_action(alpha, actions, d, valid=valid)
        if w is not None:
            return SmtWitness(w.beliefs + (vertex,), w.tier)
        return None
    return find_nonconvex(alpha, actions, d, valid)
