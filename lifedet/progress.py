"""Progress output on stderr: the anytime solver table and a plain progress bar.

Both write only to stderr so that `--json` output on stdout stays machine-readable, and both
can be silenced (`quiet=True`).
"""
from __future__ import annotations

import sys
import time
from typing import TextIO


class SolveTable:
    """APPL-style anytime table: time, trials (or sweeps), backups, bounds, gap, alphas."""

    @staticmethod
    def header(iters: str) -> str:
        return (f"{'time(s)':>8} {iters:>8} {'backups':>9} {'lower':>13} {'upper':>13} "
                f"{'root gap':>10} {'alphas':>7}")

    def __init__(self, stream: TextIO | None = None, quiet: bool = False):
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.started = False

    def __call__(self, r: dict) -> None:
        if self.quiet:
            return
        label = "trials" if "trials" in r else "sweeps"
        if not self.started:
            head = self.header(label)
            print(head, file=self.stream)
            print("-" * len(head), file=self.stream)
            self.started = True
        it = r.get(label, 0)
        print(f"{r['time']:8.2f} {it:8d} {r.get('backups', 0):9d} {r['lower']:13.8f} "
              f"{r['upper']:13.8f} {r['gap']:10.3e} {r.get('alphas', 0):7d}", file=self.stream,
              flush=True)


class ProgressBar:
    """A one-line bar (redrawn on a terminal, a line per 10 % otherwise, so CI logs stay short)."""

    def __init__(self, total: int, label: str, stream: TextIO | None = None, quiet: bool = False):
        self.total, self.label = max(total, 1), label
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.done = 0
        self.t0 = time.perf_counter()
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last_decile = -1

    def update(self, n: int = 1, note: str = "") -> None:
        """`n` more done; `note` (e.g. "3 failing") is shown after the counts."""
        self.done += n
        if self.quiet:
            return
        frac = self.done / self.total
        el = time.perf_counter() - self.t0
        eta = el / frac - el if frac > 0 else 0.0
        extra = f", {note}\x1b[K" if note and self.tty else f", {eta:.0f}s left, {note}" if note else ""
        if self.tty:
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r{self.label} [{bar:<30}] {self.done}/{self.total} "
                              f"{el:5.0f}s elapsed, {eta:5.0f}s left{extra}")
            if self.done >= self.total:
                self.stream.write("\n")
            self.stream.flush()
        else:
            dec = int(10 * frac)
            if dec != self._last_decile or self.done >= self.total:
                self._last_decile = dec
                print(f"{self.label}: {self.done}/{self.total} ({100 * frac:.0f} %, "
                      f"{el:.0f}s{extra})", file=self.stream, flush=True)


def property_progress(n: int, label: str = "verify", stream: TextIO | None = None):
    """`verify_policy`'s progress callback: a bar over the `n` properties, drawn only on a
    terminal (a verdict table follows anyway; logs and captured output stay as they were)."""
    stream = stream or sys.stderr
    bar = ProgressBar(n, label, stream=stream, quiet=not (hasattr(stream, "isatty") and stream.isatty()))

    def on_done(prop, verdict, seconds: float) -> None:
        bar.update(1, note=f"{prop.id} {verdict.status.name}")

    return on_done

