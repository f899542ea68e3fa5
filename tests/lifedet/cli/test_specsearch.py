"""The λ search of `lifedet solve --specs`: the search logic on a synthetic verdict curve
(where the answer is known), and the command on the real default mission (every candidate
verified; the written policy re-verified from its file by `lifedet verify`)."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

from lifedet.cli import main
from lifedet.cli import specsearch as S
from verify.specs import Severity


def _fake(fails: dict[str, tuple[str, float, float]], calls: list[float]):
    """An evaluator whose property `id` (of `kind`) fails outside [ok_lo, ok_hi] of λ."""

    def evaluate(lam: float) -> S.Candidate:
        calls.append(lam)
        rows = []
        for pid, (kind, ok_lo, ok_hi) in fails.items():
            bad = not ok_lo <= lam <= ok_hi
            rows.append(SimpleNamespace(prop=SimpleNamespace(id=pid, kind=kind, severity=Severity.MAJOR),
                                        blocking=bad, verdict=SimpleNamespace(status=SimpleNamespace(
                                            name="VIOLATED" if bad else "PROVED"))))
        rep = SimpleNamespace(rows=rows, exit_code=int(any(r.blocking for r in rows)))
        sol = SimpleNamespace(root_lower=np.zeros(1), root_upper=np.zeros(1), root_gap=0.0, stop_reason="precision")
        c = S.Candidate(lam, None, sol, rep, 0.0, tuple(r.prop.id for r in rows if r.blocking))
        c.push, c.reasons = S.direction(rep)
        return c

    return evaluate


def test_the_passing_lambda_nearest_the_missions_is_found_to_the_tolerance():
    calls: list[float] = []
    ev = _fake({"err": ("misclassification_bound", 0.8137, 1.0), "time": ("mean_steps_to_declaration", 0.0, 0.95)}, calls)
    res = S.search(ev, 0.72, stream=None)
    assert res.found and 0.8137 <= res.best.lam <= 0.8137 + S.TOLERANCE
    assert any(0.8137 - S.TOLERANCE <= c.lam < 0.8137 and not c.passes for c in res.tried)  # the bracket's other end
    assert calls == sorted(set(calls), key=calls.index) and len(calls) <= S.MAX_CANDIDATES  # no λ twice
    # downwards: declarations too slow at the mission's λ
    res = S.search(_fake({"time": ("declares_within", 0.0, 0.6012)}, []), 0.935, stream=None)
    assert res.found and 0.6012 - S.TOLERANCE <= res.best.lam <= 0.6012
    # the mission's own λ passes: one candidate
    calls.clear()
    assert S.search(ev, 0.9, stream=None).best.lam == 0.9 and calls == [0.9]


def test_no_passing_lambda_keeps_the_closest_and_says_why():
    # errors need λ ≥ 0.9, time needs λ ≤ 0.85: nothing passes; the search ends between them
    ev = _fake({"err": ("misclassification_bound", 0.9, 1.0), "time": ("declares_within", 0.0, 0.85)}, [])
    res = S.search(ev, 0.72, stream=None)
    assert not res.found and "no λ on this reward" in res.why
    assert len(res.best.blocking) == 1 and 0.85 - 0.01 <= res.best.lam <= 0.9 + 0.01
    # opposite requests at the mission's λ itself: no search, the reason names both
    res = S.search(_fake({"err": ("misclassification_bound", 0.9, 1.0), "time": ("declares_within", 0.0, 0.6)}, []),
                   0.72, stream=None)
    assert not res.found and "opposite" in res.why and len(res.tried) == 1
    # a failing kind λ does not trade: no search
    res = S.search(_fake({"f": ("feasible_actions", 2.0, 3.0)}, []), 0.72, stream=None)
    assert not res.found and "no failing property is one λ trades" in res.why
    # the bound of λ is reached
    res = S.search(_fake({"err": ("misclassification_bound", 0.999, 1.0)}, []), 0.72, stream=None)
    assert not res.found and f"λ reached {S.LAM_MAX:g}" in res.why


SPEC = """
[[property]]
id = "errors-{eps}"
kind = "misclassification_bound"
scope = "reachable"
severity = "major"
epsilon = {eps}
paired_with = "declares-within-200"

[[property]]
id = "declares-within-200"
kind = "declares_within"
scope = "reachable"
severity = "major"
steps = 200
probability = 0.99

