"""The experiments' trade-off figures (`lifedet experiment pareto`): FNR against FPR (the
Pareto frontier of the λ sweep beside the ConOps grid) and error against throughput. The
series' colours (one per method) come from the caller."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lifedet.figures.files import save
from lifedet.figures.style import pyplot


def plot_pareto(panels: list[dict], path: str | Path, title: str = "") -> None:
    """FNR (y) against FPR (x), one panel per metric. Each panel: `title`, `xlabel`, `ylabel`,
    `series` (list of {label, x, y, color, marker, frontier: bool}) and `inset` = the bounding
    box (x0, x1, y0, y1) of the low-error points to zoom on, or None; the inset is padded and
    placed in the emptiest corner. Rates are fractions, shown as percentages; NaN points skipped."""
    plt = pyplot()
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


def plot_throughput(panels: list[dict], path: str | Path, title: str = "") -> None:
    """Error against throughput, one panel per throughput measure: `title`, `xlabel`,
    `ylabel`, `series` (list of {label, x, y, color, marker}) and `front` = (x, y) of the
    non-dominated points over every series (ringed and joined). Rates are fractions (the y axis
    is a percentage); NaN points are skipped."""
    plt = pyplot()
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
