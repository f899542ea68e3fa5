"""matplotlib figures (Agg backend, reproducible SVG): CPDs, alpha vectors, action maps, Pareto.

Every function takes plain data and a path and writes the figure atomically; the format is
chosen by the path's suffix (.svg or .png).
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lifedet.errors import InputError
from lifedet.fileio import atomic_path

if TYPE_CHECKING:  # pragma: no cover
    from lifedet.mission import Mission

FORMATS = (".svg", ".png")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    matplotlib.rcParams["svg.hashsalt"] = "lifedet"  # byte-identical SVG across runs
    matplotlib.rcParams["svg.fonttype"] = "none"
    return plt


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


def plot_cpds(mission: "Mission", path: str | Path) -> None:
    """Every CPD of the network (the paper's CPD figure). Nodes with at most two parent values
    are drawn as grouped bars; larger parent sets as a heat map (parent value × child bin)."""
    plt = _pyplot()
    nodes = list(mission.nodes.values())
    ncol = 4
    nrow = int(np.ceil(len(nodes) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.1 * nrow), squeeze=False)
    colours = ["#c0392b", "#2471a3", "#7d3c98", "#17a589"]
    for ax, node in zip(axes.ravel(), nodes):
        cpd = node.cpd.reshape(-1, node.card)
        labels = _parent_labels(mission, node)
        x = np.arange(node.card)
        if len(labels) <= 4:
            w = 0.8 / len(labels)
            for i, (row, lab) in enumerate(zip(cpd, labels)):
                ax.bar(x + (i - (len(labels) - 1) / 2) * w, row, width=w, label=lab,
                       color=colours[i % len(colours)])
            ax.legend(fontsize=7, frameon=False)
            ax.set_ylabel("probability", fontsize=8)
        else:
            im = ax.imshow(cpd, aspect="auto", cmap="viridis", interpolation="nearest")
            ax.set_ylabel(" × ".join(node.parents) + " (row)", fontsize=8)
            fig.colorbar(im, ax=ax, fraction=0.046)
        ax.set_xticks(x)
        ax.set_xticklabels(node.states, rotation=60 if node.card > 5 else 0, fontsize=6,
                           ha="right" if node.card > 5 else "center")
        given = f" | {', '.join(node.parents)}" if node.parents else ""
        ax.set_title(f"{node.name}{given}: {node.meaning}", fontsize=8)
    for ax in axes.ravel()[len(nodes):]:
        ax.axis("off")
    fig.suptitle(f"Conditional probability distributions — {mission.name} "
                 f"({mission.choices.discretisation} discretisation)", fontsize=11)
    fig.tight_layout()
    save(fig, path)
    plt.close(fig)


def _parent_labels(mission: "Mission", node) -> list[str]:
    if not node.parents:
        return ["prior"]
    import itertools

    combos = itertools.product(*[mission.nodes[p].states for p in node.parents])
    return [", ".join(f"{p}={v}" for p, v in zip(node.parents, c)) for c in combos]
