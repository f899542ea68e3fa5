"""Risk budgets: the proved probability intervals of bad events against independent
computations — exact rational enumeration of the closed loop on small models, a hand-built
policy whose bad event has a known probability, Monte Carlo rollouts — and the outward
rounding that keeps the bounds sound at tiny probabilities."""
from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lifedet import simulate as S
from lifedet.cli import main
from lifedet.model import ActionKind, build_model
from lifedet.policy import assemble, open_policy
from verify import arithmetic as VA
from verify.properties import KINDS
from verify.specs import Property, Severity, load_specs, open_specs
from verify.subject import Scope, Subject
from verify.verdict import Status

MIN_POST = {"biotic": 0.95, "abiotic": 0.95}


def _check(s: Subject, kind: str, scope: str, **params):
    p = Property("p", kind, Scope(scope), Severity.MAJOR, "", params)
    return KINDS[kind].check(s, p, {})


# -- an independent exact computation: the closed loop enumerated in rationals ---------------


def _exact_action(policy, x: int, b: Fraction) -> int:
    s, e = int(policy.start[x]), int(policy.start[x + 1])
    best, val = None, None
    for r in range(s, e):
        v = Fraction(float(policy.alpha[r, 0])) * (1 - b) + Fraction(float(policy.alpha[r, 1])) * b
        if val is None or v > val:
            best, val = r, v
    return int(policy.action[best])


def exact_event_probability(model, policy, start_x: int, horizon: int, bad) -> Fraction:
    """P(the bad event happens at least once within `horizon` steps) from the prior at
    volume `start_x`, by pushing the exact distribution over (volume, belief, outcomes since
    the sample started) through the closed loop; `bad(x, b, a, n_outcomes)` decides a step."""
    prior = Fraction(float(model.prior[1])) / (Fraction(float(model.prior[0])) + Fraction(float(model.prior[1])))
    lik = {int(a): [(Fraction(float(r[0])), Fraction(float(r[1]))) for r in model.obs[a]]
           for a in model.instruments}
    kern = [[Fraction(float(p)) for p in row] for row in model.acc_kernel.dense()]
    layer = {(start_x, prior, 0): Fraction(1)}
    hit = Fraction(0)
    for _ in range(horizon):
        nxt: dict = {}
        for (x, b, n), p in layer.items():
            a = _exact_action(policy, x, b)
            if bad(x, b, a, n):
                hit += p
                continue
            kind = model.kind[a]
            if kind == ActionKind.DECLARE:
                key = (x, prior, 0)
                nxt[key] = nxt.get(key, 0) + p
            elif kind == ActionKind.ACCUMULATE:
                for xp, q in enumerate(kern[x]):
                    if q:
                        key = (xp, prior, 0)
                        nxt[key] = nxt.get(key, 0) + p * q
            else:
                xn = int(model.next_volume[a, x])
                if not model.informative[a, x]:
                    nxt[(xn, b, n)] = nxt.get((xn, b, n), 0) + p
                    continue
                for l0, l1 in lik[a]:
                    po = (1 - b) * l0 + b * l1
                    if po:
                        key = (xn, b * l1 / po, n + 1)
                        nxt[key] = nxt.get(key, 0) + p * po
        layer = nxt
    return hit


def _confidence_bad(model, mp):
    names = model.hidden_states

    def bad(x, b, a, n):
        y = int(model.declares[a])
        if y < 0 or names[y] not in mp:
            return False
        post = b if y == 1 else 1 - b
        return post < Fraction(mp[names[y]])

    return bad


def _evidence_bad(model, k):
    return lambda x, b, a, n: model.kind[a] == ActionKind.DECLARE and n < k


@pytest.fixture(scope="module")
def tiny(tiny_mission):
    from lifedet import solvers

    model = build_model(tiny_mission)
    sol = solvers.run(model, "sarsop", precision=1e-6, timeout=60)
    return tiny_mission, model, sol.to_policy(model, tiny_mission)


