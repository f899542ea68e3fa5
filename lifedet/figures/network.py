"""The mission's Bayesian network: its structure (`network_svg`, for the report: a node's
colours are the instruments that observe it) and its CPDs (`plot_cpds`, `lifedet model
--plot-cpds`: a row given a hidden class in that class's colour). Colours from
`lifedet.figures.colours`."""
from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lifedet.errors import InputError
from lifedet.figures.colours import HIDDEN_NODE_COLOUR, INSTRUMENT_COLOURS, NEUTRAL_COLOURS, class_colour
from lifedet.figures.files import save
from lifedet.figures.style import WIDTH, figure_style, pyplot
from lifedet.figures.svg import new_figure, plain, short, svg_text

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from lifedet.mission import Mission

NODE_DX, NODE_DY = 1.5, 1.6  # network layout spacing (inches)


# ---------------------------------------------------------------------------------------------
# the network (the report)


def network_layout(mission: "Mission") -> dict[str, tuple[float, float]]:
    """Layered positions (inches): depth = longest path from a root (networkx topological
    generations; the hidden node first on top), the nodes of a layer ordered by the mean
    position of their parents (mission order on ties) and centred. No randomness involved."""
    import networkx as nx

    g = nx.DiGraph()
    g.add_nodes_from(mission.nodes)
    g.add_edges_from((p, n) for n, node in mission.nodes.items() for p in node.parents)
    order = {n: i for i, n in enumerate(mission.nodes)}
    layers = [sorted(gen, key=order.__getitem__) for gen in nx.topological_generations(g)]
    if mission.hidden_node in layers[0]:
        layers[0].remove(mission.hidden_node)
        layers[0].insert(0, mission.hidden_node)
    pos: dict[str, tuple[float, float]] = {}
    for depth, layer in enumerate(layers):
        if depth:
            layer.sort(key=lambda n: (float(np.mean([pos[p][0] for p in mission.nodes[n].parents])), order[n]))
        centre = (len(layer) - 1) / 2
        pos.update({n: ((i - centre) * NODE_DX, -depth * NODE_DY) for i, n in enumerate(layer)})
    return pos


def _network_figure(mission: "Mission") -> "Figure":
    from matplotlib.patches import Circle, FancyArrowPatch, Patch, Wedge

    if mission.kind != "bayesnet" or not mission.nodes:
        raise InputError(f"{mission.source}: mission '{mission.name}' is {mission.kind}: it has no "
                         f"Bayesian network to draw (network figures need kind = \"bayesnet\")")
    pos = network_layout(mission)
    inst_col = {inst.name: INSTRUMENT_COLOURS[i % len(INSTRUMENT_COLOURS)]
                for i, inst in enumerate(mission.instruments)}
    observers: dict[str, list[str]] = {n: [] for n in mission.nodes}
    for inst in mission.instruments:
        for o in inst.observes:
            observers[o].append(inst.name)
    xs = np.array([p[0] for p in pos.values()])
    ys = np.array([p[1] for p in pos.values()])
    r = 0.3
    x0, x1 = float(xs.min()) - 0.85, float(xs.max()) + 0.85
    y0, y1 = float(ys.min()) - 0.85, float(ys.max()) + 0.4  # room for the labels under the nodes
    scale = min(1.0, (WIDTH - 0.2) / (x1 - x0))  # data inches -> figure inches
    fig = new_figure(WIDTH, (y1 - y0) * scale + 0.8)  # + title and legend
    ax = fig.add_subplot()
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    for n, node in mission.nodes.items():
        for p in node.parents:
            (px, py), (qx, qy) = pos[p], pos[n]
            u = np.array([qx - px, qy - py]) / math.hypot(qx - px, qy - py)
            ax.add_patch(FancyArrowPatch((px + r * u[0], py + r * u[1]), (qx - r * u[0], qy - r * u[1]),
                                         arrowstyle="-|>", mutation_scale=11, lw=0.9, color="0.35",
                                         shrinkA=0, shrinkB=1, zorder=1))
    for n, node in mission.nodes.items():
        cx, cy = pos[n]
        hidden = n == mission.hidden_node
        obs = observers[n]
        if hidden:
            ax.add_patch(Circle((cx, cy), r, facecolor=HIDDEN_NODE_COLOUR, edgecolor="none", zorder=2))
        elif not obs:
            ax.add_patch(Circle((cx, cy), r, facecolor="white", edgecolor="none", zorder=2))
        for k, iname in enumerate(obs):  # one equal wedge per observing instrument
            t0 = 90 + 360 * k / len(obs)
            ax.add_patch(Wedge((cx, cy), r, t0, t0 + 360 / len(obs), facecolor=inst_col[iname],
                               edgecolor="white", lw=0.6, zorder=2))
        ax.add_patch(Circle((cx, cy), r, fill=False, edgecolor="black" if hidden else "0.25",
                            lw=2.4 if hidden else 0.9, zorder=3))
        ax.text(cx, cy, plain(n), ha="center", va="center", fontsize=9, fontweight="bold", zorder=4,
                bbox={"boxstyle": "round,pad=0.12", "fc": "white", "ec": "none", "alpha": 0.85})
        meaning = textwrap.wrap(short(node.meaning, 64), width=22, max_lines=3, placeholder=" …") or [" "]
        label = ax.text(cx, cy - r - 0.06, plain("\n".join(meaning)), ha="center", va="top", fontsize=7.5,
                        linespacing=1.1, zorder=4,
                        bbox={"boxstyle": "square,pad=0.05", "fc": "white", "ec": "none", "alpha": 0.8})
        ax.annotate(f"{node.card} states" + (" · hidden" if hidden else ""), xy=(0.5, 0.0), xycoords=label,
                    xytext=(0, -2), textcoords="offset points", ha="center", va="top", fontsize=6.5,
                    color="0.35", style="italic", zorder=4)
    handles = [Patch(facecolor=HIDDEN_NODE_COLOUR, edgecolor="black", lw=1.6,
                     label=plain(f"hidden node {mission.hidden_node} (never observed)"))]
    handles += [Patch(facecolor=inst_col[i.name], edgecolor="white",
                      label=plain(short(f"{i.name}: {', '.join(i.observes)}", 44))) for i in mission.instruments]
    if any(not observers[n] and n != mission.hidden_node for n in mission.nodes):
        handles.append(Patch(facecolor="white", edgecolor="0.25", label="not observed by any instrument"))
    ax.set_title(plain(f"Bayesian network — {mission.name}: a node's colours are the instruments "
                        f"that observe it"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), frameon=False)
    return fig


