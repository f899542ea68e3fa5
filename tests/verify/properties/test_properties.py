"""Property checkers on the real default model: deliberately defective policies are caught by
the right property with a trace that this file replays independently (the dependency-free
onboard executor, exact Bayes updates, the model's own tables); a hand-built policy that is
correct by construction passes every default spec."""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from lifedet.model import ActionKind
from lifedet.policy import assemble, execute
from verify.properties import KINDS, run, thresholds_of
from verify.specs import Property, Severity, load_specs
from verify.subject import Scope, Subject
from verify.verdict import Status

HRMS, SMS, UCE, ESA, MIC, NANO, ACC, ABIO, BIO = range(9)


# ---------------------------------------------------------------------------------------------
# building policies by hand


def _volumes(policy) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(policy.alpha[policy.start[x]:policy.start[x + 1]].copy(),
             policy.action[policy.start[x]:policy.start[x + 1]].copy()) for x in range(policy.n_volumes)]


def _assemble(vols, model, mission):
    alpha = np.vstack([a for a, _ in vols])
    action = np.concatenate([c for _, c in vols])
    volume = np.concatenate([np.full(len(c), x) for x, (_, c) in enumerate(vols)])
    return assemble(alpha, action, volume, model=model, mission_toml=mission.text, solver={"name": "hand"})


def _E(alpha, b):
    return float(np.max(alpha[:, 0] * (1 - b) + alpha[:, 1] * b))


def _chord(alpha, u, v):
    """A vector equal to the envelope at u and v: above it exactly on (u, v) when the envelope
    has a kink inside (it is convex), below it outside."""
    eu, ev = _E(alpha, u), _E(alpha, v)
    slope = (ev - eu) / (v - u)
    a0 = eu - slope * u
    return np.array([a0, a0 + slope])


def _upper(alpha, u):
    """A vector through the envelope at u, above it on (u, 1]."""
    a1 = _E(alpha, 1.0) + 1.0
    a0 = (_E(alpha, u) - a1 * u) / (1 - u)
    return np.array([a0, a1])


def _add(vols, x, vec, act):
    a, c = vols[x]
    vols[x] = (np.vstack([a, vec]), np.append(c, act))
    return vols


@pytest.fixture(scope="module")
def base(solved_072):
    mission, model, _, policy = solved_072
    return mission, model, policy


def _subject(base, vols, thresholds=(0.05, 0.95)):
    mission, model, _ = base
    return Subject(model, _assemble(vols, model, mission), mission, thresholds=thresholds)


def _check(s, kind, scope, **params):
    return KINDS[kind].check(s, Property("p", kind, Scope(scope), Severity.MAJOR, "", params), {})


# ---------------------------------------------------------------------------------------------
# an independent replay of a trace


def _replay(s: Subject, trace, start_belief=None):
    """Follow the recorded outcomes with the onboard executor and exact Bayes updates; check
    each step's belief, action and probability. Returns [(volume, exact belief, action)]."""
    m, pol = s.model, s.policy
    p0, p1 = Fraction(float(m.prior[0])), Fraction(float(m.prior[1]))
    prior = p1 / (p0 + p1)
    b = prior if start_belief is None else start_belief
    x = trace.steps[0].volume
    out = []
    for i, st in enumerate(trace.steps):
        assert st.volume == x
        assert st.belief == pytest.approx(float(b), rel=1e-9, abs=1e-300)
        lo, hi = pol.start[x], pol.start[x + 1]
        a = execute(pol.alpha[lo:hi].tolist(), pol.action[lo:hi].tolist(), [1 - float(b), float(b)])
        assert a == st.action, (i, a, st.action)
        out.append((x, b, a))
        if i == len(trace.steps) - 1:
            break
        k = m.kind[a]
        if k == ActionKind.DECLARE:
            b = prior
        elif k == ActionKind.ACCUMULATE:
            assert st.probability == pytest.approx(m.acc_kernel.probability(x, st.outcome))
            x, b = st.outcome, prior
        else:
            if m.informative[a, x]:
                L0, L1 = (Fraction(float(v)) for v in m.obs[a][st.outcome])
                pz = (1 - b) * L0 + b * L1
                assert pz > 0 and st.probability == pytest.approx(float(pz))
                b = b * L1 / pz
            x = int(m.next_volume[a, x])
    return out


# ---------------------------------------------------------------------------------------------
# defective policies


def test_infeasible_instrument_in_one_belief_region(base):
    mission, model, policy = base
    vols = _volumes(policy)
    a, _ = vols[3]
    _add(vols, 3, _chord(a, 0.05, 0.2), SMS)  # SMS needs 6 units; the chamber holds 3
    s = _subject(base, vols)
    v = _check(s, "feasible_actions", "all")
    assert v.status == Status.VIOLATED and v.exact
    w = v.evidence["witnesses"][0]
    assert w["volume"] == 3 and w["actions"] == [SMS] and 0.05 < w["beliefs"][0] < 0.2
    assert v.evidence["smt_checked_volumes"] == model.n_volumes  # z3 agreed on every volume
    v = _check(s, "feasible_actions", "reachable")
    assert v.status == Status.VIOLATED
    steps = _replay(s, v.trace)
    x, b, a = steps[-1]
    assert not model.feasible[a, x] and x == 3 and a == SMS
    assert v.trace.steps[0].action == ACC and v.trace.steps[0].outcome == 3
    # the unchanged solver policy is feasible everywhere
    assert _check(_subject(base, _volumes(policy)), "feasible_actions", "all").status == Status.PROVED