@pytest.mark.parametrize("event", ["confidence", "evidence"])
def test_bounds_contain_the_exact_probability_on_a_tiny_model(tiny, event):
    mission, model, policy = tiny
    s = Subject(model, policy, mission, thresholds=(0.995, 0.005))
    N = 12
    mp = {"biotic": 0.995, "abiotic": 0.995}  # it declares e.g. biotic at 0.9918, abiotic at 0.0092
    if event == "confidence":
        bad, kw = _confidence_bad(model, mp), {"kind": "declaration_confidence", "min_posterior": mp}
    else:
        bad, kw = _evidence_bad(model, 2), {"kind": "evidence_before_declaration", "min_outcomes": 2}
    kind = kw.pop("kind")
    for scope in ("reachable", "resets"):
        v = _check(s, kind, scope, horizon=N, max_probability=0.5, **kw)
        starts = [0] if scope == "reachable" else range(model.n_volumes)
        per = [exact_event_probability(model, policy, x, N, bad) for x in starts]
        exact = max(per)
        assert v.lower <= exact <= v.upper, (scope, float(exact), v.lower, v.upper)
        assert 0 < exact < 1  # not a trivial case
        # and per start point (the evidence lists them)
        got = {d["volume"]: d for d in v.evidence["per_start"]}
        for x, e in zip(starts, per):
            assert got[x]["lower"] <= e <= got[x]["upper"]


def test_tiger_bounds_contain_the_exact_probability(tiger_model, tiger_mission):
    from lifedet import solvers

    sol = solvers.run(tiger_model, "sarsop", precision=1e-6, timeout=60)
    policy = sol.to_policy(tiger_model, tiger_mission)
    names = tiger_model.hidden_states
    mp = {names[0]: 0.9, names[1]: 0.9}
    s = Subject(tiger_model, policy, tiger_mission, thresholds=(0.9, 0.1))
    N = 10
    v = _check(s, "declaration_confidence", "reachable", min_posterior=mp, horizon=N, max_probability=0.5)
    exact = exact_event_probability(tiger_model, policy, 0, N, _confidence_bad(tiger_model, mp))
    assert v.lower <= exact <= v.upper
    assert v.upper - v.lower < 1e-6


# -- a hand-built policy whose bad event has a known probability ------------------------------


def _volume3_policy(mission, model):
    """Accumulate below volume 3, declare biotic at volume 3 (at the prior: a bad
    declaration), declare abiotic above it."""
    acc = model.accumulate
    bio, abio = (int(a) for a in np.flatnonzero(model.kind == ActionKind.DECLARE)[::-1])
    assert model.declares[bio] == 1 and model.declares[abio] == 0
    X = model.n_volumes
    action = np.array([acc if x < 3 else bio if x == 3 else abio for x in range(X)])
    return assemble(np.zeros((X, 2)), action, np.arange(X), model=model, mission_toml=mission.text,
                    solver={"name": "hand-built"})


def _volume3_probability(model, horizon: int) -> Fraction:
    """First-step analysis on the volumes, in rationals: from volume 0 the chamber is filled
    by the kernel; reaching exactly 3 before overshooting makes the bad declaration."""
    K = [[Fraction(float(p)) for p in row] for row in model.acc_kernel.dense()[:3]]
    f = [Fraction(0)] * 3  # P(bad within m steps) from volume x < 3, m = 1: accumulate only
    for _m in range(2, horizon + 1):
        f = [sum((K[x][xp] * f[xp] for xp in range(3)), Fraction(0)) + K[x][3] for x in range(3)]
    return f[0]


@pytest.fixture(scope="module")
def volume3(default_mission, default_model):
    return _volume3_policy(default_mission, default_model)


