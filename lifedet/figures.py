"""Figures of the HTML validation report, returned as SVG text to be inlined in the page.

`lifedet.plots` writes figure files; the report needs the figure *inside* one self-contained
HTML file, so every function here takes plain data and returns a `str` holding one `<svg>`
element: no XML prolog or DOCTYPE, no metadata block, `width="100%"` with the viewBox kept (it
scales to the page and to print), text kept as text (`svg.fonttype = "none"`), ids prefixed
with a hash of the figure so several figures can share a page. The same inputs give the same
bytes (`svg.hashsalt` fixed, no date, a fixed style context).

Colours are fixed per action *role* so that every figure of a report (and two reports) agree:
instruments in blues and greens (mission order), accumulate grey, declare-abiotic (class 0)
orange, declare-biotic (class 1) red. The instrument colours are also used in the network
figure, so "HRMS" is the same blue on the action map and on the network, and the policy diff
fills a cell with policy B's action colour hatched with policy A's.

Text that comes from mission files (names, meanings) is passed to matplotlib as plain text
(`$` escaped, so no mathtext parsing), and matplotlib's SVG writer escapes `<`, `&` and `"`.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import math
import re
import textwrap
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np

from lifedet.errors import InputError
from lifedet.model import ActionKind
from lifedet.plots import _pyplot

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from lifedet.mission import Mission
    from lifedet.model import Model
    from lifedet.policy import AlphaVectorPolicy

# The report is ~900 px wide: figures are drawn 9 in wide so that 9 pt text reads at ~12 px.
WIDTH = 9.0
_STYLE = {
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

INSTRUMENT_COLOURS = ("#08519c", "#3182bd", "#6baed6", "#006d2c", "#31a354", "#74c476",
                      "#54278f", "#9e9ac8", "#01665e", "#5ab4ac")
ACCUMULATE_COLOUR = "#bdbdbd"
DECLARE_COLOURS = ("#fd8d3c", "#d7301f", "#8c510a", "#c51b7d", "#762a83")  # by declared class
TRACE_COLOURS = ("#000000", "#ffffff", "#7a0177", "#ffff33", "#00e5ff")
OTHER_PAIRS_COLOUR = "#666666"  # an action the model does not name
MAX_PAIRS = 9  # action pairs listed in the diff's legend
BELIEF_GRID = 1001  # beliefs per volume in the diff, besides every breakpoint
NODE_DX, NODE_DY = 1.5, 1.6  # network layout spacing (inches)


# ---------------------------------------------------------------------------------------------
# rendering


@contextlib.contextmanager
def figure_style() -> Iterator[None]:
    """The fixed style every figure is built and saved in (other code's rcParams ignored)."""
    _pyplot()  # Agg backend and the reproducible-SVG settings of lifedet.plots
    import matplotlib

    with matplotlib.rc_context(_STYLE):
        yield


def _figure(width: float, height: float) -> "Figure":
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


def _plain(s: object) -> str:
    """Text shown as written: `$` escaped so matplotlib never parses it as mathtext."""
    return str(s).replace("$", r"\$")


def _short(s: str, width: int = 60) -> str:
    s = " ".join(str(s).split())
    return s if len(s) <= width else s[: width - 1] + "…"


def _pct(frac: float) -> str:
    if frac == 0:
        return "0 %"
    if frac >= 0.01:
        return f"{100 * frac:.1f} %"
    return f"{100 * frac:.2g} %"


# ---------------------------------------------------------------------------------------------
# action colours


def role_colours(kind: Sequence[int], declares: Sequence[int]) -> list[str]:
    """Colour of each action from its role (model convention), the same in every figure."""
    out, i = [], 0
    for k, d in zip(kind, declares):
        if int(k) == ActionKind.INSTRUMENT:
            out.append(INSTRUMENT_COLOURS[i % len(INSTRUMENT_COLOURS)])
            i += 1
        elif int(k) == ActionKind.ACCUMULATE:
            out.append(ACCUMULATE_COLOUR)
        else:
            out.append(DECLARE_COLOURS[int(d) % len(DECLARE_COLOURS)])
    return out


def model_colours(model: "Model") -> list[str]:
    return role_colours(model.kind, model.declares)


def _policy_mission(policy: "AlphaVectorPolicy") -> "Mission | None":
    """The mission embedded in a policy file, or None when it cannot be read."""
    from lifedet.mission import loads

    try:
        return loads(policy.mission_toml, source="<policy mission>")
    except InputError:
        return None


def policy_colours(policy: "AlphaVectorPolicy", mission: "Mission | None" = None) -> list[str]:
    """Role colours of a policy's actions, from its mission (so they match `model_colours`);
    without one, from the action convention alone: instruments, `accumulate`, then one
    declaration per hidden class in class order."""
    names = policy.action_names
    if mission is not None:
        kind = ([ActionKind.INSTRUMENT] * len(mission.instruments)
                + ([ActionKind.ACCUMULATE] if mission.kind == "bayesnet" else [])
                + [ActionKind.DECLARE] * len(mission.declarations))
        declares = [-1] * (len(kind) - len(mission.declarations)) + [d.declares for d in mission.declarations]
        if len(kind) == len(names):
            return role_colours(kind, declares)
    nd = min(policy.n_hidden, len(names))
    kind = [ActionKind.ACCUMULATE if n == "accumulate" else ActionKind.INSTRUMENT for n in names[:len(names) - nd]]
    return role_colours(kind + [ActionKind.DECLARE] * nd, [-1] * len(kind) + list(range(nd)))


# ---------------------------------------------------------------------------------------------
# 1. the action map


def _map_rectangles(policy: "AlphaVectorPolicy") -> list[tuple[float, float, float, float, int]]:
    """(x0, x1, lo, hi, action) rectangles of the exact regions: per volume the open intervals
    with their action, adjacent intervals of one action merged, then identical (lo, hi, action)
    runs over consecutive volumes merged. Point regions (ties) have no area and are not drawn."""
    cols: list[list[tuple[float, float, int]]] = []
    for x in range(policy.n_volumes):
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


def _volume_axis(ax, n_volumes: int) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.set_xlim(-0.5, n_volumes - 0.5)
    ax.xaxis.set_major_locator(MaxNLocator(nbins=10, steps=[1, 2, 5, 10], integer=True, min_n_ticks=1))
    ax.set_xlabel("volume level x (sample volume in units)")


def _action_map_figure(policy: "AlphaVectorPolicy", model: "Model", traces, title: str) -> "Figure":
    from matplotlib import patheffects
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    if policy.n_volumes != model.n_volumes or len(policy.action_names) != model.n_actions:
        raise InputError(f"the policy ({policy.n_volumes} volume levels, {len(policy.action_names)} actions) "
                         f"does not fit the model ({model.n_volumes} levels, {model.n_actions} actions)")
    traces = list(traces)
    colours = model_colours(model)
    rects = _map_rectangles(policy)
    area = np.zeros(model.n_actions)
    for x0, x1, lo, hi, a in rects:
        area[a] += (x1 - x0) * (hi - lo)
    area /= policy.n_volumes

    fig = _figure(WIDTH, 5.6)
    ax = fig.add_subplot()
    _add_rectangles(ax, rects, colours)
    _volume_axis(ax, policy.n_volumes)
    ax.set_ylim(0.0, 1.0)
    ax.set_ylabel(_plain(f"belief P({model.hidden_states[-1]})"))
    ax.set_title(_plain(title or f"Action map — {model.name}"))
    ax.grid(False)

    handles: list = [Patch(facecolor=colours[a], edgecolor="0.3", linewidth=0.4,
                           label=_plain(f"{model.action_names[a]} ({_pct(area[a])})"))
                     for a in range(model.n_actions) if area[a] > 0]
    halo = {"#000000": "white", "#7a0177": "white"}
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
                              label=_plain(f"trace {i + 1}: {_short(label, 48)} ({len(pts)} steps)")))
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
    The legend lists the actions present with the share of the map's area each covers."""
    with figure_style():
        return svg_text(_action_map_figure(policy, model, traces, title))


