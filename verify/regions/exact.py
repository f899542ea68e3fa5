"""Action regions for verification, decided in exact rational arithmetic.

`lifedet.policy` owns the regions (float breakpoints of the upper envelope, tie rule "lowest row
wins"). A verdict must not rest on floating-point crossings, so this module recomputes every
volume's envelope with `fractions.Fraction` (alpha entries are floats, hence exact dyadic
rationals; crossings of two such lines are rationals), certifies the float regions against it
(same rows, breakpoints within 1e-9) and answers the region queries the checkers ask: which
actions occur where, is the biotic region an upper interval, where does a declaration happen
below a confidence threshold. Every witness belief is re-checked with `exact_action`, a
brute-force exact argmax that implements the onboard tie rule independently of the sweep.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from lifedet.policy import AlphaVectorPolicy
from verify.arithmetic import logit, two_class

BREAKPOINT_TOLERANCE = 1e-9  # float breakpoints of lifedet.policy must lie this close to exact


@dataclass(frozen=True)
class Piece:
    """A maximal part of [0, 1] where one row acts: a point {lo} or an open interval (lo, hi)."""

    lo: Fraction
    hi: Fraction
    row: int
    action: int

    @property
    def is_point(self) -> bool:
        return self.lo == self.hi

    def witness(self) -> Fraction:
        """A belief inside the piece (its point, or the midpoint of the interval)."""
        return self.lo if self.is_point else (self.lo + self.hi) / 2

    def as_dict(self) -> dict:
        return {"lo": float(self.lo), "hi": float(self.hi), "lo_exact": str(self.lo),
                "hi_exact": str(self.hi), "point": self.is_point, "row": self.row,
                "action": self.action}


@dataclass(frozen=True)
class VolumeRegions:
    """Exact envelope of one volume level: breakpoints (0 and 1 included), the row winning at
    each breakpoint and the row winning on each open interval to its right."""

    volume: int
    points: tuple[Fraction, ...]
    point_row: tuple[int, ...]
    open_row: tuple[int, ...]  # len(points) - 1

    def pieces(self, action_of_row: np.ndarray) -> list[Piece]:
        out = []
        for k, p in enumerate(self.points):
            out.append(Piece(p, p, self.point_row[k], int(action_of_row[self.point_row[k]])))
            if k < len(self.open_row):
                r = self.open_row[k]
                out.append(Piece(p, self.points[k + 1], r, int(action_of_row[r])))
        return out

    def row_at(self, b: Fraction) -> int:
        """Winning row at an exact belief, by locating it among the exact breakpoints."""
        import bisect

        k = bisect.bisect_left(self.points, b)
        if k < len(self.points) and self.points[k] == b:
            return self.point_row[k]
        return self.open_row[k - 1]


@dataclass(frozen=True)
class ExactRegions:
    volumes: tuple[VolumeRegions, ...]
    action_of_row: np.ndarray
    mismatches: tuple[str, ...]  # where lifedet.policy's float regions disagree (a bug there)

    def pieces(self, x: int) -> list[Piece]:
        return self.volumes[x].pieces(self.action_of_row)

    def logit_breakpoints(self, x: int) -> np.ndarray:
        """Interior breakpoints of volume x in log-odds (floats, for the abstraction's cells)."""
        return np.array([logit(p) for p in self.volumes[x].points[1:-1]])

    def actions(self, x: int) -> set[int]:
        return {p.action for p in self.pieces(x)}


# ---------------------------------------------------------------------------------------------
# exact arithmetic


def _valid_at(policy: AlphaVectorPolicy, r: int, b: Fraction) -> bool:
    """Whether vector r is valid at the exact belief b (always, without validity intervals)."""
    if policy.valid_lo is None or policy.valid_hi is None:
        return True
    return Fraction(float(policy.valid_lo[r])) <= b <= Fraction(float(policy.valid_hi[r]))


def exact_action(policy: AlphaVectorPolicy, x: int, belief: Sequence[Fraction]) -> tuple[int, int]:
    """(row, action) of the onboard rule at an exact belief: argmax of α·b over the vectors of
    volume x valid there, the lowest row among exact ties. Brute force, independent of any
    sweep."""
    s, e = int(policy.start[x]), int(policy.start[x + 1])
    best_row, best_val = -1, None
    for r in range(s, e):
        if not _valid_at(policy, r, belief[-1]):
            continue
        v = sum((Fraction(float(a)) * b for a, b in zip(policy.alpha[r], belief)), Fraction(0))
        if best_val is None or v > best_val:
            best_row, best_val = r, v
    return best_row, int(policy.action[best_row])


def exact_envelope(a0: Sequence[Fraction], slope: Sequence[Fraction], rows: Sequence[int]) -> tuple[list, list, list]:
    """Upper envelope of the lines a0 + slope·b on [0, 1], exactly, with the onboard tie rule.

    Same sweep as `lifedet.policy.envelope` but in rationals: at a point the lowest tied row
    wins; on an open interval the line maximal just right of its left end (steepest of those
    tied there, then lowest row). Returns (points, point_row, open_row)."""
    n = len(rows)

    def lowest(idx):
        return min(idx, key=lambda i: rows[i])

    def steepest(idx):
        m = max(slope[i] for i in idx)
        return lowest([i for i in idx if slope[i] == m])

    top = max(a0)
    tied0 = [i for i in range(n) if a0[i] == top]
    points, point_row, open_row = [Fraction(0)], [rows[lowest(tied0)]], []
    cur, b = steepest(tied0), Fraction(0)
    while True:
        best, crossing = None, []
        for i in range(n):
            if slope[i] > slope[cur]:
                c = (a0[cur] - a0[i]) / (slope[i] - slope[cur])
                if c > b:
                    if best is None or c < best:
                        best, crossing = c, [i]
                    elif c == best:
                        crossing.append(i)
        open_row.append(rows[cur])
        if best is None or best >= 1:
            v1 = [a0[i] + slope[i] for i in range(n)]
            m = max(v1)
            points.append(Fraction(1))
            point_row.append(rows[lowest([i for i in range(n) if v1[i] == m])])
            break
        points.append(best)
        point_row.append(rows[lowest(crossing + [cur])])
        cur, b = steepest(crossing), best
    return points, point_row, open_row


def exact_valid_envelope(a0: Sequence[Fraction], slope: Sequence[Fraction], rows: Sequence[int],
                         lo: Sequence[Fraction], hi: Sequence[Fraction]) -> tuple[list, list, list]:
    """`exact_envelope` of lines valid only on [lo[i], hi[i]] (a policy planned inside flight
    rules): every validity end is a point (the lowest row among the best valid there), and on
    each open segment between ends the lines valid on all of it are swept with the onboard tie
    rule. Written independently of `lifedet.policy.valid_envelope`, in rationals."""
    n = len(rows)
    ends = sorted({Fraction(0), Fraction(1)} | {v for v in lo if 0 <= v <= 1} | {v for v in hi if 0 <= v <= 1})

    def lowest(idx):
        return min(idx, key=lambda i: rows[i])

    def value(i, b):
        return a0[i] + slope[i] * b

    points, point_row, open_row = [], [], []
    for k, e in enumerate(ends):
        at = [i for i in range(n) if lo[i] <= e <= hi[i]]
        top = max(value(i, e) for i in at)
        points.append(e)
        point_row.append(rows[lowest([i for i in at if value(i, e) == top])])
        if k == len(ends) - 1:
            break
        s1 = ends[k + 1]
        seg = [i for i in range(n) if lo[i] <= e and hi[i] >= s1]
        top = max(value(i, e) for i in seg)
        tied = [i for i in seg if value(i, e) == top]
        steep = max(slope[i] for i in tied)
        cur, b = lowest([i for i in tied if slope[i] == steep]), e
        while True:
            best, crossing = None, []
            for i in seg:
                if slope[i] > slope[cur]:
                    c = (a0[cur] - a0[i]) / (slope[i] - slope[cur])
                    if b < c < s1:
                        if best is None or c < best:
                            best, crossing = c, [i]
                        elif c == best:
                            crossing.append(i)
            open_row.append(rows[cur])
            if best is None:
                break
            points.append(best)
            point_row.append(rows[lowest(crossing + [cur])])
            steep = max(slope[i] for i in crossing)
            cur, b = lowest([i for i in crossing if slope[i] == steep]), best
    open_row.append(open_row[-1])
    return points, point_row, open_row[:len(points) - 1]


def certify(policy: AlphaVectorPolicy) -> ExactRegions:
    """Exact regions of a two-class policy, and where `policy.regions` (floats) disagrees.

    A row is skipped only when floats prove it strictly below the envelope everywhere (its
    value is below the interval winner's by a margin far above rounding at both ends of every
    float interval); all remaining rows enter the exact sweep. A policy with validity intervals
    (planned inside flight rules) is swept segment by segment, every row entering."""
    fl = policy.regions
    vols, mism = [], []
    for x in range(policy.n_volumes):
        s, e = int(policy.start[x]), int(policy.start[x + 1])
        rows = np.arange(s, e)
        if policy.valid_lo is not None and policy.valid_hi is not None:
            cand = rows
            a0 = [Fraction(float(policy.alpha[r, 0])) for r in cand]
            sl = [Fraction(float(policy.alpha[r, 1])) - a for r, a in zip(cand, a0)]
            pts, prow, orow = exact_valid_envelope(
                a0, sl, [int(r) for r in cand], [Fraction(float(policy.valid_lo[r])) for r in cand],
                [Fraction(float(policy.valid_hi[r])) for r in cand])
        else:
            cand = _candidates(policy.alpha, rows, fl, x)
            a0 = [Fraction(float(policy.alpha[r, 0])) for r in cand]
            sl = [Fraction(float(policy.alpha[r, 1])) - a for r, a in zip(cand, a0)]
            pts, prow, orow = exact_envelope(a0, sl, [int(r) for r in cand])
        vr = VolumeRegions(x, tuple(pts), tuple(prow), tuple(orow))
        vols.append(vr)
        ps, pe = int(fl.start[x]), int(fl.start[x + 1])
        fpts = fl.points[ps:pe]
        if (len(fpts) != len(pts) or list(fl.point_row[ps:pe]) != prow
                or list(fl.open_row[ps:pe - 1]) != orow
                or np.max(np.abs(fpts - np.array([float(p) for p in pts]))) > BREAKPOINT_TOLERANCE):
            mism.append(f"volume {x}: " + _difference(fpts, fl.point_row[ps:pe], fl.open_row[ps:pe - 1],
                                                      [float(p) for p in pts], prow, orow, policy.action))
    return ExactRegions(tuple(vols), np.asarray(policy.action), tuple(mism))


def _difference(fpts, fprow, forow, pts, prow, orow, action) -> str:
    """Where the float regions first differ from the exact ones, in one line: the belief, the
    rows and their actions (a different row with the same action changes no decision)."""
    act = np.asarray(action)
    head = "" if len(fpts) == len(pts) else f"{len(fpts)} float breakpoints, {len(pts)} exact; "
    for i in range(min(len(fpts), len(pts))):
        if abs(float(fpts[i]) - pts[i]) > BREAKPOINT_TOLERANCE or int(fprow[i]) != prow[i]:
            fa, ea = int(act[int(fprow[i])]), int(act[prow[i]])
            return (head + f"first at the breakpoint b = {pts[i]:.12g} (float {float(fpts[i]):.12g}): float row "
                    f"{int(fprow[i])} (action {fa}), exact row {prow[i]} (action {ea})"
                    + ("" if fa == ea else ", a different action"))
        if i < min(len(forow), len(orow)) and int(forow[i]) != orow[i]:
            fa, ea = int(act[int(forow[i])]), int(act[orow[i]])
            nxt = pts[i + 1] if i + 1 < len(pts) else 1.0
            return (head + f"first on ({pts[i]:.12g}, {nxt:.12g}): float row {int(forow[i])} (action {fa}), "
                    f"exact row {orow[i]} (action {ea})" + ("" if fa == ea else ", a different action"))
    n = min(len(fpts), len(pts))
    extra = ([f"{float(q):.17g}" for q in fpts[n:]] if len(fpts) > n else [f"{q:.17g}" for q in pts[n:]])
    return head + (f"the same up to b = {pts[n - 1]:.17g}; then only the "
                   f"{'float' if len(fpts) > n else 'exact'} regions have the breakpoints {', '.join(extra)}")


def _candidates(alpha: np.ndarray, rows: np.ndarray, fl, x: int) -> np.ndarray:
    """Rows that may touch the envelope of volume x (see `certify`)."""
    ps, pe = int(fl.start[x]), int(fl.start[x + 1])
    pts = fl.points[ps:pe]
    win = fl.open_row[ps:pe - 1]
    a = alpha[rows]  # (k, 2)
    keep = np.zeros(len(rows), dtype=bool)
    for end in (pts[:-1], pts[1:]):
        vals = a[:, 0][:, None] * (1 - end)[None, :] + a[:, 1][:, None] * end[None, :]  # (k, m)
        wv = alpha[win, 0] * (1 - end) + alpha[win, 1] * end
        scale = np.abs(a).sum(axis=1)[:, None] + np.abs(alpha[win]).sum(axis=1)[None, :]
        keep |= np.any(vals >= wv[None, :] - 1e-9 * (scale + 1e-300), axis=1)
    keep[np.isin(rows, np.concatenate([fl.point_row[ps:pe], win]))] = True
    return rows[keep]


# ---------------------------------------------------------------------------------------------
# region queries


@dataclass(frozen=True)
class RegionWitness:
    """Exact beliefs at one volume showing a region defect, with the pieces involved."""

    volume: int
    beliefs: tuple[Fraction, ...]
    actions: tuple[int, ...]
    pieces: tuple[Piece, ...]
    what: str
    action: int = -1  # the action whose region is defective

    def as_dict(self) -> dict:
        return {"volume": self.volume, "action": self.action, "beliefs": [float(b) for b in self.beliefs],
                "beliefs_exact": [str(b) for b in self.beliefs], "actions": list(self.actions),
                "pieces": [p.as_dict() for p in self.pieces], "what": self.what}


def infeasible_pieces(er: ExactRegions, feasible: np.ndarray, x: int) -> list[Piece]:
    """Pieces of volume x whose action cannot run at x (`feasible[a, x]` false)."""
    return [p for p in er.pieces(x) if not feasible[p.action, x]]


def threshold_defects(er: ExactRegions, x: int, declares: np.ndarray) -> list[RegionWitness]:
    """Two-class threshold structure at volume x: for each declaring action d of class 1 the
    set where d acts must be an upper interval (a suffix of [0, 1]), and for class 0 a lower
    interval (a prefix). A defect is witnessed by b1 < b2 where the order is broken."""
    pieces = er.pieces(x)
    out = []
    for d in np.flatnonzero(declares >= 0):
        y = int(declares[d])
        if y not in (0, 1):
            continue
        seq = pieces if y == 1 else pieces[::-1]  # class 1: d must be a suffix; class 0: a prefix
        on = [p.action == d for p in seq]
        if not any(on):
            continue
        first = on.index(True)
        gap = [i for i in range(first, len(seq)) if not on[i]]
        if gap:
            # witnesses inside open intervals where possible: a breakpoint is an exact tie,
            # which floating-point evaluation may break the other way
            run_d = [i for i in range(first, gap[0]) if not seq[i].is_point] or [first]
            run_n = [i for i in gap if not seq[i].is_point] or gap
            pd, pn = seq[run_d[0]], seq[run_n[0]]
            b_on, b_off = pd.witness(), pn.witness()
            lo_p, hi_p = (pd, pn) if y == 1 else (pn, pd)
            lo_b, hi_b = (b_on, b_off) if y == 1 else (b_off, b_on)
            island = any(on[i] for i in range(gap[0], len(seq)))
            what = (f"{'island of' if island else 'region of'} action {int(d)} (declares class {y}) "
                    f"{'below' if y == 1 else 'above'} a belief where another action acts")
            out.append(RegionWitness(x, (lo_b, hi_b), (lo_p.action, hi_p.action), (lo_p, hi_p), what, int(d)))
    return out


def confidence_defects(er: ExactRegions, x: int, declares: np.ndarray,
                       min_posterior: dict[int, float]) -> list[RegionWitness]:
    """Pieces at volume x where a declaration of class y acts at a belief whose posterior of y
    is below `min_posterior[y]` (two classes: class 1 needs b ≥ T, class 0 needs 1 − b ≥ T)."""
    out = []
    for p in er.pieces(x):
        y = int(declares[p.action])
        if y < 0 or y not in min_posterior:
            continue
        t = Fraction(min_posterior[y]) if y == 1 else 1 - Fraction(min_posterior[y])
        if y == 1 and p.lo < t:  # some b in the piece has b < t
            b = p.lo if p.is_point else (p.lo + min(p.hi, t)) / 2
        elif y == 0 and p.hi > t:
            b = p.hi if p.is_point else (max(p.lo, t) + p.hi) / 2
        else:
            continue
        out.append(RegionWitness(x, (b,), (p.action,), (p,),
                                 f"action {p.action} declares class {y} at P(class 1) = {float(b):.6g}",
                                 p.action))
    return out


def recheck_witness(policy: AlphaVectorPolicy, w: RegionWitness) -> bool:
    """Every belief of the witness gets the claimed action under the exact onboard rule, and
    every breakpoint bounding a cited piece is an exact tie of its two neighbouring rows."""
    for b, a in zip(w.beliefs, w.actions):
        if exact_action(policy, w.volume, two_class(b))[1] != a:
            return False
    return all(recheck_piece(policy, w.volume, p) for p in w.pieces)


def recheck_piece(policy: AlphaVectorPolicy, x: int, p: Piece) -> bool:
    """The piece's row wins (exactly) inside it, and ties with the winner beyond each interior
    end (so the end is a true breakpoint)."""
    if exact_action(policy, x, two_class(p.witness()))[0] != p.row:
        return False
    rows = range(int(policy.start[x]), int(policy.start[x + 1]))
    for end in ((p.lo, p.hi) if not p.is_point else ()):
        if 0 < end < 1:
            if policy.valid_lo is not None and policy.valid_hi is not None and any(
                    Fraction(float(policy.valid_lo[r])) == end or Fraction(float(policy.valid_hi[r])) == end
                    for r in rows):
                continue  # a validity end: the set of valid rows changes there
            v = _value(policy, p.row, end)
            best = max(_value(policy, r, end) for r in rows if _valid_at(policy, r, end))
            if v != best:
                return False
    return True


def _value(policy: AlphaVectorPolicy, r: int, b: Fraction) -> Fraction:
    return Fraction(float(policy.alpha[r, 0])) * (1 - b) + Fraction(float(policy.alpha[r, 1])) * b