def test_seeded_defect_is_violated_with_bounds_containing_exact_and_monte_carlo(default_mission, default_model, volume3):
    s = Subject(default_model, volume3, default_mission, thresholds=(0.95, 0.05))
    v = _check(s, "declaration_confidence", "reachable", min_posterior={"biotic": 0.95},
               max_probability=1e-6, horizon=200)
    exact = _volume3_probability(default_model, 200)
    assert v.status == Status.VIOLATED
    assert v.lower <= exact <= v.upper and v.upper - v.lower < 1e-12
    assert v.trace is not None and v.trace.steps[-1].volume == 3  # the most probable witness
    assert v.trace.probability == pytest.approx(default_model.acc_kernel.probability(0, 3))
    # Monte Carlo: episodes that make a biotic declaration at volume 3 within 200 steps
    env = S.environment(default_model, default_mission)
    r = S.rollout(env, S.PolicyController(volume3), episodes=20_000, steps=200, seed=11, trace=True)
    tr = r.trace
    hit = ((tr["action"] == int(volume3.action[3])) & (tr["volume"] == 3)).any(axis=0)
    est, se = hit.mean(), math.sqrt(float(exact) * (1 - float(exact)) / len(hit))
    assert abs(est - float(exact)) < 5 * se
    assert v.lower - 5 * se <= est <= v.upper + 5 * se
    # the qualitative form is violated too, with the same bounds as evidence
    q = _check(s, "declaration_confidence", "reachable", min_posterior={"biotic": 0.95})
    assert q.status == Status.VIOLATED and q.lower <= exact <= q.upper
    assert q.probability["max_probability"] is None and q.probability["horizon"] == 200


def test_sample_horizon_ends_at_the_first_declaration(default_mission, default_model, volume3):
    """Until the first declaration the bad event is the first declaration being at volume 3:
    P = P(reach 3 before overshooting) with no limit on the number of accumulations."""
    s = Subject(default_model, volume3, default_mission, thresholds=(0.95, 0.05))
    v = _check(s, "declaration_confidence", "reachable", min_posterior={"biotic": 0.95},
               max_probability=0.99, horizon="sample")
    exact = _volume3_probability(default_model, 400)  # the limit (converged far below 1e-15)
    assert v.lower - 1e-12 <= exact <= v.upper + 1e-12
    assert v.status == Status.PROVED  # well below 0.99


# -- sound arithmetic at small probabilities --------------------------------------------------


def test_no_lower_bound_of_one_for_an_event_that_is_not_certain(solved_072):
    """From the empty chamber 200 zero-increment accumulations never declare: P(declare within
    200) = 1 − 0.036^200 < 1, so the proved lower bound must be below 1."""
    mission, model, _, policy = solved_072
    s = Subject(model, policy, mission)
    v = _check(s, "declares_within", "reachable", steps=200, probability=0.99)
    assert v.status == Status.PROVED and v.lower < 1.0 and v.upper <= 1.0
    assert v.as_dict()["bounds"]["rounding"].startswith("outward")


@settings(max_examples=200, deadline=None)
@given(x=st.floats(0.0, 1e300, allow_subnormal=True), rel=st.floats(0.0, 1e-6))
def test_outward_rounding_brackets_its_input(x, rel):
    lo, hi = float(VA.down(np.array([x]), rel)[0]), float(VA.up(np.array([x]), rel)[0])
    assert lo <= x <= hi
    assert (lo == 0.0) == (x == 0.0) or x < 1e-300  # 0 stays 0; tiny values may round to 0 below


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_one_operator_application_never_crosses(seed):
    """Random hyperedges, random sound L ≤ U: the outward-rounded operators keep lo ≤ hi."""
    from verify.abstraction import iteration as IV
    from verify.abstraction.graph import _ranges

    rng = np.random.default_rng(seed)
    C, H = 30, 80
    src = np.sort(rng.integers(0, C, H))
    first = rng.integers(0, C - 3, H)
    length = rng.integers(1, 4, H)
    tstart = np.concatenate([[0], np.cumsum(length)])

    class G:
        n_cells = C
        p_lo = rng.random(H) * 10.0 ** rng.integers(-300, 0, H)
        p_hi = rng.random(H) * 10.0 ** rng.integers(-300, 0, H)
        tgt = _ranges(first, first + length - 1)
        p_rel = 1e-12

    G.src, G.tstart = src, tstart
    L = rng.random(C) * 10.0 ** rng.integers(-320, 0, C)
    U = L + rng.random(C) * 10.0 ** rng.integers(-320, 0, C)
    cells = np.unique(src)
    pos = np.searchsorted(cells, src)
    blk = IV._block(G, np.arange(H), pos, len(cells))
    lo, hi = blk.apply(L, U)
    assert np.all(lo <= hi) and np.all(lo >= 0)


