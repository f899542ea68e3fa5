"""The report's figures: embeddable SVG text, byte-identical across calls and processes, exact
where they claim to be (action-map legend, policy diff), escaped where the text comes from a
mission file."""
from __future__ import annotations

import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from lifedet import figures as F
from lifedet import mission as M
from lifedet.errors import InputError
from lifedet.figures import actions, colours, style
from lifedet.figures.svg import pct


def check_svg(svg: str) -> ET.Element:
    """Embeddable: one <svg> element, no prolog, scales to its container, well-formed XML."""
    assert isinstance(svg, str)
    assert svg.startswith("<svg")
    assert "<?xml" not in svg and "<!DOCTYPE" not in svg and "<metadata" not in svg
    root = ET.fromstring(svg)
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert root.attrib["width"] == "100%" and "height" not in root.attrib
    assert len(root.attrib["viewBox"].split()) == 4
    return root


def texts(svg: str) -> list[str]:
    root = ET.fromstring(svg)
    return ["".join(t.itertext()) for t in root.iter("{http://www.w3.org/2000/svg}text")]


@pytest.fixture(scope="module")
def tiger_policy(tiger_mission, tiger_model):
    from lifedet import solvers

    sol = solvers.run(tiger_model, "sarsop", precision=1e-4, timeout=60)
    return sol.to_policy(tiger_model, tiger_mission)


def present_actions(policy) -> set[int]:
    """Actions with an open interval (area) somewhere: what the map draws."""
    return {int(policy.action[row]) for x in range(policy.n_volumes)
            for lo, hi, row, _ in policy.regions.volume(x) if hi > lo}


# ---------------------------------------------------------------------------------------------
# action map


def test_action_map_svg_is_embeddable_deterministic_and_lists_the_actions_present(solved_072):
    _, model, _, policy = solved_072
    traces = [("resets at the prior", [(0, 0.5), (3, 0.5), (25, 0.5)]), ("second", [(10, 0.9), (8, 0.97)])]
    svg = F.action_map_svg(policy, model, traces, title="λ = 0.72")
    check_svg(svg)
    assert F.action_map_svg(policy, model, traces, title="λ = 0.72") == svg
    present = present_actions(policy)
    assert 2 <= len(present) < model.n_actions  # the test means something: some action is absent
    with style.figure_style():
        fig = actions._action_map_figure(policy, model, traces, "")
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    action_entries = [lab for lab in labels if lab.split(" (")[0] in model.action_names]
    assert sorted(lab.split(" (")[0] for lab in action_entries) == sorted(model.action_names[a] for a in present)
    shown = " ".join(texts(svg))
    for a in range(model.n_actions):
        assert (f"{model.action_names[a]} (" in shown) == (a in present)
    assert "trace 1: resets at the prior (3 steps)" in shown and "trace 2: second (2 steps)" in shown


def test_action_map_area_shares_add_up(solved_072):
    """The rectangles are the exact regions: their areas cover the map once."""
    _, _, _, policy = solved_072
    rects = actions._map_rectangles(policy)
    area = sum((x1 - x0) * (hi - lo) for x0, x1, lo, hi, _ in rects)
    assert area == pytest.approx(policy.n_volumes, rel=1e-12)
    # every rectangle's action is the policy's action inside it
    x = np.array([round((x0 + x1) / 2) for x0, x1, *_ in rects])  # a volume inside the rectangle
    b = np.array([(lo + hi) / 2 for _, _, lo, hi, _ in rects])
    assert np.array_equal(policy.regions.actions(x, b), [r[-1] for r in rects])


def test_action_map_of_tiger(tiger_policy, tiger_model):
    svg = F.action_map_svg(tiger_policy, tiger_model, [("listen twice", [(0, 0.5), (0, 0.85), (0, 0.97)])])
    check_svg(svg)
    assert "listen (" in " ".join(texts(svg))


# ---------------------------------------------------------------------------------------------
# policy diff


def test_diff_of_a_policy_with_itself_says_nothing_differs(solved_072):
    mission, model, _, policy = solved_072
    svg = F.action_diff_svg(policy, policy, model)
    check_svg(svg)
    assert F.action_diff(policy, policy)["fraction"] == 0.0
    assert "the two policies choose the same action everywhere" in " ".join(texts(svg))


def test_diff_of_the_two_default_policies(solved_072, solved_0935):
    _, model, _, pa = solved_072
    _, _, _, pb = solved_0935
    d = F.action_diff(pa, pb)
    assert 0.0 < d["fraction"] < 1.0
    # the exact area against a Monte Carlo estimate over volume × belief
    rng = np.random.default_rng(0)
    n = 40_000
    x = rng.integers(0, pa.n_volumes, n)
    b = rng.random(n)
    names_a, names_b = np.asarray(pa.action_names), np.asarray(pb.action_names)
    mc = np.mean(names_a[pa.regions.actions(x, b)] != names_b[pb.regions.actions(x, b)])
    assert d["fraction"] == pytest.approx(mc, abs=0.01)
    svg = F.action_diff_svg(pa, pb, model, title="0.72 vs 0.935")
    check_svg(svg)
    assert F.action_diff_svg(pa, pb, model, title="0.72 vs 0.935") == svg
    assert f"actions differ on {pct(d['fraction'])}" in " ".join(texts(svg))


