"""The verifier does not trust flight rules (issue 20): a rule-compliant policy is verified from
its regions like any other, passes the confidence and evidence properties in every scope, its
executor is proved equal; a file whose validity intervals are edited to let a declaration act
below the threshold is caught."""
from __future__ import annotations

import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from lifedet import mission as M
from lifedet import solvers
from lifedet.model import build_model
from lifedet.policy import AlphaVectorPolicy, in_memory
from verify.run import verify_policy
from verify.specs import open_specs

SPECS = """
[[property]]
id = "confidence-{scope}"
kind = "declaration_confidence"
scope = "{scope}"
min_posterior = {{ biotic = 0.95, abiotic = 0.95 }}
paired_with = "within"
"""
# (in scope all the wrong-declaration probability reaches 1 − 0.95 = 0.05 exactly at the
# threshold belief: a limit the cells around the breakpoint cannot separate, INCONCLUSIVE)
EVIDENCE = """
[[property]]
id = "misclassification-{scope}"
kind = "misclassification_bound"
scope = "{scope}"
epsilon = 0.05
paired_with = "within"

[[property]]
id = "evidence-{scope}"
kind = "evidence_before_declaration"
scope = "{scope}"
min_outcomes = 1
paired_with = "within"
"""
WITHIN = """
[[property]]
id = "within"
kind = "declares_within"
scope = "resets"
steps = 200
probability = 0.5
"""
RULES = """
[rules]
min_outcomes_before_declaration = 1

[rules.declare-biotic]
min_posterior = 0.95

[rules.declare-abiotic]
min_posterior = 0.95
"""


@pytest.fixture(scope="module")
def ruled(tiny_mission):
    mission = M.loads(tiny_mission.text.rstrip() + "\n" + RULES, source="<tiny with rules>")
    model = build_model(mission)
    policy = solvers.run(model, precision=1e-6, timeout=60).to_policy(model, mission)
    return mission, model, policy


def _specs(tmp_path):
    text = "".join(SPECS.format(scope=s) for s in ("reachable", "resets", "all"))
    text += "".join(EVIDENCE.format(scope=s) for s in ("reachable", "resets")) + WITHIN
    p = tmp_path / "specs.toml"
    p.write_text(text)
    return open_specs(p)


def test_a_rule_compliant_policy_passes_confidence_and_evidence_in_every_scope(ruled, tmp_path):
    mission, model, policy = ruled
    rep = verify_policy(in_memory(policy, mission, model, "<ruled>"), _specs(tmp_path))
    status = {r.prop.id: r.verdict.status.name for r in rep.rows}
    assert all(v == "PROVED" for v in status.values()), status
    assert rep.exit_code == 0


@pytest.fixture(scope="module")
def counted(tiny_mission):
    """k = 2: a policy whose state carries the outcome counter."""
    two = M.loads(tiny_mission.text.rstrip() + "\n" + RULES.replace("= 1", "= 2"), source="<tiny, k = 2>")
    model = build_model(two)
    assert model.space.n_count == 3
    return two, model, solvers.run(model, precision=1e-6, timeout=120).to_policy(model, two)


def test_a_policy_planned_with_the_counter_in_its_state_passes_evidence_of_two_outcomes(ruled, counted, tmp_path):
    """k = 2: the model's state carries the counter (`lifedet.rules.counter_in_state`); the
    verifier tracks its own counter over the regions and proves two outcomes before every
    declaration in both loop scopes, where the k = 1 policy of the same thresholds is caught
    declaring after one (its trace replayed on the concrete loop)."""
    two, model, policy = counted
    text = "".join(EVIDENCE.format(scope=s).replace("min_outcomes = 1", "min_outcomes = 2")
                   for s in ("reachable", "resets")) + WITHIN
    p = tmp_path / "two.toml"
    p.write_text(text)
    rep = verify_policy(in_memory(policy, two, model, "<k = 2>"), open_specs(p))
    status = {r.prop.id: r.verdict.status.name for r in rep.rows}
    assert all(v == "PROVED" for v in status.values()), status
    mission1, model1, policy1 = ruled
    rep1 = verify_policy(in_memory(policy1, mission1, model1, "<k = 1>"), open_specs(p))
    status1 = {r.prop.id: r.verdict for r in rep1.rows}
    bad = status1["evidence-resets"]
    assert bad.status.name == "VIOLATED" and bad.trace is not None, bad.reason
    assert sum(model1.kind[st.action] == 0 and model1.informative[st.action, st.volume]
               for st in bad.trace.steps) == 1  # one informative run, then the declaration


