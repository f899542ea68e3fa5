"""One colour scheme: every figure draws an action (and a hidden class) in the same colour —
the report's action map and alpha vectors, the experiments' action maps and alpha vectors,
the likelihood ratios and the CPD plot — read back from the SVG each one writes, by name."""
from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from lifedet import figures as F
from lifedet.figures.colours import ACCUMULATE_COLOUR, DECLARE_COLOURS, INSTRUMENT_COLOURS

SVG = "{http://www.w3.org/2000/svg}"
_COLOUR = re.compile(r"(fill|stroke):\s*(#[0-9a-f]{6})")


def legend_colours(svg: str) -> dict[str, str]:
    """{legend label: colour of its key} of the figure's first legend: the label with an
    `aN ` prefix and a ` (…)` suffix removed; the key's fill (a patch) or stroke (a line)."""
    root = ET.fromstring(svg)
    legend = next(g for g in root.iter(SVG + "g") if re.search(r"legend_\d+$", g.get("id", "")))
    out, key = {}, None
    for child in legend:
        text = "".join(t.text or "" for t in child.iter(SVG + "text")).strip()
        if text:
            if key is not None:
                out[re.sub(r"^a\d+ | \(.*\)$", "", text)] = key
            key = None
            continue
        styles = [dict(_COLOUR.findall(e.get("style", ""))) for e in child.iter() if e.get("style")]
        keys = [s.get("fill") or s.get("stroke") for s in styles if s.get("fill") or s.get("stroke")]
        key = keys[-1] if keys else None  # a line with a halo: the line is drawn last
    return out


def test_the_legend_reader_reads_a_known_figure(tmp_path):
    """The reader itself: a figure drawn with chosen colours gives them back by name."""
    names = ("one", "two", "three")
    maps = [{"title": "t", "actions": np.array([[0, 1, 2]]), "beliefs": np.array([0.0, 0.5, 1.0])}]
    F.plot_action_maps(maps, names, ["#123456", "#abcdef", "#0f0f0f"], tmp_path / "m.svg")
    assert legend_colours((tmp_path / "m.svg").read_text()) == {"one": "#123456", "two": "#abcdef",
                                                                 "three": "#0f0f0f"}


def test_every_figure_draws_each_action_in_one_colour(solved_072, tmp_path):
    mission, model, _, policy = solved_072
    names = model.action_names
    colours = F.policy_colours(policy, mission)
    everywhere: dict[str, dict[str, str]] = {}  # figure -> {name: colour}

    def actions(legend: dict[str, str]) -> dict[str, str]:  # the envelope and traces aside
        return {k: v for k, v in legend.items() if k in names}

    everywhere["report action map"] = legend_colours(F.action_map_svg(policy, model))
    everywhere["report alpha vectors"] = actions(legend_colours(F.alpha_vectors_svg(policy, 10)))
    # the experiments' panels, on a grid that shows every action (so the legend lists them all)
    every = np.tile(np.arange(model.n_actions), (3, 1))
    F.plot_action_maps([{"title": "all", "actions": every, "beliefs": np.linspace(0, 1, model.n_actions)}],
                       policy.action_names, colours, tmp_path / "maps.svg")
    everywhere["experiment action maps"] = legend_colours((tmp_path / "maps.svg").read_text())
    s, e = policy.start[10], policy.start[11]
    F.plot_alpha_vectors(policy.alpha[s:e], policy.action[s:e], policy.action_names, colours, "t",
                         tmp_path / "alpha.svg")
    everywhere["experiment alpha vectors"] = actions(legend_colours((tmp_path / "alpha.svg").read_text()))
    # a hidden class in the colour of the action declaring it: likelihood ratios and CPDs
    declares = {model.hidden_states[int(d)]: names[a] for a, d in enumerate(model.declares) if d >= 0}
    llr = legend_colours(F.likelihood_ratio_svg(model))
    everywhere["likelihood ratios"] = {declares[m.group(1)]: c for k, c in llr.items()
                                       if (m := re.match(r"if the sample is (\w+)", k))}
    F.plot_cpds(mission, tmp_path / "cpds.svg")
    root = ET.fromstring((tmp_path / "cpds.svg").read_text())
    o1 = next(g for g in root.iter(SVG + "g") if "o1 | sL" in "".join(g.itertext()) and g.get("id", "").startswith("axes"))
    cpd = legend_colours(ET.tostring(o1, encoding="unicode"))
    everywhere["CPD o1 | sL"] = {declares[k.split("=")[1]]: c for k, c in cpd.items()}

    assert set(everywhere["experiment action maps"]) == set(names)
    assert len(set(everywhere["experiment action maps"].values())) == len(names)  # one colour per action
    for figure, seen in everywhere.items():
        assert seen, figure
        for name, colour in seen.items():
            assert colour == everywhere["experiment action maps"][name], (figure, name)
    assert everywhere["report action map"].keys() < set(names)  # the report shows the actions present
    assert everywhere["likelihood ratios"].keys() == everywhere["CPD o1 | sL"].keys() == set(declares.values())


def test_the_scheme_is_the_reports_by_role(default_model, tiger_model):
    """Instruments in blues and greens in mission order, accumulate grey, declare-abiotic
    orange, declare-biotic red; the convention alone (no mission) gives the same."""
    c = dict(zip(default_model.action_names, F.model_colours(default_model)))
    assert [c[default_model.action_names[a]] for a in default_model.instruments] == \
        list(INSTRUMENT_COLOURS[:len(default_model.instruments)])
    assert c["accumulate"] == ACCUMULATE_COLOUR
    assert (c["declare-abiotic"], c["declare-biotic"]) == DECLARE_COLOURS[:2] == ("#fd8d3c", "#d7301f")
    assert F.class_colour(0) == c["declare-abiotic"] and F.class_colour(1) == c["declare-biotic"]
    tiger = F.model_colours(tiger_model)
    assert len(set(tiger)) == len(tiger) == tiger_model.n_actions


def test_cpd_rows_given_an_observed_node_use_no_action_colour(default_mission):
    from lifedet.figures.network import cpd_colours

    action_palette = set(INSTRUMENT_COLOURS) | {ACCUMULATE_COLOUR} | set(DECLARE_COLOURS)
    for node in default_mission.nodes.values():
        cols = cpd_colours(default_mission, node)
        if node.parents == (default_mission.hidden_node,):
            assert cols == [F.class_colour(k) for k in range(len(default_mission.hidden_states))]
        else:
            assert not set(cols) & action_palette, node.name


def test_no_figure_module_names_a_colour_outside_the_scheme():
    """Every hex colour of the package is defined in `colours.py`: one place to read the scheme."""
    pkg = Path(F.__file__).parent
    stray = {p.name: re.findall(r"#[0-9a-fA-F]{6}\b", p.read_text(encoding="utf-8"))
             for p in pkg.glob("*.py") if p.name != "colours.py"}
    assert not {k: v for k, v in stray.items() if v}