# ---------------------------------------------------------------------------------------------
# 2. where two policies differ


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

    fig = _figure(WIDTH, 5.6 if rects else 3.0)
    ax = fig.add_subplot()
    ax.set_facecolor("#fbfbfb")
    _add_rectangles(ax, rects, fill)  # policy B's action as the fill ...
    _add_rectangles(ax, rects, hatch, hatch_only=True)  # ... hatched with policy A's
    _volume_axis(ax, policy_a.n_volumes)
    ax.set_ylim(0.0, 1.0)
    ax.set_ylabel(_plain(f"belief P({model.hidden_states[-1]})"))
    ax.grid(alpha=0.35, lw=0.5)
    head = _plain(title or f"Where the two policies' actions differ — {model.name}")
    if d["fraction"] > 0:
        what = f"actions differ on {_pct(d['fraction'])} of the volume × belief area"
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
                     label=_plain(f"{label[k]} ({_pct(float(area[k]))})")) for k in order[:MAX_PAIRS]]
    if len(order) > MAX_PAIRS:
        rest = float(sum(area[k] for k in order[MAX_PAIRS:]))
        handles.append(Patch(facecolor="none", edgecolor="none",
                             label=f"… {len(order) - MAX_PAIRS} other pairs ({_pct(rest)})"))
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
# 3. alpha vectors


