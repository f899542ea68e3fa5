"""Action maps: where a policy takes each action over volume × belief, and where two policies
differ. The report's map is drawn from the exact regions as rectangles, with counterexample
traces on top (`action_map_svg`); the policy diff (`action_diff_svg`) is what a
re-certification reviews; the experiments' panels (`plot_action_maps`) sample a belief grid.
Every action in its role colour (`lifedet.figures.colours`)."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lifedet.errors import InputError
from lifedet.figures.colours import DARK_TRACES, DIFF_BACKGROUND, OTHER_PAIRS_COLOUR, TRACE_COLOURS, model_colours
from lifedet.figures.files import save
from lifedet.figures.style import WIDTH, figure_style, pyplot
from lifedet.figures.svg import new_figure, pct, plain, short, svg_text

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from lifedet.model import Model
    from lifedet.policy import AlphaVectorPolicy

MAX_PAIRS = 9  # action pairs listed in the diff's legend
BELIEF_GRID = 1001  # beliefs per volume in the diff, besides every breakpoint


# ---------------------------------------------------------------------------------------------
# the report's action map


def _map_rectangles(policy: "AlphaVectorPolicy", states: Sequence[int] | None = None
                    ) -> list[tuple[float, float, float, float, int]]:
    """(x0, x1, lo, hi, action) rectangles of the exact regions: per volume the open intervals
    with their action, adjacent intervals of one action merged, then identical (lo, hi, action)
    runs over consecutive volumes merged. Point regions (ties) have no area and are not drawn.
    `states`: the observed states of the columns, in order (default every x; a panel of a
    product state space passes the states of one energy level, column = volume)."""
    cols: list[list[tuple[float, float, int]]] = []
    for x in (range(policy.n_volumes) if states is None else states):
        merged: list[tuple[float, float, int]] = []
        for lo, hi, row, _ in policy.regions.volume(x):
            a = int(policy.action[row])
            if merged and merged[-1][2] == a and merged[-1][1] == lo:
                merged[-1] = (merged[-1][0], hi, a)
            elif hi > lo:
                merged.append((lo, hi, a))
        cols.append(merged)
    rects: list[tuple[float, float, float, float, int]] = []
    open_runs: dict[tuple[float, float, int], int] = {}  # interval -> index in rects
    for x, merged in enumerate(cols):
        nxt: dict[tuple[float, float, int], int] = {}
        for iv in merged:
            k = open_runs.get(iv)
            if k is not None:
                x0, _, lo, hi, a = rects[k]
                rects[k] = (x0, x + 0.5, lo, hi, a)
            else:
                k = len(rects)
                rects.append((x - 0.5, x + 0.5, iv[0], iv[1], iv[2]))
            nxt[iv] = k
        open_runs = nxt
    return rects


def _add_rectangles(ax, rects, colours: Sequence[str], zorder: float = 1, hatch_only: bool = False) -> None:
    """Draw (x0, x1, lo, hi, colour index) rectangles as one compound path per colour: one SVG
    element per colour instead of one per rectangle (a third of the bytes). `hatch_only`: no
    fill, a hatch in the colour (drawn over a fill)."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path

    if not rects:
        return
    arr = np.array([r[:4] for r in rects], dtype=float)
    idx = np.array([r[4] for r in rects])
    codes = [Path.MOVETO, Path.LINETO, Path.LINETO, Path.LINETO, Path.CLOSEPOLY]
    for c in sorted(set(idx.tolist())):
        x0, x1, lo, hi = arr[idx == c].T
        verts = np.stack([np.stack(p, axis=1) for p in ((x0, lo), (x1, lo), (x1, hi), (x0, hi), (x0, lo))], axis=1)
        path = Path(verts.reshape(-1, 2), np.tile(codes, len(x0)))
        if hatch_only:  # the hatch takes the edge colour; no edge is stroked (lw 0)
            ax.add_patch(PathPatch(path, facecolor="none", edgecolor=colours[c], lw=0, hatch="//",
                                   zorder=zorder + 0.5))
        else:  # an edge of the face colour closes the anti-aliasing seams between neighbours
            ax.add_patch(PathPatch(path, facecolor=colours[c], edgecolor=colours[c], lw=0.25, zorder=zorder))


