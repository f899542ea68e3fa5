"""Ctrl-C as a request to stop between iterations, so a solver never stops mid-update.

Inside `stop_on_sigint()` the first SIGINT sets `flag.requested`; solvers check it between
trials or volume updates and return their (always valid) bounds. A second Ctrl-C interrupts
immediately, as usual. Outside the main thread (e.g. in a worker pool) this is a no-op.
"""
from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator


class StopFlag:
    requested = False


@contextlib.contextmanager
def stop_on_sigint() -> Iterator[StopFlag]:
    flag = StopFlag()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum, frame):
        if flag.requested:
            raise KeyboardInterrupt
        flag.requested = True

    old = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, old)
