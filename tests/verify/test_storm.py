"""Storm's second opinion (`verify.storm`): Storm, on the same abstraction, agrees with every
interval the verifier proves on both committed policies and on the seeded defects; in exact
arithmetic on the small models with no tolerance at all; the exact closed loops of the small
models (no abstraction) lie inside every proved interval; a perturbed hyperedge in our
iteration's input is caught; the command exits 3 when the engines disagree and 2 without
stormpy."""
from __future__ import annotations

import dataclasses
import json
import math
import sys
from fractions import Fraction
from importlib.util import find_spec
from pathlib import Path

import numpy as np
import pytest

from lifedet.cli import main
from lifedet.model import ActionKind, build_model
from lifedet.policy import open_policy
from verify.abstraction import iteration as IV
from verify.properties import KINDS
from verify.specs import Property, Severity, open_specs
from verify.subject import Budget, Scope, Subject
from verify.verdict import Status

ROOT = Path(__file__).resolve().parents[2]
POLICIES = ROOT / "reports" / "policies"
needs_storm = pytest.mark.skipif(find_spec("stormpy") is None,
                                 reason="Storm's Python bindings are not installed (pip install 'lifedet[storm]')")


def _prop(pid: str, kind: str, scope: str, **params) -> Property:
    return Property(pid, kind, Scope(scope), Severity.MAJOR, "", params)


def _opinions(s: Subject, props, exact: bool = False):
    """(verdict, comparisons) per property: the checker, then Storm on what it computed."""
    from verify import storm

    out = {}
    byid = {p.id: p for p in props}
    for p in props:
        v = KINDS[p.kind].check(s, p, byid)
        out[p.id] = (v, storm.check_verdict(s, p, v, byid, exact=exact))
    return out


def _interval_kinds(mp: dict, horizon: int, scope: str = "resets", k: int = 2) -> list[Property]:
    """One property of every kind with an interval."""
    return [_prop("mis", "misclassification_bound", scope, epsilon=0.05),
            _prop("within", "declares_within", scope, steps=horizon, probability=0.5),
            _prop("steps", "mean_steps_to_declaration", scope, max_steps=50, max_volume=10),
            _prop("conf", "declaration_confidence", scope, min_posterior=mp, horizon=horizon, max_probability=0.5),
            _prop("conf-sample", "declaration_confidence", scope, min_posterior=mp, horizon="sample",
                  max_probability=0.5),
            _prop("evidence", "evidence_before_declaration", scope, min_outcomes=k, horizon=horizon,
                  max_probability=0.5),
            _prop("feasible", "feasible_actions", scope),
            _prop("threshold", "threshold_structure", scope, horizon=horizon, max_probability=0.5)]


# -- without stormpy ------------------------------------------------------------------------


def test_without_stormpy_the_flag_exits_2_with_the_install_command(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "stormpy", None)  # `import stormpy` raises ImportError
    code = main(["verify", str(POLICIES / "orbilander-lambda-0.72.npz"), "--second-opinion", "storm"])
    err = capsys.readouterr().err
    assert code == 2
    assert "--second-opinion storm" in err and "pip install 'lifedet[storm]'" in err


def test_report_without_stormpy_exits_2_too(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "stormpy", None)
    code = main(["report", str(POLICIES / "orbilander-lambda-0.72.npz"), "--second-opinion", "storm",
                 "-o", str(tmp_path / "r.html")])
    assert code == 2 and "pip install 'lifedet[storm]'" in capsys.readouterr().err
    assert not (tmp_path / "r.html").exists()


# -- the small models: exact arithmetic, no tolerance -----------------------------------------


@pytest.fixture(scope="module")
def tiny(tiny_mission):
    from lifedet import solvers

    model = build_model(tiny_mission)
    sol = solvers.run(model, "sarsop", precision=1e-6, timeout=60)
    return tiny_mission, model, sol.to_policy(model, tiny_mission)


@pytest.fixture(scope="module")
def tiger(tiger_mission, tiger_model):
    from lifedet import solvers

    sol = solvers.run(tiger_model, "sarsop", precision=1e-6, timeout=60)
    return tiger_mission, tiger_model, sol.to_policy(tiger_model, tiger_mission)


TINY_MP = {"biotic": 0.995, "abiotic": 0.995}  # it declares e.g. biotic at 0.9918: not trivial


