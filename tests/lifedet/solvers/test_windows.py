"""Window plans (`lifedet.solvers.windows`): the ruled lower bound's coverage. Every vector is a
real rule-compliant plan — none claims more than the brute-force constrained optimum where it
says it is valid —, every window plan holds its window and its action's rules, and on the
default mission the dense sweeps alone close the root gap (no blind fallbacks left)."""
from __future__ import annotations

import numpy as np
import pytest

from lifedet import belief as B
from lifedet import solvers
from lifedet.model import ActionKind, build_model
from lifedet.rules import from_dict
from lifedet.solvers import ruled
from lifedet.solvers import windows as W
from tests.lifedet.solvers.test_rules import brute_force, with_rules


@pytest.mark.parametrize("t", [0.999, 0.8])
def test_no_vector_claims_more_than_the_brute_force_optimum_where_it_is_valid(tiny_mission, t):
    """A vector whose plan broke a rule somewhere inside its validity interval could earn more
    than the rule-constrained optimum there: at every exactly reachable belief of the
    capacity-3 model, every vector valid there is at most the brute-force value."""
    model = build_model(with_rules(tiny_mission, t))
    exact, _ = brute_force(model)
    sol = solvers.run(model, precision=1e-9, timeout=60)
    checked = 0
    for (x, b), v in exact.items():
        bf = float(b)
        rows = np.flatnonzero((sol.volume == x) & (sol.valid_lo <= bf) & (bf <= sol.valid_hi))
        assert len(rows), (x, bf)
        vals = sol.alpha[rows, 0] * (1 - bf) + sol.alpha[rows, 1] * bf
        assert np.max(vals) <= v + 1e-9, (x, bf, np.max(vals), v)
        checked += len(rows)
    assert checked > len(exact)


@pytest.fixture(scope="module")
def default_ruled(default_mission):
    from verify.specs import open_specs, rules_from_specs

    d = rules_from_specs(open_specs(), {x.name: x.declares for x in default_mission.declarations},
                         default_mission.hidden_states)
    model = build_model(default_mission.with_rules(from_dict(d.table)))
    s = ruled.RuledSarsop(model, ruled.planning_allowed(model))
    s.run(1e-3, 120)
    return model, s


def test_the_dense_sweeps_alone_close_the_default_missions_root_gap(default_ruled):
    """Without window plans the posteriors after one undecided outcome fall to blind plans and
    the sweeps end with a root gap of 0.05; with them the gap is below 1e-3 before any trial."""
    model, s = default_ruled
    assert s.trials == 0
    assert s.root_gap() <= 1e-3
    assert s.cL[model.start_state] <= s.cU[model.start_state]


def test_every_window_plan_holds_its_window_and_its_rules(default_ruled):
    model, s = default_ruled
    w = s.windows
    assert w is not None and w.ok.any()
    L, M = w.wlo.shape
    lo_b, hi_b = B.expit(w.wlo), B.expit(w.whi)
    for st in range(s.S):
        ok = w.ok[st]
        assert np.all(w.lo[st][ok] <= lo_b[ok]) and np.all(hi_b[ok] <= w.hi[st][ok])
        act = w.act[st][ok]
        assert np.all(s.alo[act, st] <= w.lo[st][ok]) and np.all(w.hi[st][ok] <= s.ahi[act, st])
    # every centre of level 0 has a plan at every state with an instrument (coverage)
    x_inst = model.feasible[model.kind == ActionKind.INSTRUMENT].any(axis=0)
    assert w.ok[x_inst, 0].all()
    # the levels' half-widths grow by h/4, so the next level holds any image (see the module)
    assert np.allclose(np.diff(w.r), W.WIDTH / 4) and w.step == W.WIDTH / 2


def test_no_declaration_is_valid_a_hair_outside_its_rule(default_ruled):
    """Found by the verifier: a window plan's interval clipped in log-odds came back from expit
    an ulp below 0.95, so the policy declared at 0.9499999999999999 (confidence-95-resets was
    INCONCLUSIVE). Every stored interval lies inside its action's allowed interval, in b."""
    model, s = default_ruled
    alpha, action, volume, counter, lo, hi = s.policy_arrays()
    st = volume * s.J + counter
    decl = model.kind[action] == ActionKind.DECLARE
    assert decl.any()
    assert np.all(s.alo[action, st] <= lo) and np.all(hi <= s.ahi[action, st])
