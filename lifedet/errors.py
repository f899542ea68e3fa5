"""Error types shared by every stage.

The CLI maps `InputError` (and subclasses) to exit code 2 with the message alone, never a
traceback: the message must name the file, the field and the expected form.
"""
from __future__ import annotations


class InputError(Exception):
    """Unusable input: a bad file, a bad option value, a model mismatch."""


class MissionError(InputError):
    """A mission file that cannot be used; carries file, key path and (if known) line."""

    def __init__(self, file: str, key: str, expected: str, line: int | None = None):
        self.file, self.key, self.expected, self.line = file, key, expected, line
        where = f"{file}:{line}" if line else file
        super().__init__(f"{where}: key '{key}': {expected}")