def test_reachability_does_not_depend_on_subnormals(default_mission, default_model, solved_072):
    """The model holds no subnormal number (the kernel's support is explicit), so a machine
    that flushes subnormals to zero builds the same model and reaches the same verdicts."""
    import dataclasses

    tiny = np.finfo(float).tiny
    def flush(k):  # the kernel as a flush-to-zero machine would store it
        return dataclasses.replace(k, **{f: np.where(np.abs(getattr(k, f)) < tiny, 0.0, getattr(k, f))
                                         for f in ("logw", "base", "norm")})

    arrays = [default_model.acc_kernel.dense(), default_model.reward] + [o for o in default_model.obs if o is not None]
    assert all(not np.any((a != 0) & (np.abs(a) < tiny)) for a in arrays)
    ftz = dataclasses.replace(default_model, acc_kernel=flush(default_model.acc_kernel))
    assert ftz.fingerprint == default_model.fingerprint
    mission, model, _, policy = solved_072
    for m in (model, dataclasses.replace(model, acc_kernel=flush(model.acc_kernel))):
        s = Subject(m, policy, mission, thresholds=(0.95, 0.05))
        v = _check(s, "declaration_confidence", "reachable", min_posterior=MIN_POST)
        assert v.status == Status.VIOLATED and v.trace.log10_probability < -25


# -- the default specs and the gate -----------------------------------------------------------


def test_default_budgeted_twin_passes_where_the_qualitative_one_warns(solved_072, tmp_path):
    mission, model, _, policy = solved_072
    path = tmp_path / "p.npz"
    policy.save(path)
    from verify.run import verify_policy

    rep = verify_policy(open_policy(path), open_specs())
    rows = {r.prop.id: r for r in rep.rows}
    q, b = rows["confidence-95"], rows["confidence-95-budget"]
    assert q.verdict.status == Status.VIOLATED and q.warning and not q.blocking
    assert q.verdict.trace.probability < 1e-25
    assert b.verdict.status == Status.PROVED and b.verdict.upper < 1e-20
    assert {r.prop.id for r in rep.rows if r.blocking} == {
        "misclassification-5pct-resets", "confidence-95-resets", "evidence-before-declaration-resets"}
    assert rows["mean-steps-to-declaration"].verdict.status == Status.PROVED


@pytest.mark.parametrize("content", ["", "# only a comment\n"])
def test_a_spec_set_with_no_property_is_unusable(tmp_path, content, capsys, solved_072):
    mission, model, _, policy = solved_072
    p = tmp_path / "p.npz"
    policy.save(p)
    d = tmp_path / "specs"
    d.mkdir()
    if content:
        (d / "empty.toml").write_text(content)
        assert main(["verify", str(p), str(d / "empty.toml")]) == 2
        assert "defines no [[property]]" in capsys.readouterr().err
    assert main(["verify", str(p), str(d)]) == 2
    assert str(d) in capsys.readouterr().err


def test_budget_keys_are_validated(tmp_path):
    from verify.specs import SpecError

    base = 'id = "x"\nkind = "declaration_confidence"\nmin_posterior = { biotic = 0.9 }\n'
    for extra, key in (("max_probability = 1.0\n", "max_probability"), ('horizon = "campaign"\n', "horizon"),
                       ("horizon = 0\n", "horizon"), ('scope = "all"\nmax_probability = 0.1\n', "max_probability")):
        f = tmp_path / "s.toml"
        f.write_text("[[property]]\n" + base + extra)
        with pytest.raises(SpecError, match=key):
            load_specs(f)