def alpha_vectors_figure(alpha: np.ndarray, actions: np.ndarray, action_names: Sequence[str],
                         colours: Sequence[str], title: str,
                         envelope: tuple[np.ndarray, np.ndarray] | None = None,
                         regions: Sequence[tuple[float, float, int]] = (),
                         xlabel: str = "belief P(biotic)") -> "Figure":
    """Every alpha vector of one volume level as the line b ↦ α0(1−b) + α1·b, coloured by
    action, the upper envelope (the policy's value) in black, and below it a strip of the
    action on each region. `envelope` = (breakpoints, values) draws the envelope exactly;
    without it the envelope is the maximum over 401 beliefs. Shared with `lifedet.plots`."""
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
    fig = _figure(WIDTH, 4.8)
    ax = fig.add_subplot()
    handles = []
    for a in sorted(set(actions.tolist())):
        rows = np.flatnonzero(actions == a)
        segs = np.stack([np.stack([np.zeros(len(rows)), alpha[rows, 0]], 1),
                         np.stack([np.ones(len(rows)), alpha[rows, 1]], 1)], axis=1)
        ax.add_collection(LineCollection(segs, colors=colours[a], linewidths=1.0, alpha=0.9, zorder=2))
        handles.append(Line2D([], [], color=colours[a], lw=1.6,
                              label=_plain(f"{action_names[a]} ({len(rows)} vector{'s' * (len(rows) != 1)})")))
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
    ax.set_xlabel(_plain(xlabel))
    ax.set_ylabel("expected value α·b")
    ax.set_title(_plain(title))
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
    mission = _policy_mission(policy)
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


