"""Progress output on stderr (`lifedet.progress`): the verify bar is drawn on a terminal only,
advances once per decided property and names it; logs and captured output get nothing."""
from __future__ import annotations

import io
from types import SimpleNamespace

from lifedet.progress import ProgressBar, property_progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _verdict(name: str):
    return SimpleNamespace(status=SimpleNamespace(name=name))


def test_the_verify_bar_is_drawn_on_a_terminal_once_per_property():
    out = _Terminal()
    done = property_progress(3, stream=out)
    for i, status in enumerate(("PROVED", "VIOLATED", "INCONCLUSIVE")):
        done(SimpleNamespace(id=f"p{i}"), _verdict(status), 0.1)
    text = out.getvalue()
    assert text.count("\r") == 3 and text.endswith("\n")
    assert "1/3" in text and "3/3" in text and "p1 VIOLATED" in text
    assert "[##############################] 3/3" in text


def test_the_verify_bar_writes_nothing_when_stderr_is_not_a_terminal():
    out = io.StringIO()
    done = property_progress(2, stream=out)
    done(SimpleNamespace(id="p"), _verdict("PROVED"), 0.1)
    done(SimpleNamespace(id="q"), _verdict("PROVED"), 0.1)
    assert out.getvalue() == ""


def test_a_plain_bar_in_a_log_prints_a_line_per_tenth():
    out = io.StringIO()
    bar = ProgressBar(100, "study", stream=out)
    for _ in range(100):
        bar.update()
    lines = out.getvalue().splitlines()
    assert len(lines) == 11 and lines[-1].startswith("study: 100/100 (100 %")