def volume_axis(ax, n_volumes: int) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.set_xlim(-0.5, n_volumes - 0.5)
    ax.xaxis.set_major_locator(MaxNLocator(nbins=10, steps=[1, 2, 5, 10], integer=True, min_n_ticks=1))
    ax.set_xlabel("volume level x (sample volume in units)")


MAX_PANELS = 12  # energy levels drawn as small multiples (evenly spaced beyond)


def panel_levels(model: "Model") -> tuple[str, list[int]]:
    """The component the small multiples run over (`energy`, else `age`, else the outcome
    counter `outcomes`) and its levels drawn: every level up to `MAX_PANELS`, else evenly
    spaced ones with both ends and the reserve."""
    sp = model.space
    comp, n = (("energy", sp.n_energy) if sp.has_energy else ("age", sp.n_age) if sp.has_age
               else ("outcomes", sp.n_count))
    if n <= MAX_PANELS:
        return comp, list(range(n))
    keep = set(np.linspace(0, n - 1, MAX_PANELS - 1).round().astype(int).tolist())
    if comp == "energy":
        keep.add(sp.reserve)
    return comp, sorted(keep)


def _panel_states(model: "Model", comp: str, level: int) -> np.ndarray:
    """The states of one panel, by volume: that energy (age, counter) level, the other
    components where a new sample starts (age 0, no outcome yet)."""
    sp, v = model.space, np.arange(model.capacity + 1)
    if comp == "energy":
        return sp.encode(v, level, 0, 0)
    return sp.encode(v, 0, level, 0) if comp == "age" else sp.encode(v, 0, 0, level)


def _product_map_figure(policy: "AlphaVectorPolicy", model: "Model", title: str) -> "Figure":
    """Small multiples for a product state space (`lifedet.observed`): one volume × belief
    panel per energy level (at age 0, where a sample starts), or per age without energy, or
    per level of the outcome counter without either."""
    from matplotlib.patches import Patch

    colours = model_colours(model)
    comp, levels = panel_levels(model)
    ncol = min(3, len(levels))
    nrow = -(-len(levels) // ncol)
    fig = new_figure(WIDTH, 1.9 * nrow + 1.4)
    axes = fig.subplots(nrow, ncol, sharex=True, sharey=True, squeeze=False)
    area = np.zeros(model.n_actions)
    for k, ax in enumerate(axes.ravel()):
        if k >= len(levels):
            ax.set_visible(False)
            continue
        rects = _map_rectangles(policy, _panel_states(model, comp, levels[k]).tolist())
        for x0, x1, lo, hi, a in rects:
            area[a] += (x1 - x0) * (hi - lo)
        _add_rectangles(ax, rects, colours)
        volume_axis(ax, model.capacity + 1)
        ax.set_xlabel("")
        ax.set_ylim(0.0, 1.0)
        floor = " (reserve)" if comp == "energy" and levels[k] == model.space.reserve else ""
        name = (f"{levels[k]} outcome{'' if levels[k] == 1 else 's'} since the sample started"
                if comp == "outcomes" else f"{comp} {levels[k]}{floor}")
        ax.set_title(plain(name), fontsize=8, pad=2)
        ax.grid(False)
        ax.tick_params(labelsize=7)
        if k % ncol == 0:
            ax.set_ylabel(plain(f"P({model.hidden_states[-1]})"), fontsize=8)
        if k // ncol == nrow - 1 or k + ncol >= len(levels):
            ax.set_xlabel("volume", fontsize=8)
    area /= area.sum() if area.sum() > 0 else 1.0
    at = "at age 0 (a new sample)" if comp == "energy" and model.space.has_age else ""
    per = "outcome count" if comp == "outcomes" else f"{comp} level"
    fig.suptitle(plain(f"{title or 'Action map — ' + model.name} — one panel per {per} {at}".strip()),
                 fontsize=10)
    handles = [Patch(facecolor=colours[a], edgecolor="0.3", linewidth=0.4,
                     label=plain(f"{model.action_names[a]} ({pct(area[a])})"))
               for a in range(model.n_actions) if area[a] > 0]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), frameon=False)
    return fig


