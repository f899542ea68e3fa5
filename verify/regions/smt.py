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


def exact_winner(alpha: np.ndarray, actions: np.ndarray, b: Sequence[Fraction]) -> tuple[int, int]:
    """(local row, action) of the onboard argmax at an exact belief: lowest row among ties."""
    best, bv = -1, None
    for r in range(len(alpha)):
        v = sum((Fraction(float(a)) * y for a, y in zip(alpha[r], b)), Fraction(0))
        if bv is None or v > bv:
            best, bv = r, v
    return best, int(actions[best])


# ---------------------------------------------------------------------------------------------
# encoding helpers


def _z3():
    import z3

    return z3


@functools.lru_cache(maxsize=1 << 16)
def _q(v: float):
    """The double `v` as an exact z3 rational. (`z3.RealVal` of the Fraction builds the same
    numeral as `z3.Q(num, den)` without Q's simplify call: 7× faster, and the queries build
    thousands of them, the same alpha entries again for every threshold and tier: cached.)"""
    return _z3().RealVal(Fraction(float(v)))


def _dot(row: np.ndarray, b: list):
    z3 = _z3()
    return z3.Sum([_q(a) * y for a, y in zip(row, b)])


def _simplex(s, name: str, n: int, total=None) -> list:
    z3 = _z3()
    b = [z3.Real(f"{name}{i}") for i in range(n)]
    s.add(*[y >= 0 for y in b])
    s.add(z3.Sum(b) == (1 if total is None else total))
    return b


def _value(m) -> Callable:
    def val(v) -> Fraction:
        r = m.eval(v, model_completion=True)
        return Fraction(r.numerator_as_long(), r.denominator_as_long())
    return val


def _wins(s, alpha: np.ndarray, actions: np.ndarray, a_set: set[int], b: list, tier: str, tag: str) -> None:
    """Constrain "the winner at (scaled) belief b has an action in a_set" in one of three tiers.

    conservative: some a_set row ≥ M ≥ every other row (ties count as wins);
    strict: some a_set row > M ≥ every other row (no ties with other actions);
    exact: some a_set row r beats every lower row strictly and every higher row weakly."""
    z3 = _z3()
    mine = [r for r in range(len(alpha)) if int(actions[r]) in a_set]
    other = [r for r in range(len(alpha)) if int(actions[r]) not in a_set]
    if not mine:
        s.add(z3.BoolVal(False))
        return
    vals = [_dot(alpha[r], b) for r in range(len(alpha))]
    if tier == "exact":
        s.add(z3.Or([z3.And([vals[r] > vals[t] for t in range(r)] +
                            [vals[r] >= vals[t] for t in range(r + 1, len(alpha))])
                     for r in mine]))
        return
    m = z3.Real(f"M_{tag}")
    s.add(*[m >= vals[t] for t in other])
    s.add(z3.Or([(vals[r] > m) if tier == "strict" else (vals[r] >= m) for r in mine]))


def _tiers(build: Callable[[str], tuple], confirm: Callable[[tuple], bool]) -> SmtWitness | None:
    """Run a query conservatively, then strictly, then exactly; return the first witness that
    the exact re-check confirms, None if the exact tier is unsatisfiable."""
    z3 = _z3()
    for tier in ("conservative", "strict", "exact"):
        s, read = build(tier)
        r = s.check()
        if r == z3.unsat:
            if tier == "conservative":
                return None  # the conservative encoding over-approximates: nothing anywhere
            continue
        if r != z3.sat:
            raise RuntimeError(f"z3 returned {r} on a linear real query")
        w = read(s.model())
        if confirm(w):
            return SmtWitness(w, tier)
    return None


# ---------------------------------------------------------------------------------------------
# queries