[[property]]
id = "mean-steps"
kind = "mean_steps_to_declaration"
scope = "reachable"
severity = "major"
max_steps = {steps}
"""


def test_solve_specs_on_the_default_mission(tmp_path, capsys):
    """From the operational start the unconstrained optimum's first declaration is wrong with
    probability 5.3e-4 at λ 0.72, 4.1e-4 at 0.8, 2.2e-4 at 0.9 (proved bounds): a limit of 3e-4
    must make the search raise λ until an independent `lifedet verify` of the written file
    proves it, with a failing candidate within the tolerance below. Mean steps grow with λ
    (3.12 at 0.72, 3.14 at 0.8): a limit of 3.10 on them as well fails at once both ways."""
    spec = tmp_path / "tight.toml"
    spec.write_text(SPEC.format(eps=3e-4, steps=50))
    out = tmp_path / "p.npz"
    code = main(["solve", "--precision", "1e-3", "--specs", str(spec), "-o", str(out), "--json"])
    s = json.loads(capsys.readouterr().out)
    assert code == 0 and s["found"] and s["mission_lambda"] == 0.72 and 0.8 < s["lambda"] < 0.9
    lams = [c["lambda"] for c in s["candidates"]]
    assert lams[0] == 0.72 and not s["candidates"][0]["passes"]
    below = [c for c in s["candidates"] if not c["passes"] and s["lambda"] - S.TOLERANCE <= c["lambda"] < s["lambda"]]
    assert below, lams
    assert main(["verify", str(out), str(spec)]) == 0  # the file, read back, proves it
    capsys.readouterr()
    # nothing passes: at λ 0.72 fewer errors need a larger λ and fewer steps (3.12 > 3.10) a
    # smaller one (the search between two such candidates: the synthetic tests above)
    spec.write_text(SPEC.format(eps=3e-4, steps=3.10))
    code = main(["solve", "--precision", "1e-3", "--specs", str(spec), "-o", str(out), "--json", "--quiet"])
    s = json.loads(capsys.readouterr().out)
    assert code == 1 and not s["found"] and len(s["blocking"]) == 2 and "opposite" in s["why"]
    assert [c["lambda"] for c in s["candidates"]] == [0.72]
    assert main(["solve", "--precision", "1e-3", "--specs", str(spec), "-o", str(out)]) == 1  # the terminal form
    assert f"{s['blocking'][0]}: P(the first declaration" in capsys.readouterr().out
    assert main(["verify", str(out), str(spec)]) == 1  # the closest candidate, written, fails as said


def test_solve_specs_refuses_a_model_without_lambda(tmp_path, capsys):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.format(eps=0.2, steps=50))
    assert main(["solve", "--mission", "tiger", "--specs", str(spec), "-o", str(tmp_path / "p.npz")]) == 2
    assert "λ" in capsys.readouterr().err


def test_ctrl_c_stops_the_search_and_keeps_the_best_verified_candidate(tmp_path, monkeypatch, capsys):
    """A stop request during the second candidate's solve (as after Ctrl-C): exit 130, the first
    candidate (verified, failing) is written and named; during the first: its partial solve,
    marked interrupted."""
    import contextlib

    import lifedet.solvers.sarsop as sarsop
    from lifedet.policy import AlphaVectorPolicy
    from lifedet.solvers.interrupt import StopFlag

    calls = []

    @contextlib.contextmanager
    def second_is_stopped():
        calls.append(1)
        flag = StopFlag()
        flag.requested = len(calls) >= 2
        yield flag

    monkeypatch.setattr(sarsop, "stop_on_sigint", second_is_stopped)
    spec = tmp_path / "tight.toml"
    spec.write_text(SPEC.format(eps=3e-4, steps=50))
    out = tmp_path / "p.npz"
    assert main(["solve", "--precision", "1e-3", "--specs", str(spec), "-o", str(out), "--quiet"]) == 130
    err = capsys.readouterr().err
    assert "interrupted while solving λ = 0.77" in err and "λ = 0.72 (fails: errors-0.0003)" in err
    pol = AlphaVectorPolicy.load(out)
    assert pol.solver["stop_reason"] != "interrupted" and "lambda = 0.72" in pol.mission_toml
    calls.clear()
    calls.append(1)  # the first solve is stopped now
    assert main(["solve", "--precision", "1e-3", "--specs", str(spec), "-o", str(out), "--quiet"]) == 130
    assert "not verified" in capsys.readouterr().err
    assert AlphaVectorPolicy.load(out).solver["stop_reason"] == "interrupted"
