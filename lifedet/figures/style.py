"""matplotlib's settings for every figure: the Agg backend and reproducible SVG (a fixed hash
salt, text kept as text) for figure files and the report alike, and the fixed style the
report's figures are built and saved in."""
from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

# The report is ~900 px wide: figures are drawn 9 in wide so that 9 pt text reads at ~12 px.
WIDTH = 9.0
REPORT_STYLE: dict[str, Any] = {
    "svg.hashsalt": "lifedet",
    "svg.fonttype": "none",
    "font.family": "sans-serif",
    "font.sans-serif": ["DejaVu Sans", "Bitstream Vera Sans", "Arial", "Helvetica"],
    "font.size": 9.0,
    "axes.titlesize": 10.0,
    "axes.labelsize": 9.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "legend.fontsize": 8.0,
    "axes.linewidth": 0.8,
    "hatch.linewidth": 2.5,  # the diff's hatch is an action colour: bold stripes read as colour
    "path.simplify": False,  # region edges are drawn where they are
}


def pyplot():
    """matplotlib.pyplot on the Agg backend, with the settings that make SVG byte-identical."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    matplotlib.rcParams["svg.hashsalt"] = "lifedet"  # byte-identical SVG across runs
    matplotlib.rcParams["svg.fonttype"] = "none"
    return plt


@contextlib.contextmanager
def figure_style() -> Iterator[None]:
    """The fixed style every report figure is built and saved in (other code's rcParams ignored)."""
    pyplot()  # Agg backend and the reproducible-SVG settings of the figure files
    import matplotlib

    with matplotlib.rc_context():  # restored on exit
        for key, value in REPORT_STYLE.items():  # one by one: matplotlib types its keys as literals
            matplotlib.rcParams[key] = value
        yield
