"""The verifier's abstraction (the report): cells per volume level, where it had to be fine."""
from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from lifedet.figures.actions import volume_axis
from lifedet.figures.colours import CELLS_COLOUR, MEAN_COLOUR
from lifedet.figures.style import WIDTH, figure_style
from lifedet.figures.svg import new_figure, plain, svg_text

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure


def _abstraction_figure(cells_per_volume: Sequence[int], title: str) -> "Figure":
    cells = np.asarray(list(cells_per_volume), dtype=float)
    if cells.ndim != 1 or np.any(cells < 0) or not np.all(np.isfinite(cells)):
        raise ValueError("cells_per_volume must be a list of non-negative counts")
    fig = new_figure(WIDTH, 3.0)
    ax = fig.add_subplot()
    total = int(cells.sum())
    ax.set_title(plain(title or f"Verifier abstraction: cells per volume level "
                                 f"({total:,} cells over {len(cells)} levels)"))
    if not len(cells):
        ax.set_axis_off()
        ax.text(0.5, 0.5, "no abstraction statistics", transform=ax.transAxes, ha="center", va="center")
        return fig
    x = np.arange(len(cells))
    ax.bar(x, cells, width=0.85 if len(cells) > 1 else 0.5, color=CELLS_COLOUR, lw=0)
    pos = cells[cells > 0]
    if len(pos) and pos.max() / pos.min() > 100:
        ax.set_yscale("log")
    volume_axis(ax, len(cells))
    ax.set_xlabel("volume level x")
    ax.set_ylabel("cells")
    ax.axhline(float(cells.mean()), color=MEAN_COLOUR, lw=0.9, ls="--", label=f"mean {cells.mean():,.1f}")
    ax.legend(loc="best", frameon=True, framealpha=0.9)
    ax.grid(axis="y", alpha=0.3, lw=0.5)
    return fig


def abstraction_svg(cells_per_volume: list[int], title: str = "") -> str:
    """Bar chart of the verifier's cells per volume level, the mean dashed (log scale when the
    counts span more than two decades): where the abstraction had to be fine."""
    with figure_style():
        return svg_text(_abstraction_figure(cells_per_volume, title))