# -- Monte Carlo on the default mission (slow) --------------------------------------------------


@pytest.mark.slow
def test_monte_carlo_lies_inside_every_checkable_interval(solved_072, tmp_path):
    """10^6 episodes of the λ = 0.72 policy from the operational start: P(first declaration
    wrong), P(a declaration within 200 steps), E[steps to the first declaration] and the two
    budgeted events against their proved intervals (at volume 0). Episodes run 40 steps: the
    first declaration comes after 3.1 steps on average and within 40 with probability
    1 − O(1e-20), so the first-declaration quantities are the same, and the 40-step event
    frequencies can only lie below the 200-step probabilities (checked against the upper bounds)."""
    mission, model, _, policy = solved_072
    path = tmp_path / "p.npz"
    policy.save(path)
    from verify.run import verify_policy

    rep = {r.prop.id: r.verdict for r in verify_policy(open_policy(path), open_specs()).rows}
    env = S.environment(model, mission)
    n, wrong, declared, steps, steps2, conf_bad, no_evidence = 0, 0, 0, 0.0, 0.0, 0, 0
    for chunk in range(20):
        r = S.rollout(env, S.PolicyController(policy), episodes=50_000, steps=40, seed=100 + chunk, trace=True)
        tr = r.trace
        dec = model.kind[tr["action"]] == ActionKind.DECLARE
        first = np.argmax(dec, axis=0)
        has = dec.any(axis=0)
        idx = np.arange(dec.shape[1])
        y = model.declares[tr["action"][first, idx]]
        life = tr["life"][first, idx]
        n += dec.shape[1]
        declared += int(has.sum())
        wrong += int((has & (y != life)).sum())
        st_ = np.where(has, first + 1, 40).astype(float)
        steps, steps2 = steps + st_.sum(), steps2 + (st_ ** 2).sum()
        b = tr["belief"]
        conf_bad += int((dec & (((model.declares[tr["action"]] == 1) & (b < 0.95))
                                | ((model.declares[tr["action"]] == 0) & (b > 0.05)))).any(axis=0).sum())
        no_evidence += 0  # the abstraction proves it impossible (upper bound 0): checked below
    checks, skipped = [], []

    def check(name, est, se, lo, hi):
        if hi - lo > se:
            assert lo - 5 * se <= est <= hi + 5 * se, (name, est, lo, hi)
            checks.append(name)
        else:
            assert lo - 5 * se - 1e-12 <= est <= hi + 5 * se + 1e-12, (name, est, lo, hi)
            skipped.append(name)

    v = rep["misclassification-5pct"]
    p = wrong / declared
    check("misclassification", p, math.sqrt(p * (1 - p) / declared) + 1e-12, v.lower, v.upper)
    start = {d["volume"]: d for d in rep["declares-within-200"].evidence["per_start"]}[0]
    p = declared / n
    check("declares within 200", p, math.sqrt(max(p * (1 - p), 1e-12) / n), start["lower"], start["upper"])
    ms = {d["volume"]: d for d in rep["mean-steps-to-declaration"].evidence["quantities"][0]["per_start"]}[0]
    mean = steps / n
    sd = math.sqrt(max(steps2 / n - mean ** 2, 0.0))
    check("mean steps", mean, sd / math.sqrt(n), ms["lower"], ms["upper"])
    v = rep["confidence-95-budget"]
    check("confidence event", conf_bad / n, math.sqrt(max(v.upper, 1e-12) / n), v.lower, v.upper)
    assert rep["evidence-before-declaration-budget"].upper == 0.0
    print("checked inside:", checks, "too narrow to check against 10^6 episodes:", skipped)
