"""Figures as files (`lifedet experiment`, `lifedet study`, `lifedet model --plot-cpds`): the
format is chosen by the path's suffix (.svg or .png), written atomically; SVG without a date,
so the same figure gives the same bytes (`style.pyplot`)."""
from __future__ import annotations

from pathlib import Path

from lifedet.errors import InputError
from lifedet.fileio import atomic_path

FORMATS = (".svg", ".png")


def check_figure_path(path: str | Path) -> Path:
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise InputError(f"{p}: figure files must end in .svg or .png")
    return p


def save(fig, path: str | Path) -> None:
    p = check_figure_path(path)
    with atomic_path(p) as tmp:
        fig.savefig(tmp, format=p.suffix[1:].lower(), bbox_inches="tight",
                    metadata={"Date": None} if p.suffix.lower() == ".svg" else None, dpi=150)