def test_the_action_map_of_a_counted_policy_has_a_panel_per_outcome_count(counted):
    """One panel per counter level at the sample start's other components, named in words;
    declarations appear only in the last (the rule); the caption names the panels and the
    inspect flag for the rest."""
    from lifedet.figures import style
    from lifedet.figures.actions import _panel_states, _product_map_figure, panel_levels
    from verify.html import map_caption

    two, model, policy = counted
    assert panel_levels(model) == ("outcomes", [0, 1, 2])
    for c in range(3):
        xs = _panel_states(model, "outcomes", c)
        assert (model.space.count[xs] == c).all() and (model.space.volume[xs] == np.arange(len(xs))).all()
        acts = policy.regions.actions(np.repeat(xs, 101), np.tile(np.linspace(0, 1, 101), len(xs)))
        declares = (model.kind[acts] == 2).any()
        assert declares == (c == 2), c
    cap = map_caption(model)
    assert cap["inspect"] == "lifedet inspect --outcomes C" and "outcomes since the sample started" in cap["what"]
    with style.figure_style():
        fig = _product_map_figure(policy, model, "")
    titles = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    assert titles == [f"{c} outcome{'' if c == 1 else 's'} since the sample started" for c in range(3)]
    assert "one panel per outcome count" in fig._suptitle.get_text()


def test_validity_edited_to_declare_below_the_threshold_is_caught(ruled, tmp_path):
    """The rules in the file are not trusted: widen the declare-biotic vectors' validity down to
    b = 0.5 and cut every other vector out of (0.93, 0.95) (a forged file that still covers
    every belief), and the regions the verifier computes declare below 0.95."""
    mission, model, policy = ruled
    bio = model.action_index("declare-biotic")
    rows = policy.action == bio
    lo, hi = policy.valid_lo.copy(), policy.valid_hi.copy()
    lo[rows] = 0.5
    other = ~rows & (lo < 0.95) & (hi > 0.93)
    cut_hi = other & (lo <= 0.93)  # keep its part below the band
    hi[cut_hi] = 0.93
    lo[other & ~cut_hi] = 0.95  # or its part above it
    assert rows.any() and other.any()
    forged = AlphaVectorPolicy(alpha=policy.alpha, action=policy.action, volume=policy.volume,
                               action_names=policy.action_names, model_fingerprint=policy.model_fingerprint,
                               mission_toml=policy.mission_toml, solver=policy.solver,
                               valid_lo=lo, valid_hi=hi)
    rep = verify_policy(in_memory(forged, mission, model, "<forged>"), _specs(tmp_path))
    status = {r.prop.id: r.verdict.status.name for r in rep.rows}
    assert status["confidence-all"] == "VIOLATED", status


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler for the generated executor")
def test_the_executor_of_a_rule_compliant_policy_is_proved_equal(ruled, tmp_path):
    from lifedet.executor import export_executor
    from verify.executor import check_executor

    mission, model, policy = ruled
    policy.save(tmp_path / "p.npz")
    from lifedet.policy import open_policy

    case = open_policy(tmp_path / "p.npz")
    export_executor(case, tmp_path / "flight")
    res = check_executor(tmp_path / "flight", case)
    assert res.ok, res.render()


def test_the_report_says_what_the_rules_cost(ruled, tmp_path):
    """The cost-of-the-rules section, from the report's own inputs: the baseline (the same
    mission without rules) is verified and simulated in the same protocol; every number on the
    page is recomputed here from the two policies' files and rollouts."""
    import html as html_lib
    import re

    from verify.run import report_policy, simulate_for_report

    mission, model, policy = ruled
    free = mission.with_rules(type(mission.rules)())
    fmodel = build_model(free)
    base = solvers.run(fmodel, precision=1e-6, timeout=60).to_policy(fmodel, free)
    case, bcase = in_memory(policy, mission, model, "ruled.npz"), in_memory(base, free, fmodel, "free.npz")
    specs = _specs(tmp_path)
    sim = simulate_for_report(case, episodes=400, steps=50, seed=3)
    inp, page = report_policy(case, specs, simulation=sim, baseline=bcase, selfcheck=False)
    assert 'id="rules-cost"' in page and "What the rules cost" in page
    text = html_lib.unescape(re.sub(r"<[^>]+>", " ", page))
    for line in mission.rules.describe():
        assert line in text
    # the baseline's rollouts use the report's protocol (episodes, steps, seed), not the default
    bsim = simulate_for_report(bcase, episodes=400, steps=50, seed=3, with_conops=False)["policy"]
    assert inp.baseline.simulation == bsim
    section = page[page.index('id="rules-cost"'):page.index('id="tool"')]
    section = html_lib.unescape(re.sub(r"<[^>]+>", " ", section))
    assert f"{bsim['declarations_per_episode']:.3f}" in section
    assert f"{sim['policy']['declarations_per_episode']:.3f}" in section
    # the loss at a sample start, from the solvers' brackets at every volume
    pl, pu = np.array(policy.solver["root_lower"]), np.array(policy.solver["root_upper"])
    bl, bu = np.array(base.solver["root_lower"]), np.array(base.solver["root_upper"])
    x = int(np.argmax((bl - pu) + (bu - pl)))
    assert f"at volume {x}, where" in section
    # what the rules fixed: the baseline's blocking findings that are not blocking now
    brep = verify_policy(bcase, specs)
    fixed = [r.prop.id for r in brep.rows if r.blocking]
    for pid in fixed:
        assert pid in section
    # without a baseline, or with one planned under the same rules, there is no such section
    _, same = report_policy(case, specs, simulation=sim, baseline=case, selfcheck=False)
    assert 'id="rules-cost"' not in same


