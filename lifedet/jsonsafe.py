"""Strict JSON with unbounded values written explicitly.

Every JSON lifedet writes (verdicts, reports, study rows and summaries, `--json` output) must
parse in every reader, so no `NaN`/`Infinity` tokens (Python's json module writes them by
default; JavaScript, jq and most schema validators refuse them). An unbounded value — the
expected steps of a policy that never declares, an upper bound that is infinite — is a
finding, not an error, so it must survive every output: it is written as the **string**
`"inf"` (or `"-inf"`). A NaN is never a result; meeting one is an internal error.

Readers turn the strings back with `number()`. Layer 0: imports nothing of lifedet.
"""
from __future__ import annotations

import json
import math
from typing import Any

INF, NEG_INF = "inf", "-inf"


def encode(obj: Any) -> Any:
    """`obj` with every non-finite float replaced by "inf"/"-inf" (recursively through dicts,
    lists and tuples; numpy scalars and arrays included). A NaN raises ValueError."""
    if isinstance(obj, float) or type(obj).__name__ in ("float64", "float32", "float16"):
        v = float(obj)
        if math.isnan(v):
            raise ValueError("a NaN reached a JSON output (an internal error, never a result)")
        if math.isinf(v):
            return INF if v > 0 else NEG_INF
        return v
    if isinstance(obj, dict):
        return {k: encode(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [encode(v) for v in obj]
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # numpy arrays and scalars
        return encode(obj.tolist())
    return obj


def dumps(obj: Any, **kwargs: Any) -> str:
    """`json.dumps` of `encode(obj)`, strict (allow_nan=False)."""
    return json.dumps(encode(obj), allow_nan=False, **kwargs)


def number(v: Any) -> float | None:
    """A number read back from lifedet JSON: "inf"/"-inf" as infinities, None stays None."""
    if v is None:
        return None
    if v == INF:
        return math.inf
    if v == NEG_INF:
        return -math.inf
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"expected a number or \"inf\", got {v!r}")
    return float(v)


def is_unbounded(v: Any) -> bool:
    """Whether a (decoded or encoded) value stands for an infinity."""
    return v in (INF, NEG_INF) or (isinstance(v, float) and math.isinf(v))
