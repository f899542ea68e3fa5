"""The report's figures as SVG text to be inlined in the page, and the text helpers they share.

The report needs the figure *inside* one self-contained HTML file, so every `*_svg` function of
this package takes plain data and returns a `str` holding one `<svg>` element: no XML prolog or
DOCTYPE, no metadata block, `width="100%"` with the viewBox kept (it scales to the page and to
print), text kept as text (`svg.fonttype = "none"`), ids prefixed with a hash of the figure so
several figures can share a page. The same inputs give the same bytes (`svg.hashsalt` fixed, no
date, a fixed style context: `style.figure_style`).

Text that comes from mission files (names, meanings) is passed to matplotlib as plain text
(`$` escaped, so no mathtext parsing), and matplotlib's SVG writer escapes `<`, `&` and `"`.
"""
from __future__ import annotations

import hashlib
import io
import re
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure


def new_figure(width: float, height: float) -> "Figure":
    """A Figure outside pyplot's registry: nothing to close, nothing leaks if drawing fails."""
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


_PROLOG = re.compile(r"\A\s*<\?xml[^>]*\?>\s*(<!DOCTYPE[^>]*>\s*)?", re.S)
_METADATA = re.compile(r"\s*<metadata>.*?</metadata>", re.S)
_TAG = re.compile(r"<[^<>]*>")  # matplotlib escapes < and > in text and attribute values


def svg_text(fig: "Figure") -> str:
    """The figure as one embeddable `<svg>` element (see the module docstring)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="svg", bbox_inches="tight", pad_inches=0.05, metadata={"Date": None})
    svg = _METADATA.sub("", _PROLOG.sub("", buf.getvalue().decode("utf-8"), count=1), count=1)
    start = svg.index("<svg")
    end = svg.index(">", start)
    root = re.sub(r'\s(width|height)="[^"]*"', "", svg[start:end])
    svg = svg[:start] + root.replace("<svg", '<svg width="100%"', 1) + svg[end:]
    prefix = "f" + hashlib.sha256(svg.encode()).hexdigest()[:8] + "-"

    def fix(m: re.Match) -> str:
        tag = m.group(0)
        return (tag.replace(' id="', f' id="{prefix}').replace("url(#", f"url(#{prefix}")
                .replace('href="#', f'href="#{prefix}'))

    return _TAG.sub(fix, svg).strip() + "\n"


def plain(s: object) -> str:
    """Text shown as written: `$` escaped so matplotlib never parses it as mathtext."""
    return str(s).replace("$", r"\$")


def short(s: str, width: int = 60) -> str:
    s = " ".join(str(s).split())
    return s if len(s) <= width else s[: width - 1] + "…"


def pct(frac: float) -> str:
    if frac == 0:
        return "0 %"
    if frac >= 0.01:
        return f"{100 * frac:.1f} %"
    return f"{100 * frac:.2g} %"
