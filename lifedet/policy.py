"""Alpha-vector policies: the `policy.npz` file, exact action regions, the onboard executor.

File layout (format 1, or 2 with validity intervals; read without pickles, every size checked
first: `lifedet.fileio.npz_arrays`):

=================  ==========================  ===============================================
array              dtype / shape               meaning
=================  ==========================  ===============================================
format_version     int64 ()                    1, or 2 when valid_lo/valid_hi are present
alpha              float64 (n, n_hidden)       alpha vectors, hidden classes in mission order
action             int64 (n,)                  action index of each vector (model convention)
volume             int64 (n,)                  volume level of each vector, sorted ascending
action_names       unicode (n_actions,)        names, for readers without the mission
model_fingerprint  unicode ()                  `lifedet.model.fingerprint` of the solved model
mission_toml       unicode ()                  the effective mission text (overrides written in)
solver             unicode ()                  JSON: name, version, root bounds, ... (old files: lambda)
valid_lo           float64 (n,)                format 2: each vector is valid only where
valid_hi           float64 (n,)                valid_lo <= b <= valid_hi (a rule-compliant policy)
=================  ==========================  ===============================================

Every volume level 0..V has at least one vector. The policy's action at (x, b) is
`action[argmax over rows r with volume[r] == x (and valid_lo[r] <= b <= valid_hi[r]) of
alpha[r] · b]`, ties broken towards the lowest row — the rule the onboard executor implements
and every other component follows. The validity intervals of a policy planned inside flight
rules (`lifedet.rules`, `lifedet.solvers.ruled`) cover [0, 1] at every volume.

For two hidden classes the rule is compiled into exact **regions**: per volume, the sorted
breakpoints of the upper envelope of the lines b ↦ α0(1−b) + α1·b, each breakpoint itself a
point region (where the tie rule decides), and the open intervals between them.
"""
from __future__ import annotations

import hashlib
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from lifedet.errors import FingerprintMismatch, InputError
from lifedet.fileio import atomic_path

FORMAT_VERSION = 1  # a policy without validity intervals (byte-identical to earlier files)
FORMAT_VALIDITY = 2  # with valid_lo / valid_hi
REQUIRED = ("format_version", "alpha", "action", "volume", "action_names", "model_fingerprint",
            "mission_toml", "solver")


# ---------------------------------------------------------------------------------------------
# the onboard executor: plain Python, no numpy, the code that would fly


def execute(alpha: Sequence[Sequence[float]], actions: Sequence[int], belief: Sequence[float],
            valid_lo: Sequence[float] | None = None, valid_hi: Sequence[float] | None = None) -> int:
    """The action of the vectors of one volume level at `belief` (a probability per hidden class).

    Plain floats and a single loop: argmax of α·b, the first (lowest-row) maximum wins, among
    the vectors valid at b = belief[-1] when validity intervals are given. For two classes the
    value is computed as α0·b0 + α1·b1 with b0 = 1 − b1, the same expression the regions use."""
    best_row, best_val = 0, -math.inf
    for r, vec in enumerate(alpha):
        if valid_lo is not None and valid_hi is not None and not valid_lo[r] <= belief[-1] <= valid_hi[r]:
            continue
        v = 0.0
        for a_y, b_y in zip(vec, belief):
            v += a_y * b_y
        if v > best_val:
            best_row, best_val = r, v
    return int(actions[best_row])


# ---------------------------------------------------------------------------------------------
# regions (two hidden classes)