def network_svg(mission: "Mission") -> str:
    """The mission's Bayesian network, layered from the hidden node down, each node labelled
    with its name and meaning and divided into one coloured wedge per instrument observing it
    (the instrument colours of the action map). InputError for a tabular mission."""
    with figure_style():
        return svg_text(_network_figure(mission))


# ---------------------------------------------------------------------------------------------
# the CPDs (`lifedet model --plot-cpds`)


def plot_cpds(mission: "Mission", path: str | Path) -> None:
    """Every CPD of the network (the paper's CPD figure). Nodes with at most four parent values
    are drawn as grouped bars (`cpd_colours`); larger parent sets as a heat map (parent value ×
    child bin). Mission text is shown as written (`plain`: a `$` is no mathtext)."""
    plt = pyplot()
    nodes = list(mission.nodes.values())
    ncol = 4
    nrow = int(np.ceil(len(nodes) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.1 * nrow), squeeze=False)
    for ax, node in zip(axes.ravel(), nodes):
        cpd = node.cpd.reshape(-1, node.card)
        labels = _parent_labels(mission, node)
        x = np.arange(node.card)
        if len(labels) <= 4:
            w = 0.8 / len(labels)
            colours = cpd_colours(mission, node)
            for i, (row, lab) in enumerate(zip(cpd, labels)):
                ax.bar(x + (i - (len(labels) - 1) / 2) * w, row, width=w, label=plain(lab), color=colours[i])
            ax.legend(fontsize=7, frameon=False)
            ax.set_ylabel("probability", fontsize=8)
        else:
            im = ax.imshow(cpd, aspect="auto", cmap="viridis", interpolation="nearest")
            ax.set_ylabel(plain(" × ".join(node.parents) + " (row)"), fontsize=8)
            fig.colorbar(im, ax=ax, fraction=0.046)
        ax.set_xticks(x)
        ax.set_xticklabels([plain(v) for v in node.states], rotation=60 if node.card > 5 else 0, fontsize=6,
                           ha="right" if node.card > 5 else "center")
        given = f" | {', '.join(node.parents)}" if node.parents else ""
        ax.set_title(plain(f"{node.name}{given}: {node.meaning}"), fontsize=8)
    for ax in axes.ravel()[len(nodes):]:
        ax.axis("off")
    fig.suptitle(plain(f"Conditional probability distributions — {mission.name} "
                       f"({mission.choices.discretisation} discretisation)"), fontsize=11)
    fig.tight_layout()
    save(fig, path)
    plt.close(fig)


def _parent_labels(mission: "Mission", node) -> list[str]:
    if not node.parents:
        return ["prior"]
    import itertools

    combos = itertools.product(*[mission.nodes[p].states for p in node.parents])
    return [", ".join(f"{p}={v}" for p, v in zip(node.parents, c)) for c in combos]


def cpd_colours(mission: "Mission", node) -> list[str]:
    """One colour per row of the node's CPD: given the hidden node alone, row k is class k in
    the colour of declaring it (as in the report: biotic red, abiotic orange); any other row
    (a prior, a row given an observed node) in a colour that is no action's."""
    n = int(np.prod([mission.nodes[p].card for p in node.parents], dtype=np.int64))
    if tuple(node.parents) == (mission.hidden_node,):
        return [class_colour(k) for k in range(n)]
    return [NEUTRAL_COLOURS[i % len(NEUTRAL_COLOURS)] for i in range(n)]
