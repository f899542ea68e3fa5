"""Error types shared by every stage, and the exit codes the CLI maps them to.

The CLI maps `InputError` (and subclasses) to exit code 2 with the message alone, never a
traceback: the message must name the file, the field and the expected form. Any other
exception is a bug and exits 3, so that a crash can never look like a verdict (1).
"""
from __future__ import annotations

from enum import IntEnum


class ExitCode(IntEnum):
    """Exit codes of every `lifedet` command (CI gates on them)."""

    OK = 0  # success; for `verify`: nothing critical or major violated
    VIOLATION = 1  # a blocking property violation (or an INCONCLUSIVE verdict under --strict)
    INPUT = 2  # unusable input: a bad file, option or spec, a model mismatch
    INTERNAL = 3  # an internal error (a bug), or the report's tool self-check failed
    INTERRUPTED = 130  # Ctrl-C


class InputError(Exception):
    """Unusable input: a bad file, a bad option value, a model mismatch."""


class MissionError(InputError):
    """A mission file that cannot be used; carries file, key path and (if known) line."""

    def __init__(self, file: str, key: str, expected: str, line: int | None = None):
        self.file, self.key, self.expected, self.line = file, key, expected, line
        where = f"{file}:{line}" if line else file
        super().__init__(f"{where}: key '{key}': {expected}")


class FingerprintMismatch(InputError):
    """A policy used with a model other than the one it was solved for."""
