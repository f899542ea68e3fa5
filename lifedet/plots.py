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


# ---------------------------------------------------------------------------------------------
# experiment figures: Pareto frontier, action maps, alpha vectors

# paper's action-map legend: declare abiotic red, declare biotic blue, accumulate grey
ACTION_COLOURS = ("#1b9e77", "#d95f02", "#7570b3", "#e7298a", "#66a61e", "#a6761d",
                  "#9e9e9e", "#c0392b", "#2471a3")


def action_colours(n_actions: int) -> list[str]:
    """Colours by the model's action convention (6 instruments, accumulate, declare abiotic,
    declare biotic); other action counts use matplotlib's colour cycle."""
    if n_actions == len(ACTION_COLOURS):
        return list(ACTION_COLOURS)
    return [f"C{i % 10}" for i in range(n_actions)]


def plot_pareto(panels: list[dict], path: str | Path, title: str = "") -> None:
    """FNR (y) against FPR (x), one panel per metric. Each panel: `title`, `xlabel`, `ylabel`,
    `series` (list of {label, x, y, color, marker, frontier: bool}) and `inset` = the bounding
    box (x0, x1, y0, y1) of the low-error points to zoom on, or None; the inset is padded and
    placed in the emptiest corner. Rates are fractions, shown as percentages; NaN points skipped."""
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator, PercentFormatter

    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 5.2), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        pts = [(np.asarray(s["x"], float), np.asarray(s["y"], float)) for s in panel["series"]]
        allx = np.concatenate([x[np.isfinite(x) & np.isfinite(y)] for x, y in pts] + [np.zeros(1)])
        ally = np.concatenate([y[np.isfinite(x) & np.isfinite(y)] for x, y in pts] + [np.zeros(1)])
        xmax, ymax = max(allx.max() * 1.08, 1e-3), max(ally.max() * 1.08, 1e-3)
        targets = [ax]
        box = panel.get("inset")
        if box is not None:
            x0, x1, y0, y1 = box
            px = max(0.15 * (x1 - x0), 0.03 * xmax)
            py = max(0.15 * (y1 - y0), 0.03 * ymax)
            box = (max(0.0, x0 - px), x1 + px, max(0.0, y0 - py), y1 + py)
            ins = ax.inset_axes(_emptiest_corner(allx / xmax, ally / ymax))
            targets.append(ins)
        for target in targets:
            for s, (x, y) in zip(panel["series"], pts):
                ok = np.isfinite(x) & np.isfinite(y)
                target.scatter(x[ok], y[ok], s=16 if target is ax else 12, c=s["color"],
                               marker=s.get("marker", "o"), label=s["label"] if target is ax else None,
                               alpha=0.85, linewidths=0)
                if s.get("frontier") and ok.any():
                    fx, fy = pareto_front(x[ok], y[ok])
                    target.step(fx, fy, where="post", color=s["color"], lw=0.8, alpha=0.7)
            target.xaxis.set_major_formatter(PercentFormatter(1.0, decimals=None))
            target.yaxis.set_major_formatter(PercentFormatter(1.0, decimals=None))
        if box is not None:
            ins.set_xlim(box[0], box[1])
            ins.set_ylim(box[2], box[3])
            ins.xaxis.set_major_locator(MaxNLocator(3))
            ins.yaxis.set_major_locator(MaxNLocator(3))
            ins.tick_params(labelsize=6)
            ins.set_title(panel.get("inset_title", "low-error region"), fontsize=7)
            ax.indicate_inset_zoom(ins, edgecolor="0.4")
        ax.set_xlim(-0.02 * xmax, xmax)  # points at exactly 0 stay visible
        ax.set_ylim(-0.02 * ymax, ymax)
        ax.set_xlabel(panel["xlabel"])
        ax.set_ylabel(panel["ylabel"])
        ax.set_title(panel["title"], fontsize=10)
        ax.grid(alpha=0.3, lw=0.5)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8,
               frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    save(fig, path)
    plt.close(fig)