@needs_storm
def test_exact_storm_agrees_with_every_interval_on_the_capacity_3_model(tiny):
    from verify import storm

    mission, model, policy = tiny
    s = Subject(model, policy, mission, thresholds=(0.995, 0.005))
    props = _interval_kinds(TINY_MP, 12)
    seen = 0
    for pid, (v, comps) in _opinions(s, props, exact=True).items():
        assert comps, pid
        for c in comps:
            assert c.storm.exported.exact and c.storm.exported.tolerance() == (0.0, 0.0)
            assert c.agree, (pid, c.problems)
            lo, hi = c.query.interval()
            smin, smax = c.storm_interval()
            assert lo <= smin <= smax <= hi
            # the float model (Storm's binary format) gives the exact values within its tolerance
            f = storm.compare(c.query, storm.check(c.query))
            rel, _ = f.storm.exported.tolerance()
            for a, b in zip(f.storm_interval(), (smin, smax)):
                assert abs(a - b) <= max(rel, storm.PRECISION) * 2 * abs(b), (pid, a, b)
            assert f.agree
            seen += 1
    assert seen == len(props) + 1  # mean steps has two quantities (steps and volume)


TIGER_MP = {"tiger-left": 0.98, "tiger-right": 0.98}  # it opens the door at 0.9698: a bad event


@needs_storm
def test_exact_storm_agrees_with_every_interval_on_tiger(tiger):
    mission, model, policy = tiger
    s = Subject(model, policy, mission, thresholds=(0.98, 0.02))
    props = [p for p in _interval_kinds(TIGER_MP, 10, "reachable") if p.id not in ("steps",)]
    props.append(_prop("steps", "mean_steps_to_declaration", "reachable", max_steps=50))
    for pid, (v, comps) in _opinions(s, props, exact=True).items():
        assert len(comps) == 1, pid
        assert comps[0].agree, (pid, comps[0].problems)


def _chains(model, policy, starts, mp, k):
    """The exact closed loop: declarations reset (events) or end the sample."""
    from verify import storm

    names = model.hidden_states

    def below(x, b, a, n):
        y = int(model.declares[a])
        if y < 0 or names[y] not in mp:
            return False
        return (b if y == 1 else 1 - b) < Fraction(mp[names[y]])

    def declares(x, b, a, n):
        return model.kind[a] == ActionKind.DECLARE

    def early(x, b, a, n):
        return declares(x, b, a, n) and n < k

    reset = storm.exact_closed_loop(model, policy, starts, labels={"below": below, "early": early,
                                                                    "declares": declares}, counter=k)
    end = storm.exact_closed_loop(model, policy, starts, labels={"below": below, "declares": declares},
                                  declarations="end")
    return reset, end


@needs_storm
@pytest.mark.parametrize("which", ["tiny", "tiger"])
def test_exact_closed_loop_lies_inside_every_proved_interval(which, tiny, tiger):
    """No abstraction: the closed loop's reachable beliefs as exact rationals, checked by Storm
    in exact arithmetic; every proved interval (per start point) contains its value."""
    mission, model, policy = tiny if which == "tiny" else tiger
    mp, N, k = (TINY_MP, 12, 2) if which == "tiny" else (TIGER_MP, 10, 3)  # Tiger listens twice at least
    scope = "resets" if which == "tiny" else "reachable"
    starts = list(range(model.n_volumes)) if scope == "resets" else [0]
    s = Subject(model, policy, mission, thresholds=tuple(sorted({mp[n] for n in mp} | {1 - mp[n] for n in mp})))
    reset, end = _chains(model, policy, starts, mp, k)
    exact = {"mis": end.check('P=? [F "wrong"]'),
             "within": end.check(f'P=? [F<={N - 1} "declares"]'),
             "steps": end.check('R{"steps"}=? [F "end"]'),
             "conf": reset.check(f'P=? [F<={N - 1} "below"]'),
             "conf-sample": end.check('P=? [F "below"]'),
             "evidence": reset.check(f'P=? [F<={N - 1} "early"]')}
    props = {p.id: p for p in _interval_kinds(mp, N, scope, k)}
    nontrivial = 0
    for pid, values in exact.items():
        v = KINDS[props[pid].kind].check(s, props[pid], {})
        per = v.evidence.get("per_start") or (v.evidence.get("probability") or {}).get("per_start") \
            or v.evidence["quantities"][0]["per_start"]
        got = {d["volume"]: d for d in per}
        for x, e in zip(starts, values):
            assert got[x]["lower"] <= e <= got[x]["upper"], (which, pid, x, float(e), got[x])
        worst = max(values) if pid != "within" else min(values)
        assert v.lower <= worst <= v.upper
        nontrivial += 0 < worst < 1 or pid == "steps"
    assert nontrivial >= 5  # the checks are not all about 0 and 1 (Tiger: conf-sample is 1)


