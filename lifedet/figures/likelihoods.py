"""What each instrument's outcome says (the report): the distribution of its log-likelihood
ratio under each hidden class, each class in the colour of declaring it
(`lifedet.figures.colours.class_colour`)."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from lifedet.errors import InputError
from lifedet.figures.colours import class_colour
from lifedet.figures.style import WIDTH, figure_style
from lifedet.figures.svg import new_figure, pct, plain, short, svg_text

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from lifedet.model import Model


def _llr_figure(model: "Model") -> "Figure":
    from lifedet.belief import group_outcomes

    insts = [int(a) for a in model.instruments]
    if model.n_hidden != 2:
        raise InputError("likelihood-ratio figures are drawn for two hidden classes only")
    if not insts:
        raise InputError(f"model '{model.name}' has no instrument")
    c0, c1 = model.hidden_states[0], model.hidden_states[1]
    col0, col1 = class_colour(0), class_colour(1)
    groups = [group_outcomes(model.obs[a]) for a in insts]
    finite = np.concatenate([g.llr[np.isfinite(g.llr)] for g in groups] + [np.zeros(1)])
    m = max(float(np.abs(finite).max()) * 1.04, 1.0)
    nbins = 48
    edges = np.linspace(-m, m, nbins + 1)
    bw = edges[1] - edges[0]
    inf_x = m + 3 * bw  # the certainty bars, beyond the finite range
    ncol = min(3, len(insts))
    nrow = math.ceil(len(insts) / ncol)
    fig = new_figure(WIDTH, 2.45 * nrow + 1.0)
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
        ax.set_title(plain(short(f"{model.action_names[a]} ({n_out} outcomes, {len(g.llr)} LLR values)", 46)),
                     fontsize=9)
        if np.all(g.llr == 0):
            note = "uninformative: every outcome has LLR 0"
        else:
            note = (f"{c1}: proof {pct(p_pos)}, else mean LLR {e1:+.2f}\n"
                    f"{c0}: proof {pct(p_neg)}, else mean LLR {e0:+.2f}")
        ax.text(0.02, 0.97, plain(_short_lines(note)), transform=ax.transAxes, va="top", ha="left",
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

    fig.suptitle(plain(f"What each instrument's outcome says — {model.name}\n"
                        f"LLR of an outcome o = ln P(o | {c1}) − ln P(o | {c0}); hatched bars at ±∞: "
                        f"outcomes that prove the class"), fontsize=9.5)
    fig.legend(handles=[Patch(facecolor=col1, label=plain(f"if the sample is {c1} (up)")),
                        Patch(facecolor=col0, label=plain(f"if the sample is {c0} (down)")),
                        Patch(facecolor="0.6", hatch="////", edgecolor="white", label="outcomes that prove the class")],
               loc="outside lower center", ncol=3, frameon=False)
    return fig


def _short_lines(s: str) -> str:
    return "\n".join(short(line, 48) for line in s.split("\n"))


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
