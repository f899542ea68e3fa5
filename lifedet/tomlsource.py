"""TOML text helpers: locate a key's line, and rewrite one value in place.

`tomllib` gives line numbers only for syntax errors, but a user fixing a semantic error (a CPD
column that does not sum to 1) wants the line too; `line_of` finds it by a light scan of the
text. `set_value` writes CLI overrides (`--lambda`) into the text itself, so that the effective
mission embedded in a policy keeps the author's comments and still parses to the same data.
"""
from __future__ import annotations

import re
import tomllib
from typing import Any, Sequence

PathT = Sequence[str | int]

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEYLINE = re.compile(r"^\s*([A-Za-z0-9_\-\.\" ]+?)\s*=")


def dotted(path: PathT) -> str:
    """`("nodes", "o5", "cpd", 1)` -> `nodes.o5.cpd[1]`."""
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + p
    return out or "<top level>"


def _split_key(key: str) -> tuple[str, ...]:
    return tuple(k.strip().strip('"') for k in key.split("."))


def _scan(text: str):
    """Yield (line number, full key path, is_header) for every header and key line."""
    section: tuple[str | int, ...] = ()
    counters: dict[tuple, int] = {}
    in_multiline = False
    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if in_multiline:
            if line.count('"""') % 2 == 1 or line.count("'''") % 2 == 1:
                in_multiline = False
            continue
        if not line or line.startswith("#"):
            continue
        m = _HEADER.match(line)
        if m and not _KEYLINE.match(line):
            keys = _split_key(m.group(2))
            if m.group(1) == "[[":
                n = counters.get(keys, -1) + 1
                counters[keys] = n
                section = keys + (n,)
            else:
                # a sub-table of the latest element of an array of tables, e.g. [instruments.x]
                section = _resolve_array_prefix(keys, counters)
            yield no, section, True
            continue
        m = _KEYLINE.match(raw)
        if m:
            yield no, section + _split_key(m.group(1)), False
            rest = raw[m.end():]
            if rest.count('"""') % 2 == 1 or rest.count("'''") % 2 == 1:
                in_multiline = True


def _resolve_array_prefix(keys: tuple[str, ...], counters: dict) -> tuple:
    for cut in range(len(keys), 0, -1):
        if keys[:cut] in counters:
            return keys[:cut] + (counters[keys[:cut]],) + keys[cut:]
    return keys


def line_of(text: str, path: PathT) -> int | None:
    """Line of the deepest header or key line on `path`; None when nothing matches."""
    target = tuple(path)
    best, best_len = None, 0
    for no, full, _ in _scan(text):
        n = len(full)
        if n <= len(target) and target[:n] == full and n > best_len:
            best, best_len = no, n
    return best


def format_value(value: Any) -> str:
    """A TOML literal for a float, int, bool or string (floats keep full precision)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        r = repr(value)
        return r if any(c in r for c in ".eE") or r in ("inf", "-inf", "nan") else r + ".0"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise TypeError(f"cannot write {type(value).__name__} as a TOML value")


def set_value(text: str, section: tuple[str, ...], key: str, value: Any) -> str:
    """Return `text` with `section.key = value`; replaces the value in place, keeping comments.

    The key is added under the section header if absent, and the section is appended if absent.
    The result is re-parsed to confirm the override took effect.
    """
    lines = text.splitlines()
    literal = format_value(value)
    target = tuple(section) + (key,)
    header_line = None
    for no, full, is_header in _scan(text):
        if is_header and full == tuple(section):
            header_line = no
        if not is_header and full == target:
            raw = lines[no - 1]
            m = re.match(r"^(\s*[^=]+=\s*)([^#]*?)(\s*#.*)?$", raw)
            if m is None:
                raise ValueError(f"cannot rewrite line {no}: {raw!r}")
            lines[no - 1] = m.group(1) + literal + (m.group(3) or "")
            break
    else:
        if header_line is None:
            lines += ["", "[" + ".".join(section) + "]", f"{key} = {literal}"]
        else:
            lines.insert(header_line, f"{key} = {literal}")
    out = "\n".join(lines) + "\n"
    data = tomllib.loads(out)
    for k in target:
        data = data[k]
    if data != value:
        raise ValueError(f"override of {'.'.join(target)} did not take effect")
    return out