def test_a_declaration_a_few_ulps_below_the_threshold_is_a_bad_cell(ruled):
    """A threshold 100 ulps above the point where the policy starts declaring biotic (3e-14
    in log-odds, inside the 1e-12 margin the first version left around a float threshold,
    whose cells the search skipped: a policy declaring biotic from 100 ulps below 0.95 was
    PROVED in scope resets). The exact masks mark the declaring cells between the breakpoint
    and the threshold as bad, every member below it; at the breakpoint itself, none."""

    from verify.properties.confidence import below_threshold_masks, thresholds_declaration_confidence
    from verify.subject import Subject

    mission, model, policy = ruled
    bio = model.action_index("declare-biotic")
    s = Subject(model, policy, mission)
    vr = s.regions.volumes[0]
    k = next(i for i, r in enumerate(vr.open_row) if policy.action[r] == bio)  # the first biotic interval
    b_star = vr.points[k]  # exact: where declaring biotic starts at volume 0
    for T, bad in ((float(b_star), False), (float(np.nextafter(float(b_star), 1)), None)):
        t = T
        for _ in range(100 if bad is None else 0):
            t = float(np.nextafter(t, 1))
        mp = {1: t}
        spec = SimpleNamespace(params={"min_posterior": {"biotic": t}})
        part = Subject(model, policy, mission, thresholds=thresholds_declaration_confidence(spec)).partition()
        sure, poss = below_threshold_masks(part, model.declares, mp)
        flagged = np.flatnonzero(poss & (part.volume == 0))
        if bad is None:  # 100 ulps above: the cells from b* up to t declare below it
            lt = np.log(t / (1 - t))
            strad = poss & ~sure
            assert len(flagged) >= 2 and not (sure & ~poss).any()
            for c in np.flatnonzero(strad):  # only t's own gap
                assert part.lo[c] <= lt <= part.hi[c], (part.describe(int(c)), repr(lt))
            assert all(part.action[c] == bio for c in flagged)
            assert all(_top_member(part, int(c)) < _dec(t) for c in np.flatnonzero(sure & (part.volume == 0)))
            assert all(abs(part.hi[c] - np.log(t / (1 - t))) < 1e-12 * abs(np.log(t / (1 - t))) + 1e-15
                       for c in flagged if part.hi[c] < np.inf)  # inside the old margin
        else:  # at the double nearest b*: a flagged cell declares, and holds members below t
            assert all(part.action[c] == bio and part.lo[c] < np.log(t / (1 - t)) for c in flagged)
            assert all(_top_member(part, int(c)) < _dec(t) for c in np.flatnonzero(sure & (part.volume == 0)))


def _top_member(part, c: int):
    """The supremum of a cell's members as a 60-digit decimal (independent of the verifier's
    arithmetic): its exact breakpoint for a cell below one, else expit of its upper end."""
    from decimal import Decimal, localcontext

    from verify.abstraction.cells import CellKind

    if int(part.kind[c]) in (CellKind.SLIVER_BELOW, CellKind.SLIVER_BETWEEN):
        b = part.exact_points[c + 1]
        return Decimal(b.numerator) / Decimal(b.denominator)
    if int(part.kind[c]) == CellKind.BREAKPOINT:
        b = part.exact_points[c]
        return Decimal(b.numerator) / Decimal(b.denominator)
    with localcontext() as ctx:
        ctx.prec = 60
        hi = float(part.hi[c])
        return Decimal(1) if hi == float("inf") else 1 / (1 + (-Decimal(hi)).exp())


def _dec(t: float):
    from decimal import Decimal

    return Decimal(t)  # a double's exact value