def test_declaration_at_the_prior(base):
    mission, model, policy = base
    vols = _volumes(policy)
    _add(vols, 5, _chord(vols[5][0], 0.05, 0.2), ABIO)
    s = _subject(base, vols)
    for scope in ("resets", "reachable"):
        v = _check(s, "evidence_before_declaration", scope, min_outcomes=1)
        assert v.status == Status.VIOLATED, scope
        steps = _replay(s, v.trace)
        x, b, a = steps[-1]
        assert model.kind[a] == ActionKind.DECLARE and x == 5
        assert v.evidence["outcomes_before_declaration"] == 0
        # no instrument outcome since the last sample start
        assert all(model.kind[a] != ActionKind.INSTRUMENT for _, _, a in steps)
    assert steps[0][0] == 0 and v.trace.steps[0].outcome == 5


def test_accumulate_forever_at_a_full_chamber(base):
    mission, model, policy = base
    vols = _volumes(policy)
    vols[100] = (np.array([[0.0, 0.0]]), np.array([ACC]))
    s = _subject(base, vols)
    v = _check(s, "declares_eventually", "resets")
    assert v.status == Status.VIOLATED and v.trace.loop_start is not None
    steps = _replay(s, v.trace)
    loop = steps[v.trace.loop_start:]
    assert all(x == 100 and a == ACC for x, _, a in loop)
    assert model.acc_kernel.probability(100, 100) == 1.0  # the loop is certain: the increment is always 0
    assert v.evidence["bottom_components_without_declaration"] >= 1
    # from the operational start the full chamber is never reached (the policy declares at
    # the prior from volume 25 up), so the same policy passes in the reachable scope
    assert _check(s, "declares_eventually", "reachable").status == Status.PROVED
    w = _check(s, "declares_within", "resets", steps=50, probability=0.5)
    assert w.status == Status.VIOLATED and w.upper == 0.0
    assert w.evidence["worst_start"]["volume"] == 100


def _island_volume(c: float, d: float = 0.01):
    """Abiotic below c, a biotic island (c − 2d, c + 2d), abiotic up to 1 − c, biotic above."""
    alpha = np.array([[0.0, -1.0], [-c, -c], [-1.0, 0.0], [-0.5 * c + d, -0.5 * c + d - 0.5]])
    return alpha, np.array([ABIO, ABIO, BIO, BIO])


def test_biotic_island_between_abiotic_regions(base):
    mission, model, policy = base
    vols = _volumes(policy)
    vols[26] = _island_volume(0.1)  # the island holds the prior: reachable from a reset
    vols[27] = _island_volume(0.3)  # an island no start point reaches
    s = _subject(base, vols)
    v = _check(s, "threshold_structure", "all")
    assert v.status == Status.VIOLATED
    vs = {w["volume"] for w in v.evidence["witnesses"]}
    assert vs == {26, 27}
    w = v.evidence["witnesses"][0]
    b_on, b_off = (Fraction(t) for t in w["beliefs_exact"])
    x = w["volume"]
    lo, hi = s.policy.start[x], s.policy.start[x + 1]
    onboard = [execute(s.policy.alpha[lo:hi].tolist(), s.policy.action[lo:hi].tolist(), [1 - float(t), float(t)])
               for t in (b_on, b_off)]
    assert onboard == [BIO, ABIO] and b_on < b_off
    v = _check(s, "threshold_structure", "resets")
    assert v.status == Status.VIOLATED
    steps = _replay(s, v.trace)
    assert steps[-1][0] == 26 and steps[-1][2] == BIO
    assert v.evidence["region_witness"]["volume"] == 26
    # the unchanged policy has threshold structure
    assert _check(_subject(base, _volumes(policy)), "threshold_structure", "all").status == Status.PROVED


def test_declaration_below_its_confidence_threshold(base):
    mission, model, policy = base
    vols = _volumes(policy)
    _add(vols, 5, _upper(vols[5][0], 0.6), BIO)  # declare biotic from P(biotic) = 0.6 at volume 5
    s = _subject(base, vols)
    v = _check(s, "declaration_confidence", "all", min_posterior={"biotic": 0.95, "abiotic": 0.95})
    assert v.status == Status.VIOLATED
    assert {w["volume"] for w in v.evidence["witnesses"]} >= {5}
    v = _check(s, "declaration_confidence", "reachable", min_posterior={"biotic": 0.95})
    assert v.status == Status.VIOLATED
    steps = _replay(s, v.trace)
    x, b, a = steps[-1]
    assert x == 5 and a == BIO and Fraction(6, 10) < b < Fraction(95, 100)
    # the exact belief of the trace is the one reported
    assert Fraction(v.trace.steps[-1].belief_exact) == b


