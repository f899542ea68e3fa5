"""`lifedet check-executor` / `verify.executor`: the generated C module, compiled with `cc`,
is proved equal to the verified regions and bit-identical to lifedet's belief update for the
default policies and for hand-built ones with point regions and ties; an altered breakpoint
(one ulp), a swapped action, an altered LLR, a foreign policy or a warning is caught."""
from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import pytest

from lifedet import executor as E
from lifedet.cli import main
from lifedet.errors import ExitCode, InputError
from verify.executor import ULP_BOUND, ExecutorCheck, check_executor

needs_cc = pytest.mark.skipif(shutil.which("cc") is None,
                              reason="no C compiler: `cc` is not on PATH (the checker compiles the module)")



def _export(policy, root: Path, name: str = "p.npz") -> tuple[Path, Path]:
    root.mkdir(parents=True, exist_ok=True)
    path = root / name
    policy.save(path)
    E.export_executor(path, root / "out")
    return root / "out", path


@pytest.fixture(scope="module")
def exported_072(solved_072, tmp_path_factory):
    """(module folder, policy path, tables) of the default λ = 0.72 policy."""
    _, model, _, policy = solved_072
    out, path = _export(policy, tmp_path_factory.mktemp("exec072"))
    return out, path, E.build_tables(policy, model)


def _mutated(src: Path, tmp_path: Path, edit) -> Path:
    dst = tmp_path / "mutated"
    shutil.copytree(src, dst)
    c = dst / "lifedet_executor.c"
    text = c.read_text()
    new = edit(text)
    assert new != text
    c.write_text(new)
    return dst


def _separating_entry(t: E.Tables) -> tuple[int, int]:
    """(volume, entry) of an interior threshold between two different actions."""
    for x in range(1, t.n_volumes):
        s, e = int(t.region_start[x]), int(t.region_start[x + 1])
        for k in range(s + 1, e - 1):
            if t.above_action[k] != t.above_action[k - 1]:
                return x, k
    raise AssertionError("no interior threshold")


@needs_cc
def test_the_default_072_policy_is_equal(exported_072):
    out, path, t = exported_072
    res = check_executor(out, path)
    assert isinstance(res, ExecutorCheck)
    assert res.ok, res.render()
    assert res.n_differences == 0 and res.ulp_bound == ULP_BOUND == 0
    assert res.sha256 == E.find_module(out).sha256 and res.policy_sha256 == E.sha256_file(path)
    assert res.breakpoints > 100 and res.cell_boundaries > 50_000 and res.update_queries > 1_000_000
    assert res.code_bytes and res.table_bytes and res.code_bytes < 4000
    assert E.sha256_file(path) in res.identity
    d = res.as_dict()
    assert d["ok"] and d["sha256"] == res.sha256 and d["differences"] == []
    assert "EQUAL" in res.render()


@needs_cc
@pytest.mark.slow
def test_the_default_0935_policy_is_equal(solved_0935, tmp_path):
    _, _, _, policy = solved_0935
    out, path = _export(policy, tmp_path)
    assert main(["check-executor", str(out), str(path)]) == ExitCode.OK


@needs_cc
@pytest.mark.parametrize("direction", [math.inf, -math.inf])
def test_a_breakpoint_one_ulp_off_is_caught(exported_072, tmp_path, capsys, direction):
    out, path, t = exported_072
    x, k = _separating_entry(t)
    old = E.hexlit(float(t.threshold[k]))
    new = E.hexlit(math.nextafter(float(t.threshold[k]), direction))
    mut = _mutated(out, tmp_path, lambda s: re.sub(rf"^    {re.escape(old)},(?= +/\* \[{k}\])", f"    {new},",
                                                   s, count=1, flags=re.M))
    assert main(["check-executor", str(mut), str(path), "--json"]) == ExitCode.VIOLATION
    captured = capsys.readouterr()
    assert f"action: volume {x}, log-odds" in captured.err and "expected" in captured.err and "C gives" in captured.err
    res = json.loads(captured.out)
    assert not res["ok"] and res["differences"][0]["volume"] == x and res["differences"][0]["what"] == "action"
    assert res["n_differences"] == 1  # exactly the double between the true and the altered threshold


@needs_cc
def test_a_swapped_action_is_caught(exported_072, tmp_path):
    out, path, t = exported_072
    x, k = _separating_entry(t)
    s = int(t.region_start[x])
    acts = [int(v) for v in t.above_action[s:int(t.region_start[x + 1])]]
    i = k - s
    swapped = acts.copy()
    swapped[i - 1], swapped[i] = acts[i], acts[i - 1]

    def edit(text: str) -> str:
        arr = text.index("lifedet_above_action[LIFEDET_N_REGION_ENTRIES] = {")
        line = f"    /* x={x} */ " + ", ".join(map(str, acts)) + ","
        j = text.index(line, arr)
        return text[:j] + f"    /* x={x} */ " + ", ".join(map(str, swapped)) + "," + text[j + len(line):]

    res = check_executor(_mutated(out, tmp_path, edit), path)
    assert not res.ok
    assert {d.volume for d in res.differences if d.what == "action"} == {x}
    # the message names both actions
    d = next(d for d in res.differences if d.what == "action")
    assert d.expected != d.actual and f"expected {d.expected}" in d.message and f"C gives {d.actual}" in d.message