def test_diff_needs_the_same_volume_levels(solved_072, tiger_policy):
    _, model, _, policy = solved_072
    with pytest.raises(ValueError, match="volume levels"):
        F.action_diff_svg(policy, tiger_policy, model)


# ---------------------------------------------------------------------------------------------
# alpha vectors, likelihood ratios, abstraction


def test_alpha_vectors(solved_0935, tiger_policy):
    _, _, _, policy = solved_0935
    svg = F.alpha_vectors_svg(policy, 10)
    check_svg(svg)
    assert F.alpha_vectors_svg(policy, 10) == svg
    shown = " ".join(texts(svg))
    n = int(policy.start[11] - policy.start[10])
    assert f"Alpha vectors at volume level 10 ({n} vectors)" in shown and "P(biotic)" in shown
    check_svg(F.alpha_vectors_svg(tiger_policy, 0, title="Tiger"))
    for bad in (-1, policy.n_volumes, 2.5):
        with pytest.raises(InputError):
            F.alpha_vectors_svg(policy, bad)


def test_colours_agree_between_model_and_policy(solved_072, tiger_policy, tiger_model):
    _, model, _, policy = solved_072
    assert F.policy_colours(policy, colours.policy_mission(policy)) == F.model_colours(model)
    assert F.policy_colours(policy) == F.model_colours(model)  # the convention alone
    assert F.policy_colours(tiger_policy, colours.policy_mission(tiger_policy)) == F.model_colours(tiger_model)


def test_likelihood_ratios(default_model, tiger_model):
    svg = F.likelihood_ratio_svg(default_model)
    check_svg(svg)
    shown = " ".join(texts(svg))
    for a in default_model.instruments:
        assert default_model.action_names[a] in shown
    tiger = F.likelihood_ratio_svg(tiger_model)
    check_svg(tiger)
    assert F.likelihood_ratio_svg(tiger_model) == tiger


def test_abstraction():
    svg = F.abstraction_svg([5, 12, 40, 3], title="cells")
    check_svg(svg)
    assert F.abstraction_svg([5, 12, 40, 3], title="cells") == svg
    log = F.abstraction_svg([1, 10_000])  # counts over four decades: log scale
    check_svg(log)
    assert "no abstraction statistics" in " ".join(texts(F.abstraction_svg([])))
    with pytest.raises(ValueError):
        F.abstraction_svg([1, -2])
    # matplotlib numbers its ids per figure (`figure_1`, ...): prefixed, two figures in one HTML
    # page never collide, and every reference follows its figure's prefix
    ids = [set(re.findall(r' id="([^"]+)"', s)) for s in (svg, log)]
    assert ids[0] and ids[1] and not ids[0] & ids[1]
    for one, own in zip((svg, log), ids):
        refs = set(re.findall(r'url\(#([^)]+)\)', one)) | set(re.findall(r'href="#([^"]+)"', one))
        assert refs and refs <= own


# ---------------------------------------------------------------------------------------------
# the network, escaping


def test_network(default_mission, tiger_mission):
    svg = F.network_svg(default_mission)
    check_svg(svg)
    assert F.network_svg(default_mission) == svg
    shown = " ".join(texts(svg))
    for name in default_mission.nodes:
        assert name in shown
    for inst in default_mission.instruments:
        assert inst.name in shown
    with pytest.raises(InputError, match="no Bayesian network"):
        F.network_svg(tiger_mission)


def test_network_layout_is_layered_from_the_hidden_node(default_mission):
    pos = F.network_layout(default_mission)
    top = max(y for _, y in pos.values())
    assert pos[default_mission.hidden_node][1] == top
    for name, node in default_mission.nodes.items():  # every edge points down
        for p in node.parents:
            assert pos[p][1] > pos[name][1]


def test_mission_text_is_escaped(default_mission):
    text = default_mission.text.replace('meaning = "polyelectrolyte presence"',
                                        'meaning = "<script>alert(1)</script>"', 1)
    text = text.replace('meaning = "pH"', 'meaning = "costs $5 & $6 \\"quoted\\""', 1)
    text = text.replace('name = "Nanopore"', 'name = "Nano<script>&\\"x"', 1)
    assert text != default_mission.text
    mission = M.loads(text, source="<evil>")
    svg = F.network_svg(mission)
    check_svg(svg)
    assert "<script" not in svg.lower()
    assert "&lt;script&gt;alert(1)" in svg and "Nano&lt;script&gt;&amp;" in svg
    assert "costs $5 &amp; $6" in svg  # shown as written, not parsed as mathtext


def test_identical_bytes_in_a_fresh_process():
    """Nothing in the output depends on the process (hash salt, dates, object ids)."""
    code = "import sys; from lifedet import figures as F; sys.stdout.write(F.abstraction_svg([3, 1, 4, 1, 5]))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, check=True).stdout
    assert out.decode("utf-8") == F.abstraction_svg([3, 1, 4, 1, 5])