@needs_storm
def test_exact_closed_loop_reproduces_first_step_analysis(default_mission, default_model):
    """An independent exact value: the volume-3 policy of the self-check (accumulate below 3,
    declare biotic at 3 at the prior), P(bad within 200 steps) by first-step analysis in
    rationals, equals Storm's exact value on the exact closed loop — to the last digit."""
    from verify import storm
    from verify.selfcheck import _volume3_exact

    m = default_model
    bio, abio = (int(a) for a in np.flatnonzero(m.kind == ActionKind.DECLARE)[::-1])
    from lifedet.policy import assemble

    X = m.n_volumes
    action = np.array([m.accumulate if x < 3 else bio if x == 3 else abio for x in range(X)])
    policy = assemble(np.zeros((X, 2)), action, np.arange(X), model=m, mission_toml=default_mission.text,
                      solver={"name": "hand-built"})
    chain = storm.exact_closed_loop(m, policy, [0], labels={"bad": lambda x, b, a, n: a == bio})
    assert chain.check('P=? [F<=199 "bad"]') == [_volume3_exact(m, 200)]


# -- the committed policies and the seeded defects --------------------------------------------


def _interval_ids(report) -> set[str]:
    ids = {r.prop.id for r in report.rows if r.verdict.lower is not None}
    for r in report.rows:  # robust_to re-checks: their sub-verdicts have intervals
        for v in r.verdict.evidence.get("verdicts", []) if r.prop.kind == "robust_to" else []:
            if (v.get("bounds") or {}).get("lower") is not None:
                ids.add(f"{r.prop.id}/{v['id']}")
    return ids


@needs_storm
def test_lambda_072_agrees_on_every_interval_and_the_report_shows_it(tmp_path, capsys):
    """The issue's 'done when': the command on the committed λ = 0.72 policy with the shipped
    specs shows Storm's interval beside ours for every property with an interval, they agree,
    and the JSON and the report's tool-confidence section carry Storm's numbers."""
    pol = POLICIES / "orbilander-lambda-0.72.npz"
    code = main(["verify", str(pol), str(ROOT / "specs"), "--second-opinion", "storm",
                 "--json-out", str(tmp_path / "v.json"), "--html", str(tmp_path / "r.html")])
    out = capsys.readouterr().out
    assert code == 1  # the default policy's known violations, not a tool error
    rep = json.loads((tmp_path / "v.json").read_text())
    op = rep["second_opinion"]
    assert op["agree"] and rep["exit_code"] == 1
    want = {v["id"] for v in rep["verdicts"] if v["bounds"] is not None}
    want |= {f"{v['id']}/{w['id']}" for v in rep["verdicts"] if v["kind"] == "robust_to"
             for w in v["evidence"]["verdicts"] if w["bounds"] is not None}
    assert {r["id"] for r in op["rows"]} == want and len(want) >= 14
    by = {v["id"]: v for v in rep["verdicts"]}
    for r in op["rows"]:
        if r["id"] in by:  # the row is the verdict's interval
            assert (r["ours"]["lower"], r["ours"]["upper"]) == (by[r["id"]]["bounds"]["lower"],
                                                                by[r["id"]]["bounds"]["upper"])
    mis = next(r for r in op["rows"] if r["id"] == "misclassification-5pct")
    assert 0 < mis["storm"]["min"] < mis["storm"]["max"] < 0.05  # a real number, not a trivial one
    assert "second opinion (Storm" in out and "every proved interval contains Storm's value" in out
    page = (tmp_path / "r.html").read_text()
    tool = page[page.index('id="tool"'):page.index('id="provenance"')]
    assert "Second opinion: Storm" in tool and "Every proved interval contains Storm" in tool
    assert all(i in tool for i in want)


