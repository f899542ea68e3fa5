"""The one colour scheme of every lifedet figure, so that a reader comparing two figures (the
validation report, `lifedet experiment`, `lifedet model --plot-cpds`, two reports) reads one
legend.

Colours are fixed per action *role*: instruments in blues and greens (mission order),
accumulate grey, declare-abiotic (class 0) orange, declare-biotic (class 1) red. A hidden
class is drawn in the colour of declaring it (the likelihood ratios, the CPDs given the hidden
node); the instrument colours are also used in the network figure, so "HRMS" is the same blue
on the action map and on the network, and the policy diff fills a cell with policy B's action
colour hatched with policy A's. Series that are neither an action nor a class (a CPD row given
an observed node) use `NEUTRAL_COLOURS`, outside the action palette.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from lifedet.errors import InputError
from lifedet.model import ActionKind

if TYPE_CHECKING:  # pragma: no cover
    from lifedet.mission import Mission
    from lifedet.model import Model
    from lifedet.policy import AlphaVectorPolicy

INSTRUMENT_COLOURS = ("#08519c", "#3182bd", "#6baed6", "#006d2c", "#31a354", "#74c476",
                      "#54278f", "#9e9ac8", "#01665e", "#5ab4ac")
ACCUMULATE_COLOUR = "#bdbdbd"
DECLARE_COLOURS = ("#fd8d3c", "#d7301f", "#8c510a", "#c51b7d", "#762a83")  # by declared class
TRACE_COLOURS = ("#000000", "#ffffff", "#7a0177", "#ffff33", "#00e5ff")
DARK_TRACES = ("#000000", "#7a0177")  # traces drawn with a white halo (the others: black)
OTHER_PAIRS_COLOUR = "#666666"  # an action the model does not name
NEUTRAL_COLOURS = ("#7d3c98", "#17a589", "#b7950b", "#5d6d7e")  # neither an action nor a class


def role_colours(kind: Sequence[int] | np.ndarray, declares: Sequence[int] | np.ndarray) -> list[str]:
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


def class_colour(k: int) -> str:
    """Hidden class k in the colour of the action that declares it (`role_colours`)."""
    return DECLARE_COLOURS[int(k) % len(DECLARE_COLOURS)]


def model_colours(model: "Model") -> list[str]:
    return role_colours(model.kind, model.declares)


def policy_mission(policy: "AlphaVectorPolicy") -> "Mission | None":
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


# colours that mean no action or class, named here so the whole scheme reads in one place
DRAWS_COLOUR = "#2471a3"  # a study's histogram of the draws
NOMINAL_COLOUR = "#c0392b"  # the nominal model's value on a study's histogram
VIOLATED_COLOUR = "#c0392b"  # a property violated in some draws (holds for the nominal model)
ALREADY_VIOLATED_COLOUR = "#9e9e9e"  # a property the nominal model already violates (hatched)
CELLS_COLOUR, MEAN_COLOUR = "#4a6fa5", "#d7301f"  # the abstraction's cells per volume, their mean
HIDDEN_NODE_COLOUR = "#ffe08a"  # the network's hidden node (never observed)
DIFF_BACKGROUND = "#fbfbfb"  # the policy diff where the two policies agree
