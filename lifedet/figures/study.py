"""A robustness study's panels (`lifedet study robustness`): the fixed policy's error rates
over the draws (histograms, the nominal model's value marked) and how often each property
fails. The axis drawers are shared by the study's figure files and the report's section."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lifedet.figures.colours import ALREADY_VIOLATED_COLOUR, DRAWS_COLOUR, NOMINAL_COLOUR, VIOLATED_COLOUR
from lifedet.figures.files import save
from lifedet.figures.style import WIDTH, figure_style, pyplot
from lifedet.figures.svg import new_figure, plain, svg_text

# ---------------------------------------------------------------------------------------------
# axis drawers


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
        ax.hist(v, bins=edges, color=DRAWS_COLOUR, alpha=0.85, label=f"{len(v)} draws")
    else:
        ax.text(0.5, 0.5, "no defined values", ha="center", va="center", transform=ax.transAxes)
    if nom is not None and np.isfinite(nom):
        ax.axvline(float(nom), color=NOMINAL_COLOUR, lw=1.4, label="nominal model")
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
    plt = pyplot()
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
        ax.barh(yi, b["rate"], color=ALREADY_VIOLATED_COLOUR if nominal else VIOLATED_COLOUR, hatch="//" if nominal else None,
                edgecolor="white", height=0.7)
        ax.errorbar([b["rate"]], [yi], xerr=[[max(b["rate"] - b["lo"], 0.0)], [max(b["hi"] - b["rate"], 0.0)]], fmt="none",
                    ecolor="black", capsize=3, lw=0.9)
    ax.set_yticks(y)
    ax.set_yticklabels([b["label"] for b in bars], fontsize=8)
    ax.set_xlim(0, 1.02)
    ax.xaxis.set_major_formatter(PercentFormatter(1.0, decimals=None))
    ax.set_xlabel("draws in which the property is VIOLATED (95 % Wilson interval)")
    ax.grid(axis="x", alpha=0.3, lw=0.5)
    ax.legend(handles=[Patch(color=VIOLATED_COLOUR, label="holds for the nominal model"),
                       Patch(facecolor=ALREADY_VIOLATED_COLOUR, hatch="//", edgecolor="white",
                             label="violated by the nominal model already")],
              fontsize=7, frameon=False, loc="lower right")
    if title:
        ax.set_title(title, fontsize=10)


def plot_failure_rates(bars: list[dict], path: str | Path, title: str = "") -> None:
    """`draw_failure_rates` as a figure file."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8.0, failure_rates_height(len(bars))))
    draw_failure_rates(ax, bars, title)
    fig.tight_layout()
    save(fig, path)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# the report's section (inline SVG)


def study_rates_svg(panels: list[dict], title: str = "") -> str:
    """Histograms of the fixed policy's pooled FNR and FPR over a study's draws, the nominal
    model's value as a vertical line (`lifedet.experiments.study.rate_panels`)."""
    with figure_style():
        fig = new_figure(WIDTH, 3.2)
        for i, panel in enumerate(panels):
            draw_histogram(fig.add_subplot(1, len(panels), i + 1),
                                 {**panel, "title": plain(panel["title"])})
        if title:
            fig.suptitle(plain(title))
        return svg_text(fig)


def study_failures_svg(bars: list[dict], title: str = "") -> str:
    """How often each property is violated over a study's draws, with 95 % intervals
    (`lifedet.experiments.study.failure_bars`)."""
    with figure_style():
        fig = new_figure(WIDTH, failure_rates_height(len(bars)))
        draw_failure_rates(fig.add_subplot(), [{**b, "label": plain(b["label"])} for b in bars],
                                 plain(title))
        return svg_text(fig)