@needs_storm
def test_report_second_opinion_shows_storm_and_a_disagreement_fails_the_tool_check(monkeypatch, tmp_path, capsys):
    """`lifedet report --second-opinion storm`: the page a board signs carries Storm's numbers;
    an engine that under-states its bounds makes the banner TOOL CHECK FAILED and the exit 3."""
    specs = tmp_path / "specs.toml"
    specs.write_text('[[property]]\nid = "mis"\nkind = "misclassification_bound"\nscope = "reachable"\n'
                     'severity = "major"\nepsilon = 0.05\ndescription = "d"\n')
    pol = str(POLICIES / "orbilander-lambda-0.72.npz")
    assert main(["report", pol, str(specs), "--second-opinion", "storm", "--no-selfcheck",
                 "-o", str(tmp_path / "ok.html")]) == 0
    page = (tmp_path / "ok.html").read_text()
    assert "Second opinion: Storm" in page and "Every proved interval contains Storm" in page
    real = IV.unbounded

    def halved(*args, **kw):
        b = real(*args, **kw)
        return IV.Bounds(b.lower * 0.5, b.upper * 0.5, b.iterations, b.converged)

    monkeypatch.setattr(IV, "unbounded", halved)
    assert main(["report", pol, str(specs), "--second-opinion", "storm", "--no-selfcheck",
                 "-o", str(tmp_path / "bad.html")]) == 3
    assert "TOOL CHECK FAILED" in (tmp_path / "bad.html").read_text()
    capsys.readouterr()


@needs_storm
@pytest.mark.slow
def test_lambda_0935_agrees_on_every_interval():
    from verify.run import verify_policy

    rep = verify_policy(open_policy(POLICIES / "orbilander-lambda-0.935.npz"), open_specs(ROOT / "specs"), second_opinion="storm")
    op = rep.meta["second_opinion"]
    assert op["agree"], op["disagreements"]
    assert {r["id"] for r in op["rows"]} == _interval_ids(rep)
    assert rep.exit_code == 1


@needs_storm
def test_seeded_defects_agree(default_mission, default_model, solved_072):
    """The self-check's seeded defects (an infeasible instrument at the start, a biotic
    declaration at the prior, the volume-3 policy of known probability): Storm agrees with
    every interval, and on the volume-3 policy its value is the exact probability."""
    from verify import selfcheck as SC

    _, _, _, policy = solved_072
    m = default_model
    inst = np.flatnonzero(m.kind == ActionKind.INSTRUMENT)
    heavy = int(inst[np.argmax(m.use[inst])])
    decl = {int(m.declares[a]): int(a) for a in np.flatnonzero(m.kind == ActionKind.DECLARE)}
    X = m.n_volumes
    from lifedet.policy import assemble

    vol3 = assemble(np.zeros((X, 2)), np.array([m.accumulate if x < 3 else decl[1] if x == 3 else decl[0]
                                                for x in range(X)]), np.arange(X), model=m,
                    mission_toml=policy.mission_toml, solver={"name": "selfcheck"})
    mp = {"biotic": 0.95}
    cases = [(SC._with_actions(policy, m, {0: heavy}), [_prop("f", "feasible_actions", "reachable")]),
             (SC._with_actions(policy, m, {0: decl[1]}),
              [_prop("c", "declaration_confidence", "reachable", min_posterior=mp),
               _prop("e", "evidence_before_declaration", "reachable", min_outcomes=1)]),
             (vol3, [_prop("v3", "declaration_confidence", "reachable", min_posterior=mp, horizon=200,
                           max_probability=1e-6)])]
    for bad, props in cases:
        s = Subject(m, bad, default_mission, budget=Budget(smt=False, refinements=1), thresholds=(0.95, 0.05))
        for pid, (v, comps) in _opinions(s, props).items():
            assert v.status == Status.VIOLATED and len(comps) == 1, pid
            assert comps[0].agree, (pid, comps[0].problems)
    smin, smax = comps[0].storm_interval()
    exact = float(SC._volume3_exact(m, 200))
    rel, _ = comps[0].storm.exported.tolerance()
    assert abs(smin - exact) <= 4 * rel * exact and abs(smax - exact) <= 4 * rel * exact


# -- a wrong interval is caught ---------------------------------------------------------------


def _perturbed(q, factor: float):
    """The query with our bounds recomputed on an abstraction whose heaviest hyperedge out of
    the worst start cell has its probabilities scaled by `factor` (Storm keeps the original)."""
    ab = q.graph
    c = int(q.starts[np.argmax(q.upper)])
    h = np.arange(ab.hstart[c], ab.hstart[c + 1])
    hh = int(h[np.argmax(ab.p_hi[h])])
    p_lo, p_hi = ab.p_lo.copy(), ab.p_hi.copy()
    p_lo[hh] *= factor
    p_hi[hh] *= factor
    bad = dataclasses.replace(ab, p_lo=p_lo, p_hi=p_hi)
    can = q.active.astype(float)
    cut = np.zeros(ab.n_cells, dtype=bool)
    cut[ab.partition.prior_cell] = True
    bd = IV.unbounded(bad, q.active, q.absorbing, q.absorb_lo, q.absorb_hi, can, cut)
    return dataclasses.replace(q, lower=np.clip(bd.lower[q.starts], 0, 1), upper=np.clip(bd.upper[q.starts], 0, 1),
                               reported=None)