@dataclass(frozen=True)
class Regions:
    """Exact action regions of a two-class policy, concatenated over volume levels.

    For volume x, `points[start[x]:start[x+1]]` are the sorted breakpoints in b = P(class 1),
    always beginning with 0.0 and ending with 1.0. `point_row[k]` is the row that wins exactly
    at `points[k]`, `open_row[k]` the row that wins on the open interval (points[k], points[k+1])
    (unused for the last point of a volume).
    """

    start: np.ndarray  # (X+1,)
    points: np.ndarray  # (P,)
    point_row: np.ndarray  # (P,)
    open_row: np.ndarray  # (P,)
    action_of_row: np.ndarray = field(repr=False)

    def rows(self, x: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Winning row for each (volume, belief) pair, vectorised, exact tie rule.

        A lexicographic search on (volume, b), done by numpy's ordering of complex numbers
        (real part first), avoids per-volume loops and keeps b in full precision."""
        x = np.asarray(x, dtype=np.int64)
        b = np.asarray(b, dtype=float)
        keys = self._keys
        q = x.astype(float) + 1j * b
        k = np.searchsorted(keys, q, side="left")
        k = np.minimum(k, len(self.points) - 1)
        at_point = keys[k] == q
        return np.where(at_point, self.point_row[k], self.open_row[np.maximum(k - 1, 0)])

    def actions(self, x: np.ndarray, b: np.ndarray) -> np.ndarray:
        return self.action_of_row[self.rows(x, b)]

    @cached_property
    def _keys(self) -> np.ndarray:
        vol = np.repeat(np.arange(len(self.start) - 1), np.diff(self.start))
        return vol.astype(float) + 1j * self.points

    def volume(self, x: int) -> list[tuple[float, float, int, int]]:
        """Intervals of volume x as (lo, hi, row on the open interval, row at lo)."""
        s, e = self.start[x], self.start[x + 1]
        return [(float(self.points[k]), float(self.points[k + 1]), int(self.open_row[k]),
                 int(self.point_row[k])) for k in range(s, e - 1)]


def envelope(alpha: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upper envelope on b ∈ [0, 1] of the lines α0·(1−b) + α1·b for the given rows.

    Returns (points, point_row, open_row) as in `Regions`. Tie rule: at a point, the lowest row
    among the lines tied there; on an open interval, the line that is maximal just right of its
    left end (the steepest of those tied at the left end, then the lowest row). A sweep from
    b = 0: the next breakpoint is the nearest crossing with a steeper line.
    """
    alpha = np.asarray(alpha, dtype=float)
    rows = np.arange(len(alpha)) if rows is None else np.asarray(rows)
    a0, a1 = alpha[rows, 0], alpha[rows, 1]
    slope = a1 - a0

    def lowest(idx: np.ndarray) -> int:
        return int(idx[np.argmin(rows[idx])])

    def steepest(idx: np.ndarray) -> int:
        return lowest(idx[slope[idx] == slope[idx].max()])

    tied0 = np.flatnonzero(a0 == a0.max())
    points, point_row, open_row = [0.0], [int(rows[lowest(tied0)])], []
    cur, b = steepest(tied0), 0.0
    while True:
        up = np.flatnonzero(slope > slope[cur])
        with np.errstate(divide="ignore", invalid="ignore"):
            cross = (a0[cur] - a0[up]) / (slope[up] - slope[cur])
        ok = cross > b
        nxt = float(cross[ok].min()) if np.any(ok) else 1.0
        open_row.append(int(rows[cur]))
        if nxt >= 1.0:
            v1 = a0 + slope  # value at b = 1
            tied = np.union1d(np.flatnonzero(v1 == v1.max()), [cur])
            points.append(1.0)
            point_row.append(int(rows[lowest(tied)]))
            break
        crossing = up[ok][cross[ok] == nxt]
        points.append(nxt)
        point_row.append(int(rows[lowest(np.append(crossing, cur))]))
        cur, b = steepest(crossing), nxt
    open_row.append(open_row[-1])  # the last point has no interval to its right
    return (np.array(points), np.array(point_row, dtype=np.int64),
            np.array(open_row, dtype=np.int64))


CROSS_ULPS = 8  # crossings this close (in ulps of b) are one crossing (`valid_envelope`)


def valid_envelope(alpha: np.ndarray, rows: np.ndarray, lo: np.ndarray,
                   hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`envelope` of vectors valid only on [lo[r], hi[r]] (a rule-compliant policy,
    `lifedet.rules`): at each belief the best vector *valid there* acts. The line is cut at
    every validity end; each end is a point region (the lowest row among the best valid there),
    and on each open segment between ends the vectors valid on all of it form an ordinary
    envelope (same tie rule). Every belief must have a valid vector (`_validate_validity`).
    The compiled twin (`lifedet.native`) runs where it is built: the same arrays."""
    from lifedet import native

    alpha = np.asarray(alpha, dtype=float)
    rows = np.asarray(rows)
    fn = native.function("valid_envelope")
    if fn is not None and len(rows):
        return _valid_envelope_native(fn, alpha, rows, lo, hi)
    return _valid_envelope_py(alpha, rows, lo, hi)


def _valid_envelope_native(fn, alpha: np.ndarray, rows: np.ndarray, lo: np.ndarray,
                           hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a0 = np.ascontiguousarray(alpha[rows, 0])
    a1 = np.ascontiguousarray(alpha[rows, 1])
    lo_r = np.ascontiguousarray(lo[rows], dtype=float)
    hi_r = np.ascontiguousarray(hi[rows], dtype=float)
    r = np.ascontiguousarray(rows, dtype=np.int64)
    cap = 4 * len(r) + 16
    while True:
        pts, prow, orow = np.empty(cap), np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64)
        k = int(fn(len(r), a0, a1, lo_r, hi_r, r, cap, pts, prow, orow))
        if k > 0:
            return pts[:k].copy(), prow[:k].copy(), orow[:k].copy()
        if k == 0:  # a belief without a valid vector: the Python twin says where
            return _valid_envelope_py(alpha, rows, lo, hi)
        cap = -k


def _valid_envelope_py(alpha: np.ndarray, rows: np.ndarray, lo: np.ndarray,
                       hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a0, a1 = alpha[rows, 0], alpha[rows, 1]
    sl = a1 - a0
    lo_r, hi_r = lo[rows], hi[rows]
    ends = np.unique(np.concatenate([[0.0, 1.0], lo_r, hi_r]))
    ends = ends[(ends >= 0.0) & (ends <= 1.0)]

    def lowest(idx: np.ndarray) -> int:
        return int(idx[np.argmin(rows[idx])])

    def best_at(idx: np.ndarray, e: float) -> np.ndarray:
        """The lines of idx maximal at b = e. Compared by their differences to the float
        maximum, (Δα0)(1 − e) + (Δα1)e: vectors that differ in the last bits (robust plans
        and the plans they came from) then rank as the exact regions rank them, where their
        values a0 + sl·e round to the same double over intervals of width 1e-6."""
        v = a0[idx] + sl[idx] * e
        # only lines within the rounding of v of the maximum can be ranked otherwise
        err = 4.0 * (np.spacing(np.max(np.abs(a0[idx]))) + np.spacing(np.max(np.abs(sl[idx])) * max(e, 1e-300)))
        idx = idx[v >= v.max() - err]
        if len(idx) == 1:
            return idx
        m = idx[0]
        d = (a0[idx] - a0[m]) * (1.0 - e) + (a1[idx] - a1[m]) * e
        return idx[d == d.max()]

    points: list[float] = []
    point_row: list[int] = []
    open_row: list[int] = []
    for k, e in enumerate(ends):
        at = np.flatnonzero((lo_r <= e) & (e <= hi_r))
        points.append(float(e))
        point_row.append(int(rows[lowest(best_at(at, float(e)))]))
        if k == len(ends) - 1:
            break
        s1 = ends[k + 1]
        seg = np.flatnonzero((lo_r <= e) & (hi_r >= s1))
        tied = best_at(seg, float(e))
        cur, b = lowest(tied[sl[tied] == sl[tied].max()]), float(e)
        while True:
            up = seg[sl[seg] > sl[cur]]
            with np.errstate(divide="ignore", invalid="ignore"):
                cross = (a0[cur] - a0[up]) / (sl[up] - sl[cur])
            ok = (cross > b) & (cross < s1)
            open_row.append(int(rows[cur]))
            if not np.any(ok):
                break
            nxt = float(cross[ok].min())
            # the lines crossing cur here, to within the rounding of a crossing (a few ulps:
            # two vectors a few ulps apart cross cur a fraction of an ulp apart, in either
            # order once rounded)
            near = cross[ok] <= nxt + CROSS_ULPS * np.spacing(nxt)
            crossing = up[ok][near]
            points.append(nxt)
            point_row.append(int(rows[lowest(np.append(up[ok][cross[ok] == nxt], cur))]))
            # of those, the one above on the right: the highest at the segment's end, then
            # (lines meeting there) the highest here — not the steepest, which for two
            # vectors a few ulps apart can be the one below
            top = best_at(crossing, float(s1))
            cur, b = lowest(best_at(top, nxt) if len(top) > 1 else top), nxt
    open_row.append(open_row[-1])  # the last point has no interval to its right
    return (np.array(points), np.array(point_row, dtype=np.int64),
            np.array(open_row, dtype=np.int64))


def compute_regions(alpha: np.ndarray, action: np.ndarray, volume: np.ndarray, n_volumes: int,
                    valid_lo: np.ndarray | None = None, valid_hi: np.ndarray | None = None) -> Regions:
    start = np.searchsorted(volume, np.arange(n_volumes + 1), side="left")
    pts, prow, orow, offs = [], [], [], [0]
    for x in range(n_volumes):
        rows = np.arange(start[x], start[x + 1])
        if len(rows) == 0:
            raise InputError(f"policy has no alpha vector for volume level {x}")
        if valid_lo is not None and valid_hi is not None and (np.any(valid_lo[rows] > 0) or np.any(valid_hi[rows] < 1)):
            p, pr, orr = valid_envelope(alpha, rows, valid_lo, valid_hi)
        else:
            p, pr, orr = envelope(alpha, rows)
        pts.append(p)
        prow.append(pr)
        orow.append(orr)
        offs.append(offs[-1] + len(p))
    return Regions(start=np.array(offs), points=np.concatenate(pts),
                   point_row=np.concatenate(prow), open_row=np.concatenate(orow),
                   action_of_row=np.asarray(action))


# ---------------------------------------------------------------------------------------------
# the policy


@dataclass(frozen=True)
class AlphaVectorPolicy:
    alpha: np.ndarray
    action: np.ndarray
    volume: np.ndarray
    action_names: tuple[str, ...]
    model_fingerprint: str
    mission_toml: str = field(repr=False)
    solver: dict[str, Any] = field(default_factory=dict)
    # a rule-compliant policy's vectors are valid only on [valid_lo, valid_hi] (b = P(class 1));
    # None: every vector everywhere (a policy without rules; files of format 1)
    valid_lo: np.ndarray | None = field(default=None, repr=False)
    valid_hi: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        _validate_arrays("<policy>", self.alpha, self.action, self.volume, len(self.action_names))
        if self.valid_lo is not None or self.valid_hi is not None:
            _validate_validity("<policy>", self.valid_lo, self.valid_hi, self.volume)

    @property
    def has_validity(self) -> bool:
        return self.valid_lo is not None

    def valid(self, x: int, b: float) -> np.ndarray:
        """Which vectors of volume x are valid at belief b (all without validity intervals)."""
        s, e = self.start[x], self.start[x + 1]
        if self.valid_lo is None or self.valid_hi is None:
            return np.ones(e - s, dtype=bool)
        return (self.valid_lo[s:e] <= b) & (b <= self.valid_hi[s:e])

    @property
    def n_volumes(self) -> int:
        return int(self.volume[-1]) + 1

    @property
    def n_hidden(self) -> int:
        return self.alpha.shape[1]

    @cached_property
    def start(self) -> np.ndarray:
        """Row offsets: the vectors of volume x are rows start[x]:start[x+1]."""
        return np.searchsorted(self.volume, np.arange(self.n_volumes + 1), side="left")

    @cached_property
    def regions(self) -> Regions:
        if self.n_hidden != 2:
            raise InputError("exact regions are implemented for two hidden classes only")
        return compute_regions(self.alpha, self.action, self.volume, self.n_volumes,
                               self.valid_lo, self.valid_hi)

    def values(self, x: int, belief: np.ndarray) -> np.ndarray:
        """α·b of every vector of volume x for each belief (rows of `belief`); −inf where a
        vector is not valid (a rule-compliant policy)."""
        s, e = self.start[x], self.start[x + 1]
        belief = np.atleast_2d(belief)
        v = belief @ self.alpha[s:e].T
        if self.valid_lo is not None and self.valid_hi is not None:
            b = belief[:, -1][:, None]
            v = np.where((self.valid_lo[s:e] <= b) & (b <= self.valid_hi[s:e]), v, -np.inf)
        return v

    def value(self, x: int, belief: np.ndarray) -> np.ndarray:
        return self.values(x, belief).max(axis=1)

    def act(self, x: int, belief: Sequence[float]) -> int:
        """Reference argmax at one belief (the executor on this volume's vectors)."""
        s, e = self.start[x], self.start[x + 1]
        lo = None if self.valid_lo is None else self.valid_lo[s:e].tolist()
        hi = None if self.valid_hi is None else self.valid_hi[s:e].tolist()
        return execute(self.alpha[s:e].tolist(), self.action[s:e].tolist(), list(belief), lo, hi)

    # -- file I/O ------------------------------------------------------------------------------

    def to_bytes(self) -> bytes:
        """The `.npz` file's bytes; np.savez output is byte-identical for identical inputs."""
        arrays = {
            "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
            "alpha": np.ascontiguousarray(self.alpha, dtype=np.float64),
            "action": np.ascontiguousarray(self.action, dtype=np.int64),
            "volume": np.ascontiguousarray(self.volume, dtype=np.int64),
            "action_names": np.array(self.action_names, dtype=str),
            "model_fingerprint": np.array(self.model_fingerprint, dtype=str),
            "mission_toml": np.array(self.mission_toml, dtype=str),
            "solver": np.array(json.dumps(self.solver, sort_keys=True, indent=1), dtype=str),
        }
        if self.valid_lo is not None and self.valid_hi is not None:
            arrays["format_version"] = np.array(FORMAT_VALIDITY, dtype=np.int64)
            arrays["valid_lo"] = np.ascontiguousarray(self.valid_lo, dtype=np.float64)
            arrays["valid_hi"] = np.ascontiguousarray(self.valid_hi, dtype=np.float64)
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # type: ignore[arg-type]  # numpy's stub types the kwargs as allow_pickle
        return buf.getvalue()

    def save(self, path: str | Path) -> None:
        """Write atomically (`to_bytes`)."""
        with atomic_path(path) as tmp:
            tmp.write_bytes(self.to_bytes())

    @classmethod
    def load(cls, path: str | Path) -> "AlphaVectorPolicy":
        """Read and validate (commands use `open_policy`, which also rebuilds the model)."""
        from lifedet.fileio import read_input_bytes

        return cls.from_bytes(read_input_bytes(str(path), "policy file"), str(path))

    @classmethod
    def from_bytes(cls, raw: bytes, p: str) -> "AlphaVectorPolicy":
        """The one reader of policy files: parse and validate `raw` (the bytes of file `p`);
        every defect is an InputError naming the file and the array."""
        from lifedet.fileio import npz_arrays

        # the zip directory's sizes and every .npy header are checked before anything is
        # decompressed or allocated (an InputError naming the file)
        arrays = npz_arrays(raw, p, "policy file")
        missing = [k for k in REQUIRED if k not in arrays]
        if missing:
            raise InputError(f"{p}: not a lifedet policy: missing array(s) {', '.join(missing)}")
        data = {k: arrays[k] for k in REQUIRED}
        fv = data["format_version"]
        if fv.shape != () or fv.dtype.kind not in "iu" or int(fv) not in (FORMAT_VERSION, FORMAT_VALIDITY):
            raise InputError(f"{p}: array 'format_version': expected integer {FORMAT_VERSION} or "
                             f"{FORMAT_VALIDITY}, got {fv!r}")
        has_validity = int(fv) == FORMAT_VALIDITY
        for k in ("valid_lo", "valid_hi"):
            if has_validity != (k in arrays):
                raise InputError(f"{p}: array '{k}': " + ("missing (format 2 has validity intervals)"
                                                          if has_validity else "present in a format-1 file"))
        for k in ("model_fingerprint", "mission_toml", "solver"):
            if data[k].shape != () or data[k].dtype.kind != "U":
                raise InputError(f"{p}: array '{k}': expected a unicode string, got dtype "
                                 f"{data[k].dtype} shape {data[k].shape}")
        if data["action_names"].ndim != 1 or data["action_names"].dtype.kind != "U":
            raise InputError(f"{p}: array 'action_names': expected a 1-d unicode array")
        try:
            solver = json.loads(str(data["solver"]))
        except json.JSONDecodeError as e:
            raise InputError(f"{p}: array 'solver': expected JSON text ({e})") from None
        if not isinstance(solver, dict):
            raise InputError(f"{p}: array 'solver': expected a JSON object")
        names_t = tuple(str(s) for s in data["action_names"])
        _validate_arrays(p, data["alpha"], data["action"], data["volume"], len(names_t))
        lo = arrays.get("valid_lo") if has_validity else None
        hi = arrays.get("valid_hi") if has_validity else None
        if has_validity:
            _validate_validity(p, lo, hi, data["volume"])
        return cls(alpha=data["alpha"], action=data["action"], volume=data["volume"],
                   action_names=names_t, model_fingerprint=str(data["model_fingerprint"]),
                   mission_toml=str(data["mission_toml"]), solver=solver, valid_lo=lo, valid_hi=hi)

    def check_model(self, model, source: str = "<policy>") -> None:
        """Refuse a policy whose shape does not fit `model` (volumes, classes, actions)."""
        if self.n_volumes != model.n_volumes:
            raise InputError(f"{source}: policy covers volume levels 0..{self.n_volumes - 1}, the "
                             f"model has 0..{model.n_volumes - 1}")
        if self.n_hidden != model.n_hidden:
            raise InputError(f"{source}: alpha has {self.n_hidden} columns, the model has "
                             f"{model.n_hidden} hidden classes")
        if len(self.action_names) != model.n_actions:
            raise InputError(f"{source}: policy has {len(self.action_names)} actions, the model "
                             f"{model.n_actions}")


def _validate_arrays(p: str, alpha: np.ndarray, action: np.ndarray, volume: np.ndarray, n_actions: int) -> None:
    if alpha.dtype != np.float64 or alpha.ndim != 2 or alpha.shape[0] == 0 or alpha.shape[1] < 2:
        raise InputError(f"{p}: array 'alpha': expected float64 of shape (n >= 1, n_hidden >= 2), "
                         f"got {alpha.dtype} {alpha.shape}")
    if not np.all(np.isfinite(alpha)):
        raise InputError(f"{p}: array 'alpha': contains NaN or inf (row {int(np.argwhere(~np.isfinite(alpha))[0][0])})")
    n = alpha.shape[0]
    for k, arr in (("action", action), ("volume", volume)):
        if arr.dtype != np.int64 or arr.shape != (n,):
            raise InputError(f"{p}: array '{k}': expected int64 of shape ({n},), got {arr.dtype} {arr.shape}")
    if np.any(action < 0) or np.any(action >= n_actions):
        raise InputError(f"{p}: array 'action': indices must lie in 0..{n_actions - 1}")
    if np.any(np.diff(volume) < 0):
        raise InputError(f"{p}: array 'volume': rows must be sorted by volume")
    if volume[0] != 0 or np.any(np.diff(volume) > 1):
        missing = sorted(set(range(int(volume[-1]) + 1)) - set(volume.tolist()))
        first = [0] if volume[0] != 0 else missing
        raise InputError(f"{p}: array 'volume': every level 0..{int(volume[-1])} needs at least "
                         f"one vector; missing {first[:5]}")


def _validate_validity(p: str, lo, hi, volume: np.ndarray) -> None:
    """Validity intervals: both arrays, float64 (n,), 0 ≤ lo ≤ hi ≤ 1, and at every volume the
    intervals cover [0, 1] (a rule-compliant policy acts at every belief)."""
    n = len(volume)
    for k, arr in (("valid_lo", lo), ("valid_hi", hi)):
        if arr is None or arr.dtype != np.float64 or arr.shape != (n,):
            raise InputError(f"{p}: array '{k}': expected float64 of shape ({n},) (with the other "
                             f"validity array), got {None if arr is None else (arr.dtype, arr.shape)}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo < 0) or np.any(hi > 1) or np.any(lo > hi):
        raise InputError(f"{p}: arrays 'valid_lo'/'valid_hi': expected 0 <= valid_lo <= valid_hi <= 1 for every row")
    start = np.searchsorted(volume, np.arange(int(volume[-1]) + 2), side="left")
    for x in range(len(start) - 1):
        s, e = start[x], start[x + 1]
        order = np.argsort(lo[s:e], kind="stable")
        reach = 0.0
        for a, b in zip(lo[s:e][order], hi[s:e][order]):
            if a > reach:
                break
            reach = max(reach, b)
        if reach < 1.0:
            raise InputError(f"{p}: arrays 'valid_lo'/'valid_hi': at volume {x} no vector is valid just "
                             f"above b = {reach!r} (every belief needs a valid vector)")


def assemble(alpha: np.ndarray, action: np.ndarray, volume: np.ndarray, *, model,
             mission_toml: str, solver: dict, valid_lo: np.ndarray | None = None,
             valid_hi: np.ndarray | None = None) -> AlphaVectorPolicy:
    """A policy from arrays, rows put in the canonical order (by volume, stable)."""
    alpha = np.asarray(alpha, dtype=np.float64)
    action = np.asarray(action, dtype=np.int64)
    volume = np.asarray(volume, dtype=np.int64)
    order = np.argsort(volume, kind="stable")
    lo = None if valid_lo is None else np.asarray(valid_lo, dtype=np.float64)[order]
    hi = None if valid_hi is None else np.asarray(valid_hi, dtype=np.float64)[order]
    return AlphaVectorPolicy(alpha=alpha[order], action=action[order], volume=volume[order],
                             action_names=tuple(model.action_names),
                             model_fingerprint=model.fingerprint, mission_toml=mission_toml,
                             solver=solver, valid_lo=lo, valid_hi=hi)


def rebuild_model(policy: AlphaVectorPolicy, source: str = "<policy>", mission_path: str | None = None,
                  allow_mismatch: bool = False):
    """(mission, model) the policy was solved for: from its embedded effective mission, or from
    `mission_path`. A fingerprint mismatch is a `FingerprintMismatch` unless `allow_mismatch`."""
    from lifedet import mission as M
    from lifedet.model import build_model

    if mission_path is None:
        mission = M.loads(policy.mission_toml, source=f"{source}:mission_toml")
    else:
        mission = M.load(mission_path)
    model = build_model(mission)
    policy.check_model(model, source)
    if model.fingerprint != policy.model_fingerprint and not allow_mismatch:
        raise FingerprintMismatch(f"{source}: model fingerprint mismatch: the policy was solved "
                                  f"for {policy.model_fingerprint[:16]}…, the mission gives "
                                  f"{model.fingerprint[:16]}…")
    return mission, model


# ---------------------------------------------------------------------------------------------
# a policy opened once


@dataclass(frozen=True)
class PolicyCase:
    """A policy file opened once, with what every command derives from it: the policy, the
    mission and model it is checked against, the name it came by and the sha256 of its bytes.
    Commands take one of these (`open_policy`, or `in_memory` for a policy just solved), so no
    command reads a policy file twice or rebuilds its model twice."""

    policy: AlphaVectorPolicy
    mission: Any = field(repr=False)  # lifedet.mission.Mission
    model: Any = field(repr=False)  # lifedet.model.Model
    source: str = "<policy>"  # the path given, or a label for a policy in memory
    sha256: str = ""
    mission_path: str | None = None  # the --mission it is checked against (None: the embedded one)
    open_s: float = 0.0  # time to read the file and rebuild the model (the verdict JSON's model_s)
    data: bytes = field(default=b"", repr=False)  # the file's bytes (the self-check corrupts a copy)

    @property
    def lam(self) -> float | None:
        """λ of the mission the policy is checked against (the one copy: the mission's)."""
        return self.mission.reward.lam if getattr(self.mission, "reward", None) is not None else None

    @property
    def mission_source(self) -> str:
        return self.mission_path or "embedded in the policy"

    @property
    def fingerprint_match(self) -> bool:
        return self.model.fingerprint == self.policy.model_fingerprint

    @property
    def name(self) -> str:
        return Path(self.source).name


def open_policy(path: str | Path, mission_path: str | None = None, allow_mismatch: bool = False) -> PolicyCase:
    """Read a policy file once (the guarded reader: a regular file of bounded size, no pickles),
    validate it and rebuild the model it was solved for (`rebuild_model`)."""
    import time

    from lifedet.fileio import read_input_bytes

    t0 = time.perf_counter()
    p = str(path)
    data = read_input_bytes(p, "policy file")
    policy = AlphaVectorPolicy.from_bytes(data, p)
    mission, model = rebuild_model(policy, p, mission_path, allow_mismatch)
    return PolicyCase(policy=policy, mission=mission, model=model, source=p,
                      sha256=hashlib.sha256(data).hexdigest(),
                      mission_path=mission_path, open_s=time.perf_counter() - t0, data=data)


def in_memory(policy: AlphaVectorPolicy, mission, model, source: str) -> PolicyCase:
    """The case of a policy held in memory (`lifedet demo` solves and verifies without reading
    its file back): the digest is that of the bytes `save` writes."""
    data = policy.to_bytes()
    return PolicyCase(policy=policy, mission=mission, model=model, source=source,
                      sha256=hashlib.sha256(data).hexdigest(), data=data)
