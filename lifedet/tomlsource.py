"""TOML text helpers: locate a key's line, rewrite one value in place, typed access.

`tomllib` gives line numbers only for syntax errors, but a user fixing a semantic error (a CPD
column that does not sum to 1) wants the line too; `line_of` finds it by a light scan of the
text. `set_value` writes overrides (`--lambda`) into the text itself with tomlkit, so that the
effective mission embedded in a policy keeps the author's comments and still parses to the same
data. `Reader` is the typed access every loader uses: each failure names file, key and line.
"""
from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Sequence
from typing import Any, NoReturn, TypeVar

from lifedet.errors import MissionError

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


class LineIndex:
    """Where each header and key line of a text is: built by one scan, so that looking up the
    line of every entry of a large file is linear in its size (calling `line_of` once per
    entry re-scans the text each time: quadratic, minutes for a few thousand entries)."""

    def __init__(self, text: str):
        self._first: dict[tuple, int] = {}
        for no, full, _ in _scan(text):
            self._first.setdefault(tuple(full), no)

    def line(self, path: PathT) -> int | None:
        """Line of the deepest header or key line on `path` (its first occurrence); None when
        nothing matches."""
        target = tuple(path)
        for n in range(len(target), 0, -1):
            no = self._first.get(target[:n])
            if no is not None:
                return no
        return None


def line_of(text: str, path: PathT) -> int | None:
    """Line of the deepest header or key line on `path`; None when nothing matches. For
    many look-ups in one text build a `LineIndex` once."""
    return LineIndex(text).line(path)


def set_value(text: str, section: tuple[str, ...], key: str, value: Any) -> str:
    """Return `text` with `section.key = value`, edited by tomlkit so that every comment and the
    author's layout survive (the effective mission embedded in a policy stays readable).

    The section is created if absent. The result is re-parsed with `tomllib` (the reader every
    other part uses) to confirm the override took effect."""
    import tomlkit

    doc = tomlkit.parse(text)
    table: Any = doc
    for name in section:
        if name not in table:
            table[name] = tomlkit.table()
        table = table[name]
    table[key] = value
    out = tomlkit.dumps(doc)
    data: Any = tomllib.loads(out)
    for k in tuple(section) + (key,):
        data = data[k]
    if data != value:
        raise ValueError(f"override of {'.'.join(tuple(section) + (key,))} did not take effect")
    return out


def set_table(text: str, name: str, table: dict[str, Any], comment: str = "") -> str:
    """Return `text` with the top-level table `name` replaced by `table` (created if absent),
    every other comment and the layout kept (tomlkit); re-parsed to confirm."""
    import tomlkit

    doc = tomlkit.parse(text)
    if name in doc:
        del doc[name]
    t = tomlkit.table()
    if comment:
        t.comment(comment)
    for k, v in table.items():
        if isinstance(v, dict):
            sub = tomlkit.table()
            for kk, vv in v.items():
                sub[kk] = vv
            t[k] = sub
        else:
            t[k] = v
    doc[name] = t
    out = tomlkit.dumps(doc)
    if tomllib.loads(out).get(name, {}) != table:
        raise ValueError(f"the [{name}] table did not take effect")
    return out


# ---------------------------------------------------------------------------------------------
# typed access with errors that name the file, the key and its line


T = TypeVar("T")


class Reader:
    """Typed access to parsed TOML that raises `MissionError` with file, key and line."""

    def __init__(self, source: str, text: str):
        self.source, self.text = source, text

    def fail(self, path: PathT, expected: str) -> NoReturn:
        raise MissionError(self.source, dotted(path), expected, line_of(self.text, path))

    def keys(self, table: Any, path: PathT, required: set[str],
             optional: set[str] | frozenset[str] = frozenset()) -> None:
        if not isinstance(table, dict):
            self.fail(path, f"expected a table, got {tname(table)}")
        for k in required:
            if k not in table:
                where = f"in [{dotted(path)}]" if path else "at the top level"
                self.fail(tuple(path) + (k,), f"missing required key (expected {where})")
        for k in table:
            if k not in required and k not in optional:
                allowed = ", ".join(sorted(set(required) | set(optional)))
                self.fail(tuple(path) + (k,), f"unknown key (allowed here: {allowed})")

    def get(self, table: dict, path: PathT, key: str, kind: str, default: Any = ...) -> Any:
        p = tuple(path) + (key,)
        if key not in table:
            if default is ...:
                self.fail(p, f"missing required key, expected {kind}")
            return default
        return self.check(table[key], p, kind)

    def check(self, v: Any, p: PathT, kind: str) -> Any:
        ok = {
            "str": lambda v: isinstance(v, str),
            "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
            "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
            "table": lambda v: isinstance(v, dict),
            "list": lambda v: isinstance(v, list),
            "list[str]": lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
            "list[number]": lambda v: isinstance(v, list) and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v),
            "list[table]": lambda v: isinstance(v, list) and all(isinstance(x, dict) for x in v),
        }[kind]
        if not ok(v):
            self.fail(p, f"expected {_article(kind)}, got {tname(v)} {short(v)}")
        if kind == "number" and not math.isfinite(v):
            self.fail(p, f"expected a finite number, got {v}")
        if kind == "list[number]" and not all(math.isfinite(x) for x in v):
            self.fail(p, "expected finite numbers, got inf or nan")
        return float(v) if kind == "number" else v

    def choice(self, table: dict, path: PathT, key: str, options: tuple[T, ...], default: str) -> T:
        """One of `options` (strings, or the members of a `StrEnum`: the member is returned)."""
        v = self.get(table, path, key, "str", default)
        if v not in options:
            self.fail(tuple(path) + (key,), f"expected one of {', '.join(map(str, options))}, got '{v}'")
        return options[options.index(v)]


def _article(kind: str) -> str:
    return {"str": "a string", "int": "an integer", "number": "a number", "table": "a table",
            "list": "an array", "list[str]": "an array of strings",
            "list[number]": "an array of numbers", "list[table]": "an array of tables"}[kind]


def tname(v: Any) -> str:
    """A value's TOML type in words, for error messages."""
    if isinstance(v, bool):
        return "a boolean"
    return {int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(v), type(v).__name__)


def short(v: Any) -> str:
    s = repr(v)
    return f"({s[:40]}...)" if len(s) > 43 else f"({s})"