def _action_map_figure(policy: "AlphaVectorPolicy", model: "Model", traces, title: str) -> "Figure":
    from matplotlib import patheffects
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    if policy.n_volumes != model.n_volumes or len(policy.action_names) != model.n_actions:
        raise InputError(f"the policy ({policy.n_volumes} volume levels, {len(policy.action_names)} actions) "
                         f"does not fit the model ({model.n_volumes} levels, {model.n_actions} actions)")
    if not model.space.trivial:
        return _product_map_figure(policy, model, title)
    traces = list(traces)
    colours = model_colours(model)
    rects = _map_rectangles(policy)
    area = np.zeros(model.n_actions)
    for x0, x1, lo, hi, a in rects:
        area[a] += (x1 - x0) * (hi - lo)
    area /= policy.n_volumes

    fig = new_figure(WIDTH, 5.6)
    ax = fig.add_subplot()
    _add_rectangles(ax, rects, colours)
    volume_axis(ax, policy.n_volumes)
    ax.set_ylim(0.0, 1.0)
    ax.set_ylabel(plain(f"belief P({model.hidden_states[-1]})"))
    ax.set_title(plain(title or f"Action map — {model.name}"))
    ax.grid(False)

    handles: list = [Patch(facecolor=colours[a], edgecolor="0.3", linewidth=0.4,
                           label=plain(f"{model.action_names[a]} ({pct(area[a])})"))
                     for a in range(model.n_actions) if area[a] > 0]
    halo = dict.fromkeys(DARK_TRACES, "white")
    for i, (label, steps) in enumerate(traces):
        pts = np.array([(float(v), float(b)) for v, b in steps], dtype=float).reshape(-1, 2)
        if len(pts) == 0:
            continue
        c = TRACE_COLOURS[i % len(TRACE_COLOURS)]
        edge = halo.get(c, "black")
        ls = ("-", "--", "-.", ":")[(i // len(TRACE_COLOURS)) % 4]
        pe = [patheffects.Stroke(linewidth=3.2, foreground=edge), patheffects.Normal()]
        ax.plot(pts[:, 0], pts[:, 1], color=c, lw=1.4, ls=ls, marker="o", ms=3.2, mec=edge, mew=0.6,
                zorder=5 + i, path_effects=pe, clip_on=False)
        ax.plot(pts[:1, 0], pts[:1, 1], ls="none", marker="s", ms=8, mfc=c, mec=edge, mew=1.2,
                zorder=6 + i, clip_on=False)
        ax.plot(pts[-1:, 0], pts[-1:, 1], ls="none", marker="X", ms=10, mfc=c, mec=edge, mew=1.0,
                zorder=6 + i, clip_on=False)
        ax.annotate(str(i + 1), xy=(pts[-1, 0], pts[-1, 1]), xytext=(7, 5), textcoords="offset points",
                    fontsize=8, fontweight="bold", zorder=7 + i, annotation_clip=False,
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "0.2", "lw": 0.6})
        handles.append(Line2D([], [], color=c, lw=1.4, ls=ls, marker="o", ms=3.2, mec=edge,
                              path_effects=pe,
                              label=plain(f"trace {i + 1}: {short(label, 48)} ({len(pts)} steps)")))
    if traces:
        handles += [Line2D([], [], ls="none", marker="s", ms=7, mfc="white", mec="black", label="trace start"),
                    Line2D([], [], ls="none", marker="X", ms=8, mfc="white", mec="black", label="trace end")]
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), frameon=False,
               handlelength=2.2, columnspacing=1.4)
    return fig


def action_map_svg(policy: "AlphaVectorPolicy", model: "Model", traces: Sequence[tuple[str, Sequence]] = (),
                   title: str = "") -> str:
    """The policy's action over volume × P(biotic) (the paper's figure), drawn from the exact
    regions as rectangles, with counterexample traces (label, [(volume, belief), ...]) on top.
    The legend lists the actions present with the share of the map's area each covers. With
    energy or sample age in the observed state: small multiples, one panel per energy level
    (traces are then left to the trace table: a path crosses panels)."""
    with figure_style():
        return svg_text(_action_map_figure(policy, model, traces, title))


# ---------------------------------------------------------------------------------------------
# where two policies differ


def _volume_points(policy: "AlphaVectorPolicy", x: int) -> np.ndarray:
    """The sorted breakpoints of volume x (0 and 1 included)."""
    r = policy.regions
    return r.points[r.start[x]:r.start[x + 1]]