# ---------------------------------------------------------------------------------------------
# 4. the Bayesian network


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
    fig = _figure(WIDTH, (y1 - y0) * scale + 0.8)  # + title and legend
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
            ax.add_patch(Circle((cx, cy), r, facecolor="#ffe08a", edgecolor="none", zorder=2))
        elif not obs:
            ax.add_patch(Circle((cx, cy), r, facecolor="white", edgecolor="none", zorder=2))
        for k, iname in enumerate(obs):  # one equal wedge per observing instrument
            t0 = 90 + 360 * k / len(obs)
            ax.add_patch(Wedge((cx, cy), r, t0, t0 + 360 / len(obs), facecolor=inst_col[iname],
                               edgecolor="white", lw=0.6, zorder=2))
        ax.add_patch(Circle((cx, cy), r, fill=False, edgecolor="black" if hidden else "0.25",
                            lw=2.4 if hidden else 0.9, zorder=3))
        ax.text(cx, cy, _plain(n), ha="center", va="center", fontsize=9, fontweight="bold", zorder=4,
                bbox={"boxstyle": "round,pad=0.12", "fc": "white", "ec": "none", "alpha": 0.85})
        meaning = textwrap.wrap(_short(node.meaning, 64), width=22, max_lines=3, placeholder=" …") or [" "]
        label = ax.text(cx, cy - r - 0.06, _plain("\n".join(meaning)), ha="center", va="top", fontsize=7.5,
                        linespacing=1.1, zorder=4,
                        bbox={"boxstyle": "square,pad=0.05", "fc": "white", "ec": "none", "alpha": 0.8})
        ax.annotate(f"{node.card} states" + (" · hidden" if hidden else ""), xy=(0.5, 0.0), xycoords=label,
                    xytext=(0, -2), textcoords="offset points", ha="center", va="top", fontsize=6.5,
                    color="0.35", style="italic", zorder=4)
    handles = [Patch(facecolor="#ffe08a", edgecolor="black", lw=1.6,
                     label=_plain(f"hidden node {mission.hidden_node} (never observed)"))]
    handles += [Patch(facecolor=inst_col[i.name], edgecolor="white",
                      label=_plain(_short(f"{i.name}: {', '.join(i.observes)}", 44))) for i in mission.instruments]
    if any(not observers[n] and n != mission.hidden_node for n in mission.nodes):
        handles.append(Patch(facecolor="white", edgecolor="0.25", label="not observed by any instrument"))
    ax.set_title(_plain(f"Bayesian network — {mission.name}: a node's colours are the instruments "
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
# 5. instrument likelihood ratios


def _llr_figure(model: "Model") -> "Figure":
    from lifedet.belief import group_outcomes

    insts = [int(a) for a in model.instruments]
    if model.n_hidden != 2:
        raise InputError("likelihood-ratio figures are drawn for two hidden classes only")
    if not insts:
        raise InputError(f"model '{model.name}' has no instrument")
    c0, c1 = model.hidden_states[0], model.hidden_states[1]
    colours = model_colours(model)
    decl = {int(d): colours[a] for a, d in enumerate(model.declares) if d >= 0}
    col0, col1 = decl.get(0, DECLARE_COLOURS[0]), decl.get(1, DECLARE_COLOURS[1])
    groups = [group_outcomes(model.obs[a]) for a in insts]
    finite = np.concatenate([g.llr[np.isfinite(g.llr)] for g in groups] + [np.zeros(1)])
    m = max(float(np.abs(finite).max()) * 1.04, 1.0)
    nbins = 48
    edges = np.linspace(-m, m, nbins + 1)
    bw = edges[1] - edges[0]
    inf_x = m + 3 * bw  # the certainty bars, beyond the finite range
    ncol = min(3, len(insts))
    nrow = math.ceil(len(insts) / ncol)
    fig = _figure(WIDTH, 2.45 * nrow + 1.0)
    axes = fig.subplots(nrow, ncol, squeeze=False, sharex=True)
    for k, (a, g) in enumerate(zip(insts, groups)):
        ax = axes.flat[k]
        fin = np.isfinite(g.llr)
        h1, _ = np.histogram(g.llr[fin], bins=edges, weights=g.lik[fin, 1])
        h0, _ = np.histogram(g.llr[fin], bins=edges, weights=g.lik[fin, 0])
        ax.stairs(h1, edges, fill=True, color=col1, lw=0)  # one path per class, not one bar per bin
        ax.stairs(-h0, edges, fill=True, color=col0, lw=0)
        p_pos = float(g.lik[g.llr == np.inf, 1].sum())  # proves class 1
        p_neg = float(g.lik[g.llr == -np.inf, 0].sum())  # proves class 0
        for x, h, c in ((inf_x, p_pos, col1), (-inf_x, -p_neg, col0)):
            if h:
                ax.bar([x], [h], width=2 * bw, color=c, hatch="////", edgecolor="white", lw=0)
        ax.axhline(0.0, color="0.2", lw=0.6)
        ax.axvline(0.0, color="0.5", lw=0.5, ls=":")
        top = max(float(h1.max(initial=0)), float(h0.max(initial=0)), p_pos, p_neg, 1e-3) * 1.4  # room for the note
        ax.set_ylim(-top, top)
        ax.yaxis.set_major_formatter(_abs_formatter())
        # mean LLR of the outcomes that prove nothing, given that no proof came
        e1 = float(np.sum(g.llr[fin] * g.lik[fin, 1]) / max(g.lik[fin, 1].sum(), 1e-300))
        e0 = float(np.sum(g.llr[fin] * g.lik[fin, 0]) / max(g.lik[fin, 0].sum(), 1e-300))
        n_out = int(model.obs[a].shape[0])
        ax.set_title(_plain(_short(f"{model.action_names[a]} ({n_out} outcomes, {len(g.llr)} LLR values)", 46)),
                     fontsize=9)
        if np.all(g.llr == 0):
            note = "uninformative: every outcome has LLR 0"
        else:
            note = (f"{c1}: proof {_pct(p_pos)}, else mean LLR {e1:+.2f}\n"
                    f"{c0}: proof {_pct(p_neg)}, else mean LLR {e0:+.2f}")
        ax.text(0.02, 0.97, _plain(_short_lines(note)), transform=ax.transAxes, va="top", ha="left",
                fontsize=6.5, linespacing=1.15,
                bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.8", "alpha": 0.85})
        if k % ncol == 0:
            ax.set_ylabel("P(LLR | class)")
        if k + ncol >= len(insts):  # the lowest panel of its column
            ax.set_xlabel("LLR (nats)")
    for ax in axes.flat[len(insts):]:
        ax.set_axis_off()
    ticks = [t for t in _nice_ticks(m) if abs(t) <= m]
    for ax in axes.flat[:len(insts)]:
        ax.set_xlim(-inf_x - 1.5 * bw, inf_x + 1.5 * bw)
        ax.set_xticks([-inf_x] + ticks + [inf_x])
        ax.set_xticklabels(["−∞"] + [f"{t:g}" for t in ticks] + ["+∞"])
        ax.tick_params(axis="x", labelbottom=True)
    from matplotlib.patches import Patch

    fig.suptitle(_plain(f"What each instrument's outcome says — {model.name}\n"
                        f"LLR of an outcome o = ln P(o | {c1}) − ln P(o | {c0}); hatched bars at ±∞: "
                        f"outcomes that prove the class"), fontsize=9.5)
    fig.legend(handles=[Patch(facecolor=col1, label=_plain(f"if the sample is {c1} (up)")),
                        Patch(facecolor=col0, label=_plain(f"if the sample is {c0} (down)")),
                        Patch(facecolor="0.6", hatch="////", edgecolor="white", label="outcomes that prove the class")],
               loc="outside lower center", ncol=3, frameon=False)
    return fig


def _short_lines(s: str) -> str:
    return "\n".join(_short(line, 48) for line in s.split("\n"))


def _abs_formatter():
    from matplotlib.ticker import FuncFormatter

    return FuncFormatter(lambda v, _pos: f"{abs(v):.2g}")


def _nice_ticks(m: float) -> list[float]:
    """Symmetric ticks on [−m, m] at a 1-2-5 step, about three per side."""
    raw = m / 3
    mag = 10 ** math.floor(math.log10(raw))
    step = next(s * mag for s in (1, 2, 5, 10) if s * mag >= raw)
    n = int(m // step)
    return [float(i * step) for i in range(-n, n + 1)]


def likelihood_ratio_svg(model: "Model") -> str:
    """One panel per instrument: the distribution of its outcome's log-likelihood ratio under
    each class (biotic up, abiotic down), outcomes that prove a class as hatched bars at ±∞,
    a shared LLR axis — a wide, well-separated pair is an informative instrument."""
    with figure_style():
        return svg_text(_llr_figure(model))


# ---------------------------------------------------------------------------------------------
# 6. abstraction statistics


def _abstraction_figure(cells_per_volume: Sequence[int], title: str) -> "Figure":
    cells = np.asarray(list(cells_per_volume), dtype=float)
    if cells.ndim != 1 or np.any(cells < 0) or not np.all(np.isfinite(cells)):
        raise ValueError("cells_per_volume must be a list of non-negative counts")
    fig = _figure(WIDTH, 3.0)
    ax = fig.add_subplot()
    total = int(cells.sum())
    ax.set_title(_plain(title or f"Verifier abstraction: cells per volume level "
                                 f"({total:,} cells over {len(cells)} levels)"))
    if not len(cells):
        ax.set_axis_off()
        ax.text(0.5, 0.5, "no abstraction statistics", transform=ax.transAxes, ha="center", va="center")
        return fig
    x = np.arange(len(cells))
    ax.bar(x, cells, width=0.85 if len(cells) > 1 else 0.5, color="#4a6fa5", lw=0)
    pos = cells[cells > 0]
    if len(pos) and pos.max() / pos.min() > 100:
        ax.set_yscale("log")
    _volume_axis(ax, len(cells))
    ax.set_xlabel("volume level x")
    ax.set_ylabel("cells")
    ax.axhline(float(cells.mean()), color="#d7301f", lw=0.9, ls="--", label=f"mean {cells.mean():,.1f}")
    ax.legend(loc="best", frameon=True, framealpha=0.9)
    ax.grid(axis="y", alpha=0.3, lw=0.5)
    return fig


def abstraction_svg(cells_per_volume: list[int], title: str = "") -> str:
    """Bar chart of the verifier's cells per volume level, the mean dashed (log scale when the
    counts span more than two decades): where the abstraction had to be fine."""
    with figure_style():
        return svg_text(_abstraction_figure(cells_per_volume, title))


# ---------------------------------------------------------------------------------------------
# 7. a robustness study (`lifedet study robustness`, drawn with lifedet.plots' axis drawers)


def study_rates_svg(panels: list[dict], title: str = "") -> str:
    """Histograms of the fixed policy's pooled FNR and FPR over a study's draws, the nominal
    model's value as a vertical line (`lifedet.experiments.study.rate_panels`)."""
    from lifedet import plots

    with figure_style():
        fig = _figure(WIDTH, 3.2)
        for i, panel in enumerate(panels):
            plots.draw_histogram(fig.add_subplot(1, len(panels), i + 1),
                                 {**panel, "title": _plain(panel["title"])})
        if title:
            fig.suptitle(_plain(title))
        return svg_text(fig)


def study_failures_svg(bars: list[dict], title: str = "") -> str:
    """How often each property is violated over a study's draws, with 95 % intervals
    (`lifedet.experiments.study.failure_bars`)."""
    from lifedet import plots

    with figure_style():
        fig = _figure(WIDTH, plots.failure_rates_height(len(bars)))
        plots.draw_failure_rates(fig.add_subplot(), [{**b, "label": _plain(b["label"])} for b in bars],
                                 _plain(title))
        return svg_text(fig)
