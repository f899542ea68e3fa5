"""Alpha vectors of one volume level: each vector a line over the belief, coloured by its
action (`lifedet.figures.colours`), the upper envelope (the policy's value) in black — exact,
through the regions' breakpoints, in the report (`alpha_vectors_svg`); over a belief grid in
the experiments' figure (`plot_alpha_vectors`)."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lifedet.errors import InputError
from lifedet.figures.colours import policy_colours, policy_mission
from lifedet.figures.files import save
from lifedet.figures.style import WIDTH, figure_style, pyplot
from lifedet.figures.svg import new_figure, plain, svg_text

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from lifedet.policy import AlphaVectorPolicy


def alpha_vectors_figure(alpha: np.ndarray, actions: np.ndarray, action_names: Sequence[str],
                         colours: Sequence[str], title: str,
                         envelope: tuple[np.ndarray, np.ndarray] | None = None,
                         regions: Sequence[tuple[float, float, int]] = (),
                         xlabel: str = "belief P(biotic)") -> "Figure":
    """Every alpha vector of one volume level as the line b ↦ α0(1−b) + α1·b, coloured by
    action, the upper envelope (the policy's value) in black, and below it a strip of the
    action on each region. `envelope` = (breakpoints, values) draws the envelope exactly;
    without it the envelope is the maximum over 401 beliefs."""
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle
    from matplotlib.transforms import blended_transform_factory

    alpha = np.asarray(alpha, float)
    actions = np.asarray(actions, dtype=np.int64)
    if envelope is None:
        b = np.linspace(0.0, 1.0, 401)
        envelope = (b, (alpha[:, :1] * (1 - b) + alpha[:, 1:2] * b).max(axis=0))
    eb, ev = (np.asarray(v, float) for v in envelope)
    fig = new_figure(WIDTH, 4.8)
    ax = fig.add_subplot()
    handles = []
    for a in sorted(set(actions.tolist())):
        rows = np.flatnonzero(actions == a)
        segs = np.stack([np.stack([np.zeros(len(rows)), alpha[rows, 0]], 1),
                         np.stack([np.ones(len(rows)), alpha[rows, 1]], 1)], axis=1)
        ax.add_collection(LineCollection(list(segs), colors=colours[a], linewidths=1.0, alpha=0.9, zorder=2))
        handles.append(Line2D([], [], color=colours[a], lw=1.6,
                              label=plain(f"{action_names[a]} ({len(rows)} vector{'s' * (len(rows) != 1)})")))
    ax.plot(eb, ev, color="black", lw=1.8, zorder=3)
    handles.append(Line2D([], [], color="black", lw=1.8, label="upper envelope (the policy's value)"))
    span = float(ev.max() - ev.min()) or max(abs(float(ev.max())), 1.0) * 0.1
    ax.set_ylim(float(ev.min()) - 0.7 * span, float(ev.max()) + 0.12 * span)  # vectors far below clip
    ax.set_xlim(0.0, 1.0)
    if len(regions):
        tr = blended_transform_factory(ax.transData, ax.transAxes)
        for lo, hi, a in regions:
            ax.add_patch(Rectangle((lo, 0.0), hi - lo, 0.05, transform=tr, facecolor=colours[a],
                                   edgecolor=colours[a], lw=0.25, zorder=4, clip_on=True))
        ax.text(0.005, 0.06, "action taken", transform=ax.transAxes, fontsize=7, color="0.3", zorder=4)
    ax.set_xlabel(plain(xlabel))
    ax.set_ylabel("expected value α·b")
    ax.set_title(plain(title))
    ax.grid(alpha=0.3, lw=0.5)
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), frameon=False)
    return fig


def _alpha_figure(policy: "AlphaVectorPolicy", volume: int, title: str) -> "Figure":
    import operator

    try:
        x = operator.index(volume)
    except TypeError:
        raise InputError(f"volume must be an integer level 0..{policy.n_volumes - 1}, got {volume!r}") from None
    if not 0 <= x < policy.n_volumes:
        raise InputError(f"volume {x} is not a level of this policy (levels 0..{policy.n_volumes - 1})")
    s, e = int(policy.start[x]), int(policy.start[x + 1])
    r = policy.regions
    pts = r.points[r.start[x]:r.start[x + 1]]
    win = r.point_row[r.start[x]:r.start[x + 1]]  # the maximising row at each breakpoint
    env = policy.alpha[win, 0] * (1 - pts) + policy.alpha[win, 1] * pts
    regions = [(lo, hi, int(policy.action[row])) for lo, hi, row, _ in r.volume(x)]
    mission = policy_mission(policy)
    cls = mission.hidden_states[1] if mission is not None else "class 1"
    return alpha_vectors_figure(policy.alpha[s:e], policy.action[s:e], policy.action_names,
                                policy_colours(policy, mission),
                                title or f"Alpha vectors at volume level {x} ({e - s} vectors)",
                                envelope=(pts, env), regions=regions, xlabel=f"belief P({cls})")


def alpha_vectors_svg(policy: "AlphaVectorPolicy", volume: int, title: str = "") -> str:
    """The alpha vectors of one volume level, coloured by action, the exact upper envelope in
    black (through the regions' breakpoints) and the action strip along the belief axis."""
    if policy.n_hidden != 2:
        raise InputError("alpha-vector figures are drawn for two hidden classes only")
    with figure_style():
        return svg_text(_alpha_figure(policy, volume, title))


def plot_alpha_vectors(alpha: np.ndarray, actions: np.ndarray, action_names: Sequence[str],
                       colours: Sequence[str], title: str, path: str | Path) -> None:
    """Every alpha vector of one volume level as a line over the belief, action a in
    `colours[a]` (`policy_colours`), with the upper envelope (the policy's value) in black
    (the paper's alpha-vector figure)."""
    plt = pyplot()
    alpha = np.asarray(alpha, float)
    b = np.linspace(0.0, 1.0, 401)
    vals = alpha[:, :1] * (1 - b) + alpha[:, 1:2] * b
    cols = list(colours)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    seen: set[int] = set()
    for r in range(len(alpha)):
        a = int(actions[r])
        ax.plot(b, vals[r], color=cols[a], lw=0.9, alpha=0.8,
                label=None if a in seen else f"a{a + 1} {action_names[a]}")
        seen.add(a)
    env = vals.max(axis=0)
    ax.plot(b, env, color="black", lw=1.6, label="upper envelope (policy value)")
    span = float(env.max() - env.min()) + 1e-3
    ax.set_ylim(float(env.min()) - 0.6 * span, float(env.max()) + 0.1 * span)  # vectors far below
    ax.set_xlabel("belief P(biotic)")
    ax.set_ylabel("expected value")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, frameon=True, framealpha=0.8, loc="best")
    ax.grid(alpha=0.3, lw=0.5)
    fig.tight_layout()
    save(fig, path)
    plt.close(fig)