def _emptiest_corner(x: np.ndarray, y: np.ndarray) -> list[float]:
    """Inset rectangle (axes fractions) in the corner holding the fewest points (x, y in [0, 1])."""
    w = 0.44
    corners = [(0.53, 0.5), (0.1, 0.5), (0.53, 0.1), (0.1, 0.1)]  # UR, UL, LR, LL
    counts = [int(np.sum((x >= cx - 0.02) & (x <= cx + w + 0.02) & (y >= cy - 0.02) & (y <= cy + w + 0.02)))
              for cx, cy in corners]
    cx, cy = corners[int(np.argmin(counts))]
    return [cx, cy, w, w]


def pareto_front(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The non-dominated points (minimise both), sorted by x."""
    order = np.lexsort((y, x))
    fx, fy, best = [], [], np.inf
    for i in order:
        if y[i] < best:
            fx.append(x[i])
            fy.append(y[i])
            best = y[i]
    return np.array(fx), np.array(fy)


def plot_action_maps(maps: list[dict], action_names: tuple[str, ...], path: str | Path) -> None:
    """The action at each (belief, volume), one panel per policy (the paper's action-map figure).
    Each map: `title`, `actions` (n_volumes, n_beliefs) int array, `beliefs` (n_beliefs,)."""
    plt = _pyplot()
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    A = len(action_names)
    cols = action_colours(A)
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


def plot_alpha_vectors(alpha: np.ndarray, actions: np.ndarray, action_names: tuple[str, ...],
                       title: str, path: str | Path) -> None:
    """Every alpha vector of one volume level as a line over the belief, coloured by action,
    with the upper envelope (the policy's value) in black (the paper's alpha-vector figure)."""
    plt = _pyplot()
    alpha = np.asarray(alpha, float)
    b = np.linspace(0.0, 1.0, 401)
    vals = alpha[:, :1] * (1 - b) + alpha[:, 1:2] * b
    cols = action_colours(len(action_names))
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


# ---------------------------------------------------------------------------------------------
# robustness studies and throughput (lifedet.experiments.study, lifedet experiment pareto)


def draw_histogram(ax, panel: dict) -> None:
    """One histogram on `ax`: `title`, `xlabel`, `values` (NaN skipped), `nominal` (a vertical
    line, or None), `percent` (format the x axis as a percentage). An empty panel says so."""
    from matplotlib.ticker import MaxNLocator, PercentFormatter

    v = np.asarray(panel["values"], dtype=float)
    v = v[np.isfinite(v)]
    nom = panel.get("nominal")
    if len(v):
        lo, hi = float(v.min()), float(v.max())
        if nom is not None and np.isfinite(nom):
            lo, hi = min(lo, float(nom)), max(hi, float(nom))
        span = hi - lo
        edges = np.linspace(lo - 0.02 * span, hi + 0.02 * span, 31) if span > 0 else \
            np.linspace(lo - 0.5 * max(abs(lo), 1e-9), hi + 0.5 * max(abs(hi), 1e-9), 31)
        ax.hist(v, bins=edges, color="#2471a3", alpha=0.85, label=f"{len(v)} draws")
    else:
        ax.text(0.5, 0.5, "no defined values", ha="center", va="center", transform=ax.transAxes)
    if nom is not None and np.isfinite(nom):
        ax.axvline(float(nom), color="#c0392b", lw=1.4, label="nominal model")
    if panel.get("percent"):
        ax.xaxis.set_major_formatter(PercentFormatter(1.0, decimals=None))
    ax.set_xlabel(panel["xlabel"])
    ax.set_ylabel("draws")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_title(panel["title"], fontsize=10)
    ax.grid(alpha=0.3, lw=0.5)
    if len(v) or nom is not None:
        ax.legend(fontsize=8, frameon=False)


def plot_histograms(panels: list[dict], path: str | Path, title: str = "") -> None:
    """One histogram per panel (`draw_histogram`), side by side."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(5.6 * len(panels), 4.0), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        draw_histogram(ax, panel)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    save(fig, path)
    plt.close(fig)


def failure_rates_height(n_bars: int) -> float:
    """Figure height (inches) that gives every bar of `draw_failure_rates` a readable row."""
    return 0.8 + 0.32 * max(n_bars, 1)


def draw_failure_rates(ax, bars: list[dict], title: str = "") -> None:
    """Per property (one horizontal bar each, in the given order): `label`, `rate` (fraction
    of draws where it is violated), `lo`/`hi` (its 95 % interval) and `nominal_violated`
    (the nominal model already violates it: drawn hatched and grey)."""
    from matplotlib.patches import Patch
    from matplotlib.ticker import PercentFormatter

    y = np.arange(len(bars))[::-1]
    for yi, b in zip(y, bars):
        nominal = bool(b.get("nominal_violated"))
        ax.barh(yi, b["rate"], color="#9e9e9e" if nominal else "#c0392b", hatch="//" if nominal else None,
                edgecolor="white", height=0.7)
        ax.errorbar([b["rate"]], [yi], xerr=[[max(b["rate"] - b["lo"], 0.0)], [max(b["hi"] - b["rate"], 0.0)]], fmt="none",
                    ecolor="black", capsize=3, lw=0.9)
    ax.set_yticks(y)
    ax.set_yticklabels([b["label"] for b in bars], fontsize=8)
    ax.set_xlim(0, 1.02)
    ax.xaxis.set_major_formatter(PercentFormatter(1.0, decimals=None))
    ax.set_xlabel("draws in which the property is VIOLATED (95 % Wilson interval)")
    ax.grid(axis="x", alpha=0.3, lw=0.5)
    ax.legend(handles=[Patch(color="#c0392b", label="holds for the nominal model"),
                       Patch(facecolor="#9e9e9e", hatch="//", edgecolor="white",
                             label="violated by the nominal model already")],
              fontsize=7, frameon=False, loc="lower right")
    if title:
        ax.set_title(title, fontsize=10)


def plot_failure_rates(bars: list[dict], path: str | Path, title: str = "") -> None:
    """`draw_failure_rates` as a figure file."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8.0, failure_rates_height(len(bars))))
    draw_failure_rates(ax, bars, title)
    fig.tight_layout()
    save(fig, path)
    plt.close(fig)


def plot_throughput(panels: list[dict], path: str | Path, title: str = "") -> None:
    """Error against throughput, one panel per throughput measure: `title`, `xlabel`,
    `ylabel`, `series` (list of {label, x, y, color, marker}) and `front` = (x, y) of the
    non-dominated points over every series (ringed and joined). Rates are fractions (the y axis
    is a percentage); NaN points are skipped."""
    plt = _pyplot()
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 5.0), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        for s in panel["series"]:
            x, yv = np.asarray(s["x"], float), np.asarray(s["y"], float)
            ok = np.isfinite(x) & np.isfinite(yv)
            ax.scatter(x[ok], yv[ok], s=16, c=s["color"], marker=s.get("marker", "o"), label=s["label"],
                       alpha=0.85, linewidths=0)
        fx, fy = (np.asarray(v, float) for v in panel["front"])
        if len(fx):
            order = np.argsort(fx, kind="stable")
            ax.plot(fx[order], fy[order], color="black", lw=0.8, alpha=0.7)
            ax.scatter(fx, fy, s=70, facecolors="none", edgecolors="black", linewidths=1.0,
                       label="non-dominated")
        # errors span 0 to 100 % and the interesting ones are below 1 %: linear below 0.1 %,
        # logarithmic above, so zero-error settings and the policies' 0.5 % both stay visible
        ax.set_yscale("symlog", linthresh=1e-3, linscale=0.6)
        ax.set_ylim(-2e-4, None)
        ax.yaxis.set_major_locator(FixedLocator([0.0, 1e-3, 1e-2, 1e-1, 1.0, 2.0]))
        ax.yaxis.set_minor_locator(NullLocator())
        ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: "0" if v == 0 else f"{100 * v:g} %"))
        ax.set_xlabel(panel["xlabel"])
        ax.set_ylabel(panel["ylabel"] + " (log scale above 0.1 %)")
        ax.set_title(panel["title"], fontsize=10)
        ax.grid(alpha=0.3, lw=0.5)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    save(fig, path)
    plt.close(fig)