@needs_cc
def test_an_llr_one_ulp_off_is_caught(exported_072, solved_072, tmp_path):
    out, path, t = exported_072
    model = solved_072[1]
    sms = model.action_index("SMS")
    g = int(t.group_start[sms]) + 3
    old, new = E.hexlit(float(t.group_llr[g])), E.hexlit(math.nextafter(float(t.group_llr[g]), math.inf))

    def edit(text: str) -> str:
        a = text.index("/* SMS: groups")
        return text[:a] + text[a:].replace(old + ",", new + ",", 1)

    res = check_executor(_mutated(out, tmp_path, edit), path)
    assert not res.ok
    whats = {d.what for d in res.differences}
    assert whats == {"table", "update"}
    upd = next(d for d in res.differences if d.what == "update")
    assert upd.message.startswith("SMS outcome") and "expected UPDATED" in upd.message


@needs_cc
def test_a_foreign_policy_warnings_and_library_calls_are_caught(hand_policy, exported_072, solved_072, default_mission, tmp_path):
    out, path, _ = exported_072
    model = solved_072[1]
    other = tmp_path / "other.npz"
    hand_policy(model, default_mission, {}).save(other)
    res = check_executor(out, other)
    assert not res.ok and "identity" in {d.what for d in res.differences}
    # a warning under -Werror is a failing build, named
    warn = _mutated(out, tmp_path / "w", lambda s: s.replace("    double l, s;\n", "    double l, s, unused;\n", 1))
    res = check_executor(warn, path)
    assert [d.what for d in res.differences] == ["build"] and "warning-free" in res.differences[0].message
    # a libm call is not self-contained
    libm = _mutated(out, tmp_path / "m", lambda s: s.replace("            *logodds = l + s;",
                                                              "            *logodds = l + exp(s) - exp(s) + s;", 1))
    res = check_executor(libm, path)
    assert "symbols" in {d.what for d in res.differences}
    assert any("exp" in d.message for d in res.differences if d.what == "symbols")


@needs_cc
def test_hand_built_point_regions_and_ties_are_exported_correctly(hand_policy, default_model, default_mission, tmp_path):
    pol = hand_policy(default_model, default_mission, {
        0: [([1.0, 0.0], "declare-abiotic"), ([1.0, 2.0], "HRMS")],  # point region {b = 0}
        1: [([0.0, 1.0], "declare-biotic"), ([2.0, 1.0], "accumulate")],  # point region {b = 1}
        2: [([0.5, 0.5], "SMS"), ([1.0, 0.0], "declare-abiotic"), ([0.0, 1.0], "declare-biotic")],  # tie at 1/2
        3: [([0.75, 0.75], "ESA"), ([1.0, 0.0], "declare-abiotic"), ([0.0, 3.0], "declare-biotic")],  # tie at 1/4
        4: [([1.0, 0.0], "declare-abiotic"), ([0.2, 0.9], "Microscope"), ([0.2, 0.9], "Nanopore"),
            ([0.0, 1.0], "declare-biotic")],  # duplicate rows
        5: [([1.0, 0.0], "declare-abiotic"), ([0.0, 1e-300], "declare-biotic")],  # region at b > 1 - 1e-300
        6: [([1e-300, 0.0], "declare-abiotic"), ([0.0, 1.0], "declare-biotic")],  # region at b < 1e-300
    })
    out, path = _export(pol, tmp_path)
    res = check_executor(out, path)
    assert res.ok, res.render()
    assert any("float regions" in n for n in res.notes)  # volume 5: lifedet.policy cannot see it


@needs_cc
def test_the_reset_prior_rule(hand_policy, default_model, default_mission, tmp_path):
    from lifedet import mission as M
    from lifedet.model import build_model

    mission = M.loads(default_mission.text.replace('zero_likelihood = "keep_belief"',
                                                   'zero_likelihood = "reset_prior"'))
    model = build_model(mission, likelihoods=default_model.likelihoods)
    assert model.zero_likelihood == "reset_prior"
    out, path = _export(hand_policy(model, mission, {}), tmp_path)
    res = check_executor(out, path)
    assert res.ok, res.render()


def test_unusable_input_exits_2(exported_072, tmp_path, capsys):
    out, path, _ = exported_072
    assert main(["check-executor", str(tmp_path), str(path)]) == ExitCode.INPUT
    assert "no lifedet executor" in capsys.readouterr().err
    assert main(["check-executor", str(out), str(tmp_path / "none.npz")]) == ExitCode.INPUT
    assert main(["check-executor", str(out), str(path), "--cc", "no-such-compiler-here"]) == ExitCode.INPUT
    assert "no C compiler" in capsys.readouterr().err
    with pytest.raises(InputError):
        check_executor(tmp_path / "missing", path)


def test_the_harness_is_byte_identical_to_the_pre_template_one():
    import hashlib

    from verify.executor import _harness

    want = json.loads((Path(__file__).resolve().parents[1] / "data" / "executor-golden.json").read_text())["harness"]
    assert {p: hashlib.sha256(_harness(p).encode()).hexdigest() for p in want} == want