# ---------------------------------------------------------------------------------------------
# correct policies and the solver's own findings


def _threshold_policy(model, mission, lo=0.01, hi=0.99):
    """Correct by construction: declare abiotic at P(biotic) < lo, biotic above hi, else
    µCE-LIF (1 unit, feasible from volume 1) or accumulate at an empty chamber."""
    k = 1.0 / lo
    vols = []
    for x in range(model.n_volumes):
        mid = ACC if x == 0 else UCE
        vols.append((np.array([[0.0, -k], [-1.0, -1.0], [-k, 0.0]]), np.array([ABIO, mid, BIO])))
    return _assemble(vols, model, mission)


@pytest.mark.slow
def test_correct_threshold_policy_passes_every_default_spec(base):
    mission, model, _ = base
    pol = _threshold_policy(model, mission)
    props = load_specs()
    s = Subject(model, pol, mission, thresholds=thresholds_of(props))
    res = run(s, props)
    bad = [(p.id, v.status.name, v.reason) for p, v, _ in res if v.status != Status.PROVED]
    assert bad == []
    mis = next(v for p, v, _ in res if p.id == "misclassification-5pct")
    assert 0 < mis.lower <= mis.upper < 0.01


def test_solver_policy_findings_at_lambda_072(base):
    """The optimal λ = 0.72 policy declares at the prior from volume 25 up: the default
    evidence and confidence properties flag it from the reset points (a finding, reported)."""
    mission, model, policy = base
    s = Subject(model, policy, mission, thresholds=(0.05, 0.95))
    v = _check(s, "evidence_before_declaration", "resets", min_outcomes=1)
    assert v.status == Status.VIOLATED and len(v.trace.steps) == 1
    assert v.trace.steps[0].volume == 25 and v.trace.steps[0].action == ABIO
    v = _check(s, "misclassification_bound", "resets", epsilon=0.05)
    # the truth is the prior 0.1 (declare abiotic at the prior): rounded outward, the bounds
    # contain it exactly, and their width is a few ulps
    assert v.status == Status.VIOLATED and v.lower <= 0.1 <= v.upper and v.upper - v.lower < 1e-15
    assert _check(s, "misclassification_bound", "reachable", epsilon=0.05).status == Status.PROVED
    assert _check(s, "declares_eventually", "resets").status == Status.PROVED
    v = _check(s, "declaration_confidence", "reachable", min_posterior={"biotic": 0.95, "abiotic": 0.95})
    assert v.status == Status.VIOLATED
    _replay(s, v.trace)
    assert v.trace.probability < 1e-20  # only after an extremely unlikely accumulation


def test_robust_to_another_mission_and_a_faster_accumulation(base):
    mission, model, _ = base
    pol = _threshold_policy(model, mission)
    s = Subject(model, pol, mission)
    inner = {"f": Property("f", "feasible_actions", Scope.REACHABLE, Severity.MAJOR, ""),
             "e": Property("e", "declares_eventually", Scope.RESETS, Severity.MAJOR, "")}
    for params in ({"mission": "orbilander-authors"}, {"accumulation_rate": 0.1}):
        prop = Property("r", "robust_to", Scope.REACHABLE, Severity.MINOR, "", {"properties": ["f", "e"], **params})
        v = KINDS["robust_to"].check(s, prop, inner)
        assert v.status == Status.PROVED, v.reason
        assert [d["id"] for d in v.evidence["verdicts"]] == ["f", "e"]
        assert v.evidence["fingerprint"] != model.fingerprint


def test_z3_run_ahead_gives_the_verdicts_of_z3_on_the_spot(base):
    """The z3 second opinion started in a background thread (`run` does, for scope `all`)
    yields what checking on the spot yields — here on a policy with a defect, so z3 must find
    the witness in the thread — and an error in the thread reaches the checker."""
    mission, model, policy = base
    vols = _volumes(policy)
    vols[27] = _island_volume(0.3)
    props = [Property("t", "threshold_structure", Scope.ALL, Severity.MAJOR, "", {}),
             Property("f", "feasible_actions", Scope.ALL, Severity.MAJOR, "", {})]
    ahead = _subject(base, vols)
    for p in props:
        KINDS[p.kind].ahead(ahead, p)
    assert len(ahead._ahead) == 2
    got = [KINDS[p.kind].check(ahead, p, {}) for p in props]
    assert not ahead._ahead  # both results were collected
    spot = [KINDS[p.kind].check(_subject(base, vols), p, {}) for p in props]
    assert [v.as_dict() for v in got] == [v.as_dict() for v in spot]
    assert got[0].status == Status.VIOLATED and got[0].evidence["smt_checked_volumes"] > 0
    s = _subject(base, vols)
    s.ahead("boom", lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        s.result_ahead("boom", lambda: 0)