def action_diff(policy_a: "AlphaVectorPolicy", policy_b: "AlphaVectorPolicy") -> dict:
    """Cells (volume, [lo, hi]) between consecutive beliefs of a fine grid joined with every
    breakpoint of both policies, so each policy's action is constant on each open cell and the
    midpoint decides it exactly. Actions are compared by name. Returns the cells (`x`, `lo`,
    `hi`, `a`, `b` action names of each differing cell), the differing `fraction` of the
    volume × belief area and `points`, the number of isolated beliefs (breakpoints) where
    the actions differ with no area around them (ties)."""
    if policy_a.n_volumes != policy_b.n_volumes:
        raise ValueError(f"the policies have {policy_a.n_volumes} and {policy_b.n_volumes} volume levels")
    grid = np.linspace(0.0, 1.0, BELIEF_GRID)
    per_x = [np.unique(np.concatenate([grid, _volume_points(policy_a, x), _volume_points(policy_b, x)]))
             for x in range(policy_a.n_volumes)]
    counts = np.array([len(u) for u in per_x])
    xs_pt = np.repeat(np.arange(policy_a.n_volumes), counts)
    pts = np.concatenate(per_x)
    cell = np.ones(len(pts), dtype=bool)
    cell[np.cumsum(counts) - 1] = False  # the last point of a volume starts no cell
    lo, hi, xs = pts[cell], pts[np.flatnonzero(cell) + 1], xs_pt[cell]
    mid = 0.5 * (lo + hi)
    names_a, names_b = np.asarray(policy_a.action_names), np.asarray(policy_b.action_names)
    act_a = names_a[policy_a.regions.actions(xs, mid)]
    act_b = names_b[policy_b.regions.actions(xs, mid)]
    differ = act_a != act_b
    pa = names_a[policy_a.regions.actions(xs_pt, pts)]
    pb = names_b[policy_b.regions.actions(xs_pt, pts)]
    # a point differing where neither neighbouring cell differs
    left = np.zeros(len(pts), dtype=bool)
    right = np.zeros(len(pts), dtype=bool)
    cell_idx = np.flatnonzero(cell)
    right[cell_idx] = differ
    left[cell_idx + 1] = differ
    isolated = int(np.sum((pa != pb) & ~left & ~right))
    frac = float(np.sum((hi - lo)[differ]) / policy_a.n_volumes)
    return {"x": xs[differ], "lo": lo[differ], "hi": hi[differ], "a": act_a[differ], "b": act_b[differ],
            "fraction": frac, "points": isolated}