def find_action(alpha: np.ndarray, actions: np.ndarray, a: int | set[int],
                below: tuple[int, Fraction] | None = None,
                above: tuple[int, Fraction] | None = None) -> SmtWitness | None:
    """A belief where the policy (vectors `alpha` of one volume, local rows) takes action `a`
    (or any action of a set), optionally with b[y] < t (`below=(y, t)`) or b[y] > t
    (`above=(y, t)`); None if there is none."""
    n = alpha.shape[1]
    a_set = {a} if isinstance(a, (int, np.integer)) else set(a)

    def build(tier):
        z3 = _z3()
        s = z3.Solver()
        b = _simplex(s, "b", n)
        if below is not None:
            s.add(b[below[0]] < z3.Q(below[1].numerator, below[1].denominator))
        if above is not None:
            s.add(b[above[0]] > z3.Q(above[1].numerator, above[1].denominator))
        _wins(s, alpha, actions, a_set, b, tier, "a")
        return s, lambda m: (tuple(_value(m)(y) for y in b),)

    def confirm(w):
        (bb,) = w
        ok = exact_winner(alpha, actions, bb)[1] in a_set
        if below is not None:
            ok &= bb[below[0]] < below[1]
        if above is not None:
            ok &= bb[above[0]] > above[1]
        return ok

    return _tiers(build, confirm)


def find_nonconvex(alpha: np.ndarray, actions: np.ndarray, a: int) -> SmtWitness | None:
    """Beliefs b1, b3 where action a acts and a point b2 on the segment between them where it
    does not (the region of a is not convex); None if it is convex.

    Scaled beliefs c1 = θ·b1 and c3 = (1 − θ)·b3 keep it linear: b2 = c1 + c3, and "a wins at
    b1" is homogeneous in b1, so it holds at c1."""
    n = alpha.shape[1]
    others = {int(v) for v in actions} - {a}

    def build(tier):
        z3 = _z3()
        s = z3.Solver()
        th = z3.Real("theta")
        s.add(th > 0, th < 1)
        c1 = _simplex(s, "c", n, th)
        c3 = _simplex(s, "d", n, 1 - th)
        c2 = [u + v for u, v in zip(c1, c3)]
        _wins(s, alpha, actions, {a}, c1, tier, "1")
        _wins(s, alpha, actions, {a}, c3, tier, "3")
        _wins(s, alpha, actions, others, c2, tier, "2")

        def read(m):
            val = _value(m)
            t = val(th)
            b1 = tuple(val(y) / t for y in c1)
            b3 = tuple(val(y) / (1 - t) for y in c3)
            b2 = tuple(t * u + (1 - t) * v for u, v in zip(b1, b3))
            return b1, b2, b3
        return s, read

    def confirm(w):
        b1, b2, b3 = w
        return (exact_winner(alpha, actions, b1)[1] == a and exact_winner(alpha, actions, b3)[1] == a
                and exact_winner(alpha, actions, b2)[1] != a)

    return _tiers(build, confirm)


def find_order_defect(alpha: np.ndarray, actions: np.ndarray, d: int, y: int) -> SmtWitness | None:
    """Two classes: beliefs b_on, b_off with d acting at b_on and another action at b_off,
    b_on < b_off if y = 1 (the region of d is not an upper interval), b_on > b_off if y = 0
    (not a lower interval). Returns (b_on, b_off) or None."""
    others = {int(v) for v in actions} - {d}

    def build(tier):
        z3 = _z3()
        s = z3.Solver()
        on, off = _simplex(s, "p", 2), _simplex(s, "q", 2)
        s.add(on[1] < off[1] if y == 1 else on[1] > off[1])
        _wins(s, alpha, actions, {d}, on, tier, "on")
        _wins(s, alpha, actions, others, off, tier, "off")
        return s, lambda m: (tuple(_value(m)(v) for v in on), tuple(_value(m)(v) for v in off))

    def confirm(w):
        b_on, b_off = w
        return (exact_winner(alpha, actions, b_on)[1] == d
                and exact_winner(alpha, actions, b_off)[1] != d)

    return _tiers(build, confirm)


def threshold_defect(alpha: np.ndarray, actions: np.ndarray, d: int, y: int) -> SmtWitness | None:
    """The region of declaration d (of class y) must be convex and, if not empty, contain the
    vertex "certainly y" — for two classes exactly "an upper (y = 1) or lower (y = 0)
    interval", queried directly as an order defect. Returns witness beliefs, or None."""
    n = alpha.shape[1]
    if n == 2:
        return find_order_defect(alpha, actions, d, y)
    vertex = tuple(Fraction(int(i == y)) for i in range(n))
    if exact_winner(alpha, actions, vertex)[1] != d:
        w = find_action(alpha, actions, d)
        if w is not None:
            return SmtWitness(w.beliefs + (vertex,), w.tier)
        return None
    return find_nonconvex(alpha, actions, d)