@needs_storm
@pytest.mark.parametrize("exact,factor", [(True, 0.5), (True, 1.5), (False, 0.5), (False, 1.5)])
def test_a_perturbed_hyperedge_makes_the_comparison_fail(tiny, solved_072, exact, factor):
    """A deliberately wrong interval: one hyperedge of our iteration's input scaled (less
    probability: our upper bound falls below Storm's maximum; more: our lower bound rises above
    Storm's minimum). In exact arithmetic on the capacity-3 model, in floats at λ = 0.72."""
    from verify import storm

    if exact:
        mission, model, policy = tiny
        s = Subject(model, policy, mission, thresholds=(0.995, 0.005))
    else:
        mission, model, _, policy = solved_072
        s = Subject(model, policy, mission, thresholds=(0.95, 0.05))
    p = _prop("mis", "misclassification_bound", "reachable", epsilon=0.05)
    v = KINDS[p.kind].check(s, p, {})
    (q,) = storm.queries(s, p, v)
    sv = storm.check(q, exact)
    assert storm.compare(q, sv).agree
    wrong = _perturbed(q, factor)
    c = storm.compare(wrong, sv)
    assert not c.agree
    side = "upper bound" if factor < 1 else "lower bound"
    assert any(side in msg for msg in c.problems), c.problems


@needs_storm
def test_a_disagreement_is_an_internal_error(monkeypatch, tmp_path, capsys):
    """An iteration that under-states its upper bounds (a bug simulated in the engine every
    checker and the second opinion read): Storm contradicts it, the command exits 3 with
    "second opinion disagrees" and the JSON says so."""
    real = IV.unbounded

    def halved(*args, **kw):
        b = real(*args, **kw)
        return IV.Bounds(b.lower * 0.5, b.upper * 0.5, b.iterations, b.converged)

    monkeypatch.setattr(IV, "unbounded", halved)
    specs = tmp_path / "specs.toml"
    specs.write_text('[[property]]\nid = "mis"\nkind = "misclassification_bound"\nscope = "reachable"\n'
                     'severity = "major"\nepsilon = 0.05\ndescription = "d"\n')
    code = main(["verify", str(POLICIES / "orbilander-lambda-0.72.npz"), str(specs), "--second-opinion", "storm",
                 "--json-out", str(tmp_path / "v.json")])
    err = capsys.readouterr().err
    assert code == 3 and "second opinion disagrees" in err and "mis" in err
    rep = json.loads((tmp_path / "v.json").read_text())
    assert rep["exit_code"] == 3 and not rep["second_opinion"]["agree"]
    row = rep["second_opinion"]["rows"][0]
    assert any("below Storm's maximum" in p for p in row["problems"])


@needs_storm
def test_a_verdict_interval_that_is_not_the_iterations_is_flagged(tiny):
    """If the re-derived quantity is not the verdict's (a checker changed, the second opinion
    did not), the comparison says so instead of comparing something else."""
    from verify import storm

    mission, model, policy = tiny
    s = Subject(model, policy, mission, thresholds=(0.995, 0.005))
    p = _prop("within", "declares_within", "resets", steps=12, probability=0.5)
    v = KINDS[p.kind].check(s, p, {})
    other = dataclasses.replace(v, upper=v.upper * (1 - 1e-9))
    (c,) = storm.check_verdict(s, p, other, {})
    assert not c.agree and "not the re-derived iteration" in c.problems[-1]


@needs_storm
def test_float_tolerance_is_far_below_the_intervals_it_checks():
    """The stated float tolerance: bounded ((1 + (m+1)·2^-53)^K − 1) and unbounded
    (FLOAT_UPDATES·(m+1)·2^-53), both relative."""
    from verify import storm

    ex = storm.Export(None, np.zeros(0), ("", ""), False, 399, 1, 1, 1, 100, 0.0)
    rel, ab = ex.tolerance()
    assert rel == pytest.approx(399 * 101 * 2.0 ** -53, rel=1e-6) and ab < 1e-300
    rel_u, _ = dataclasses.replace(ex, steps=None).tolerance()
    assert rel_u == pytest.approx(storm.FLOAT_UPDATES * 101 * 2.0 ** -53) and rel_u < 1e-8
    assert dataclasses.replace(ex, exact=True).tolerance() == (0.0, 0.0)
    assert math.isfinite(rel)
