"""One row per draw: its data, its line in rows.jsonl (with a digest), its line in rows.csv.

**Row digests.** Every line a study writes carries `"digest"`: the sha256 of the row's content
(canonical JSON) and of the study's identity (`study_key`). A row that does not match — edited
by hand, cut short, or copied from another study — is never used: the folder drops it with a
`StudyRowWarning` and `--resume` computes that draw again. The digest is over the *content*
(keys sorted, numbers as parsed), so re-indenting or reordering a line changes nothing, while
any changed value does. It detects edits and mix-ups, not forgery: anyone who can write the
folder can also recompute a sha256, so a study folder is as trustworthy as whoever can write it.

Unbounded values (a proved upper bound of `inf` expected steps, from a policy that never
declares) are written as the string "inf" (`lifedet.jsonsafe`), in rows.jsonl and rows.csv.
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

from lifedet import jsonsafe
from lifedet.metrics import Metrics

NOMINAL = -1  # the draw index of the nominal model
ROW_DIGEST = "lifedet-study-row/1"  # what a row digest is a digest of (bump if that changes)


class StudyRowWarning(UserWarning):
    """Rows of a study folder that are not used (failed digest, not a whole line)."""


class RowError(ValueError):
    """Why one line is not a usable row (the warning's text)."""


class VerdictRecord(Protocol):
    """One property's verdict on one draw (`verify.study.PropertyVerdict` is one)."""

    @property
    def id(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def scope(self) -> str: ...
    @property
    def severity(self) -> str: ...
    @property
    def status(self) -> str: ...
    @property
    def lower(self) -> float | None: ...
    @property
    def upper(self) -> float | None: ...


@dataclass(frozen=True)
class PropertyResult:
    id: str
    kind: str
    scope: str
    severity: str
    status: str  # PROVED | VIOLATED | INCONCLUSIVE
    lower: float | None  # may be inf (written "inf")
    upper: float | None

    @classmethod
    def of(cls, v: VerdictRecord) -> PropertyResult:
        return cls(id=v.id, kind=v.kind, scope=v.scope, severity=v.severity, status=v.status,
                   lower=v.lower, upper=v.upper)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PropertyResult:
        text = {k: d[k] for k in ("id", "kind", "scope", "severity", "status")}
        if not all(isinstance(v, str) for v in text.values()):
            raise TypeError("a property's id, kind, scope, severity and status are strings")
        return cls(**text, lower=jsonsafe.number(d["lower"]), upper=jsonsafe.number(d["upper"]))


@dataclass(frozen=True)
class DrawRow:
    """The results of one draw (`draw = -1`: the nominal model)."""

    draw: int
    model_fingerprint: str  # the model the verifier checked (draw's likelihoods, planning prior)
    prior_biotic: float  # the draw's P(biotic): how often a new sample is biotic in the rollouts
    divergence: float  # max over instruments and classes of KL(draw ‖ planning), nats
    properties: tuple[PropertyResult, ...]
    fixed: Metrics  # the fixed policy's rollouts
    resolved: Metrics | None = None  # the policy re-solved on the draw, same truth and seed

    @property
    def violated(self) -> tuple[str, ...]:
        return tuple(p.id for p in self.properties if p.status == "VIOLATED")

    @property
    def pooled_error(self) -> float:
        """FNR + FPR of the fixed policy (NaN when either is undefined)."""
        return self.fixed.fnr.value + self.fixed.fpr.value

    def to_dict(self) -> dict[str, Any]:
        return {"draw": self.draw, "model_fingerprint": self.model_fingerprint,
                "prior_biotic": self.prior_biotic, "divergence": self.divergence,
                "properties": [asdict(p) for p in self.properties], "fixed": self.fixed.to_dict(),
                "resolved": None if self.resolved is None else self.resolved.to_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DrawRow:
        draw, fp = d["draw"], d["model_fingerprint"]
        if isinstance(draw, bool) or not isinstance(draw, int) or not isinstance(fp, str):
            raise TypeError("draw is an integer and model_fingerprint a string")
        prior, div = jsonsafe.number(d["prior_biotic"]), jsonsafe.number(d["divergence"])
        if prior is None or div is None:
            raise TypeError("prior_biotic and divergence are numbers")
        return cls(draw=draw, model_fingerprint=fp, prior_biotic=prior, divergence=div,
                   properties=tuple(PropertyResult.from_dict(p) for p in d["properties"]),
                   fixed=Metrics.from_dict(d["fixed"]),
                   resolved=None if d["resolved"] is None else Metrics.from_dict(d["resolved"]))


# ---------------------------------------------------------------------------------------------
# rows.jsonl lines


def _canonical(obj: Any) -> str:
    return jsonsafe.dumps(obj, sort_keys=True, separators=(",", ":"))


def study_key(identity: dict[str, Any]) -> str:
    """sha256 of a study's identity: the part of every row digest that ties a row to its study."""
    return hashlib.sha256(_canonical(identity).encode()).hexdigest()


def _digest(content: dict[str, Any], key: str) -> str:
    return hashlib.sha256(f"{ROW_DIGEST}\n{key}\n{_canonical(content)}".encode()).hexdigest()


def line(row: DrawRow, key: str) -> str:
    """The row as one JSON line with its digest (floats round-trip exactly, infinities "inf")."""
    content = jsonsafe.encode(row.to_dict())
    return jsonsafe.dumps({**content, "digest": _digest(content, key)}, sort_keys=True) + "\n"


def parse(text: str, key: str) -> DrawRow:
    """The row of one line of study `key`; a `RowError` saying why not."""
    try:
        data = json.loads(text)
    except ValueError:
        raise RowError("not a whole JSON line (cut short by a crash?)") from None
    if not isinstance(data, dict):
        raise RowError("not a JSON object")
    digest = data.pop("digest", None)
    draw = data.get("draw")
    which = f"draw {draw}" if isinstance(draw, int) and not isinstance(draw, bool) else "a row"
    if digest is None:
        raise RowError(f"{which} has no digest (written before rows carried one, or edited)")
    try:
        ok = digest == _digest(data, key)
    except ValueError:  # a NaN or an unencodable value: not written by a study
        ok = False
    if not ok:
        raise RowError(f"{which} fails its digest (edited by hand, or a row of another study)")
    try:
        return DrawRow.from_dict(data)
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise RowError(f"{which} is not a study row ({e})") from None


# ---------------------------------------------------------------------------------------------
# rows.csv


def csv_fields(ids: Sequence[str], resolve: bool) -> tuple[str, ...]:
    base = ("draw", "prior_biotic", "divergence", "fnr", "fnr_lo", "fnr_hi", "fpr", "fpr_lo",
            "fpr_hi", "pooled_error", "declarations", "declarations_per_episode",
            "volume_per_declaration", "mean_reward", "zero_likelihood", "impossible_under_truth",
            "violated")
    extra = ("resolved_fnr", "resolved_fpr", "resolved_declarations_per_episode",
             "resolved_mean_reward", "price_of_robustness") if resolve else ()
    return base + extra + tuple(ids) + ("model_fingerprint",)


def _num(v: float | None) -> object:
    """A CSV cell: empty when undefined, "inf"/"-inf" when unbounded (as in the JSON)."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return jsonsafe.encode(v) if isinstance(v, float) else v


def csv_row(r: DrawRow, resolve: bool) -> dict[str, object]:
    m = r.fixed
    out: dict[str, object] = {
        "draw": r.draw, "prior_biotic": _num(r.prior_biotic), "divergence": _num(r.divergence),
        "fnr": _num(m.fnr.value), "fnr_lo": m.fnr.lo, "fnr_hi": m.fnr.hi,
        "fpr": _num(m.fpr.value), "fpr_lo": m.fpr.lo, "fpr_hi": m.fpr.hi,
        "pooled_error": _num(r.pooled_error), "declarations": m.declarations,
        "declarations_per_episode": m.declarations_per_episode,
        "volume_per_declaration": _num(m.volume_per_declaration), "mean_reward": m.mean_reward,
        "zero_likelihood": m.zero_likelihood, "impossible_under_truth": m.impossible_under_truth,
        "violated": " ".join(r.violated), "model_fingerprint": r.model_fingerprint,
        **{p.id: p.status for p in r.properties}}
    if resolve and r.resolved is not None:
        s = r.resolved
        out.update(resolved_fnr=_num(s.fnr.value), resolved_fpr=_num(s.fpr.value),
                   resolved_declarations_per_episode=s.declarations_per_episode,
                   resolved_mean_reward=s.mean_reward,
                   price_of_robustness=s.mean_reward - m.mean_reward)
    return out


def csv_text(rows: Iterable[DrawRow], ids: Sequence[str], resolve: bool, header: bool = True) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=csv_fields(ids, resolve), lineterminator="\n")
    if header:
        w.writeheader()
    for r in rows:
        w.writerow(csv_row(r, resolve))
    return buf.getvalue()