def _action_diff_figure(policy_a: "AlphaVectorPolicy", policy_b: "AlphaVectorPolicy", model: "Model",
                        title: str) -> "Figure":
    from matplotlib.patches import Patch

    d = action_diff(policy_a, policy_b)
    role = dict(zip(model.action_names, model_colours(model)))
    x, lo, hi, act_a, act_b = d["x"], d["lo"], d["hi"], d["a"], d["b"]
    # one rectangle per run of consecutive differing cells of one volume and one action pair
    names = np.unique(np.concatenate([act_a, act_b])).tolist()
    pair = (np.searchsorted(names, act_a) * len(names) + np.searchsorted(names, act_b)).astype(np.int64)
    new = np.ones(len(x), dtype=bool)
    new[1:] = (x[1:] != x[:-1]) | (lo[1:] != hi[:-1]) | (pair[1:] != pair[:-1])
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], len(x)) - 1
    uniq, inv = np.unique(pair, return_inverse=True)
    area = np.bincount(inv.ravel(), weights=hi - lo, minlength=len(uniq)) / policy_a.n_volumes
    label = [f"{names[p // len(names)]} → {names[p % len(names)]}" for p in uniq.tolist()]
    run_pair = np.searchsorted(uniq, pair[starts])
    rects = [(float(x[s]) - 0.5, float(x[s]) + 0.5, float(lo[s]), float(hi[e]), int(k))
             for s, e, k in zip(starts, ends, run_pair)]
    fill = [role.get(names[p % len(names)], OTHER_PAIRS_COLOUR) for p in uniq.tolist()]
    hatch = [role.get(names[p // len(names)], OTHER_PAIRS_COLOUR) for p in uniq.tolist()]

    fig = new_figure(WIDTH, 5.6 if rects else 3.0)
    ax = fig.add_subplot()
    ax.set_facecolor(DIFF_BACKGROUND)
    _add_rectangles(ax, rects, fill)  # policy B's action as the fill ...
    _add_rectangles(ax, rects, hatch, hatch_only=True)  # ... hatched with policy A's
    volume_axis(ax, policy_a.n_volumes)
    ax.set_ylim(0.0, 1.0)
    ax.set_ylabel(plain(f"belief P({model.hidden_states[-1]})"))
    ax.grid(alpha=0.35, lw=0.5)
    head = plain(title or f"Where the two policies' actions differ — {model.name}")
    if d["fraction"] > 0:
        what = f"actions differ on {pct(d['fraction'])} of the volume × belief area"
    elif d["points"]:
        what = f"actions differ only at {d['points']} isolated beliefs (ties), on no area"
    else:
        what = "the two policies choose the same action everywhere"
    ax.set_title(f"{head}\n{what}")
    if not rects:
        ax.text(0.5, 0.5, what, transform=ax.transAxes, ha="center", va="center", fontsize=12,
                color="0.25", bbox={"boxstyle": "round,pad=0.5", "fc": "white", "ec": "0.6"})
        return fig
    order = sorted(range(len(uniq)), key=lambda k: (-area[k], label[k]))
    handles = [Patch(facecolor=fill[k], edgecolor=hatch[k], hatch="//", lw=0,
                     label=plain(f"{label[k]} ({pct(float(area[k]))})")) for k in order[:MAX_PAIRS]]
    if len(order) > MAX_PAIRS:
        rest = float(sum(area[k] for k in order[MAX_PAIRS:]))
        handles.append(Patch(facecolor="none", edgecolor="none",
                             label=f"… {len(order) - MAX_PAIRS} other pairs ({pct(rest)})"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 3), frameon=False,
               handleheight=1.4, handlelength=2.4, title_fontsize=8,
               title="hatch: action of policy A  →  fill: action of policy B  (share of the area)")
    return fig


def action_diff_svg(policy_a: "AlphaVectorPolicy", policy_b: "AlphaVectorPolicy", model: "Model",
                    title: str = "") -> str:
    """The (volume, belief) cells where two policies choose different actions, coloured by the
    pair of actions, with the differing share of the area in the title: what a re-certification
    after a model change must review. Raises ValueError if the volume levels differ."""
    with figure_style():
        return svg_text(_action_diff_figure(policy_a, policy_b, model, title))


# ---------------------------------------------------------------------------------------------
# the experiments' action maps (`lifedet experiment`)


def plot_action_maps(maps: list[dict], action_names: Sequence[str], colours: Sequence[str],
                     path: str | Path) -> None:
    """The action at each (belief, volume), one panel per policy (the paper's action-map figure),
    action a in `colours[a]` (`policy_colours`: the report's colours). Each map: `title`,
    `actions` (n_volumes, n_beliefs) int array, `beliefs` (n_beliefs,)."""
    plt = pyplot()
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    A = len(action_names)
    cols = list(colours)
    if len(cols) != A:
        raise ValueError(f"{len(cols)} colours for {A} actions")
    cmap, norm = ListedColormap(cols), BoundaryNorm(np.arange(A + 1) - 0.5, A)
    fig, axes = plt.subplots(1, len(maps), figsize=(6.0 * len(maps), 4.6), squeeze=False)
    used: set[int] = set()
    for ax, mp in zip(axes[0], maps):
        acts = np.asarray(mp["actions"])
        b = np.asarray(mp["beliefs"])
        used |= set(np.unique(acts).tolist())
        ax.imshow(acts, origin="lower", aspect="auto", cmap=cmap, norm=norm, interpolation="nearest",
                  extent=(b[0], b[-1], -0.5, acts.shape[0] - 0.5))
        ax.set_xlabel("belief P(biotic)")
        ax.set_ylabel("sample volume (units)")
        ax.set_title(mp["title"], fontsize=10)
    handles = [Patch(color=cols[a], label=f"a{a + 1} {action_names[a]}") for a in range(A) if a in used]
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 5), fontsize=8,
               frameon=False, bbox_to_anchor=(0.5, -0.02))
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    save(fig, path)
    plt.close(fig)
