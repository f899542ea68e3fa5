"""`lifedet check-executor` / `verify.executor`: a module is proved equal to the verified policy
only if its text is the generator's (so any edit of code or tables is caught, with the first
differing line, and never compiled), and then its compiled behaviour equals the exact regions
and lifedet's belief update at every point. The compiled comparison is tested with generator
bugs (the generator itself patched to write a wrong table or code), the sandbox with hostile
modules: includes, links out of the folder, FIFOs, time and memory limits, compiler output."""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lifedet import belief as B
from lifedet import executor as E
from lifedet.cli import main
from lifedet.errors import ExitCode, InputError
from lifedet.policy import open_policy
from verify import executor as V
from verify.executor import ULP_BOUND, ExecutorCheck, check_executor

needs_cc = pytest.mark.skipif(shutil.which("cc") is None,
                              reason="no C compiler: `cc` is not on PATH (the checker compiles the module)")
SRC = "lifedet_executor.c"


def _export(policy, root: Path, name: str = "p.npz") -> tuple[Path, Path]:
    root.mkdir(parents=True, exist_ok=True)
    path = root / name
    policy.save(path)
    E.export_executor(open_policy(path), root / "out")
    return root / "out", path


@pytest.fixture(scope="module")
def exported_072(solved_072, tmp_path_factory):
    """(module folder, policy path, tables) of the default λ = 0.72 policy."""
    _, model, _, policy = solved_072
    out, path = _export(policy, tmp_path_factory.mktemp("exec072"))
    return out, path, E.build_tables(policy, model)


def _mutated(src: Path, tmp_path: Path, edit, name: str = SRC) -> Path:
    dst = tmp_path / "mutated"
    shutil.copytree(src, dst)
    c = dst / name
    text = c.read_text()
    new = edit(text)
    assert new != text
    c.write_text(new)
    return dst


def _line_of(text: str, needle: str) -> int:
    return text[:text.index(needle)].count("\n") + 1


def _separating_entry(t: E.Tables) -> tuple[int, int]:
    """(volume, entry) of an interior threshold between two different actions."""
    for x in range(1, t.n_volumes):
        s, e = int(t.region_start[x]), int(t.region_start[x + 1])
        for k in range(s + 1, e - 1):
            if t.above_action[k] != t.above_action[k - 1]:
                return x, k
    raise AssertionError("no interior threshold")


def _buggy_generator(monkeypatch, tables=None, text=None) -> None:
    """Make the generator itself wrong (its tables or its C), for export and check alike: the
    text comparison then passes and only the compiled comparison can catch the bug."""
    if tables is not None:
        build = E.build_tables
        monkeypatch.setattr(E, "build_tables", lambda *a, **k: tables(build(*a, **k)))
    if text is not None:
        render = E.render
        monkeypatch.setattr(E, "render", lambda *a, **k: {n: (text(t) if n.endswith(".c") else t)
                                                          for n, t in render(*a, **k).items()})


# ---------------------------------------------------------------------------------------------
# equal modules


@needs_cc
def test_the_default_072_policy_is_equal(exported_072):
    out, path, t = exported_072
    res = check_executor(out, open_policy(path))
    assert isinstance(res, ExecutorCheck)
    assert res.ok, res.render()
    assert res.code_equal and res.code_lines > 1000
    assert res.n_differences == 0 and res.ulp_bound == ULP_BOUND == 0
    assert res.sha256 == E.find_module(out).sha256 and res.policy_sha256 == E.sha256_file(path)
    assert res.breakpoints > 100 and res.cell_boundaries > 50_000 and res.update_queries > 1_000_000
    assert res.code_bytes and res.table_bytes and res.code_bytes < 4000
    assert E.sha256_file(path) in res.identity
    d = res.as_dict()
    assert d["ok"] and d["code_equal"] and d["sha256"] == res.sha256 and d["differences"] == []
    assert d["proved"] == list(V.PROVED) and d["assumed"] == list(V.ASSUMED)
    text = res.render()
    assert "EQUAL" in text and "IDENTICAL to the generator's output" in text
    assert "proved: the module's tables and code are byte for byte" in text and "assumed: the C compiler" in text
    rows = res.report_rows()
    assert rows["equal"] == "yes" and "byte for byte" in rows["proved"] and "compiler" in rows["assumed"]


@needs_cc
@pytest.mark.slow
def test_the_default_0935_policy_is_equal(solved_0935, tmp_path):
    _, _, _, policy = solved_0935
    out, path = _export(policy, tmp_path)
    assert main(["check-executor", str(out), str(path)]) == ExitCode.OK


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
    res = check_executor(out, open_policy(path))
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
    res = check_executor(out, open_policy(path))
    assert res.ok, res.render()


def test_provenance_strings_come_from_the_module_and_crlf_reads_as_lf(exported_072, tmp_path, monkeypatch):
    """A renamed policy file, another lifedet version and a CRLF checkout are still the
    generator's text (the recorded strings are provenance only); the text check alone is
    exercised here (the compiled comparison stubbed out)."""
    out, path, _ = exported_072
    monkeypatch.setattr(V, "_Build", _NoBuild)
    renamed = tmp_path / "renamed.npz"
    shutil.copy(path, renamed)
    crlf = tmp_path / "crlf"
    shutil.copytree(out, crlf)
    for f in crlf.iterdir():
        f.write_bytes(f.read_bytes().replace(b"\n", b"\r\n"))
    monkeypatch.setattr(E, "lifedet_version", lambda: "99.0")
    for folder in (out, crlf):
        res = check_executor(folder, open_policy(renamed))
        assert res.code_equal and res.n_differences == 0, res.render()
        assert any("generated by lifedet" in n and "99.0" in n for n in res.notes)


class _NoBuild:
    """A compiled comparison that is never reached (the text check is under test)."""

    ok, code_bytes, table_bytes = False, None, None

    def __init__(self, *args, **kwargs):
        pass


# ---------------------------------------------------------------------------------------------
# edited modules: the first differing line, exit 1, never compiled


def _code_edits(t: E.Tables, model) -> dict[str, tuple[str, str]]:
    """The four edits of the *code* that passed the old compiled comparison (issue 18): each
    as (anchor line, line inserted before it)."""
    x, k = _separating_entry(t)
    other = int(t.above_action[k - 1])
    t2 = math.nextafter(math.nextafter(float(t.threshold[k]), math.inf), math.inf)
    s, e = int(t.region_start[x]), int(t.region_start[x + 1])
    mid = next(0.5 * (float(t.threshold[j]) + float(t.threshold[j + 1])) for j in range(s + 1, e - 2)
               if float(t.threshold[j + 1]) - float(t.threshold[j]) > 0.1)
    ret = "    return logodds == lifedet_threshold[lo]"
    hrms = model.action_index("HRMS")
    llr = B.log_likelihood_ratio(model.obs[hrms])
    kk = int(next(i for i, v in enumerate(llr) if math.isfinite(v) and v != 0))
    return {
        "action at threshold + 2 ulps": (
            ret, f"    if (volume == {x} && logodds == {t2.hex()}) return {other};"),
        "action on a window of width 0.0067": (
            ret, f"    if (volume == {x} && logodds > {mid!r} && logodds < {mid + 0.0067!r}) return {other};"),
        "one HRMS outcome at volume 50": (
            "            *logodds = l + s;", f"            if (action == {hrms} && volume == 50 && outcome == {kk}) s = -s;"),
        "every update on one belief window": (
            "            *logodds = l + s;", "            if (l > 0.31 && l < 0.3100001) s = s + 0x1p-40;"),
    }


@pytest.mark.parametrize("edit", ["action at threshold + 2 ulps", "action on a window of width 0.0067",
                                  "one HRMS outcome at volume 50", "every update on one belief window"])
def test_each_code_edit_is_caught_at_its_first_differing_line(exported_072, solved_072, tmp_path, capsys, edit):
    out, path, t = exported_072
    anchor, inserted = _code_edits(t, solved_072[1])[edit]
    orig = (out / SRC).read_text()
    line = _line_of(orig, anchor)
    mut = _mutated(out, tmp_path, lambda s: s.replace(anchor, inserted + "\n" + anchor, 1))
    assert main(["check-executor", str(mut), str(path), "--json"]) == ExitCode.VIOLATION
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert not res["ok"] and not res["code_equal"] and res["n_differences"] == 1
    d = res["differences"][0]
    assert d["what"] == "code" and d["message"].startswith(f"{SRC}:{line} differs from the generator's output")
    assert d["actual"] == inserted and d["expected"] == orig.split("\n")[line - 1]
    assert res["action_queries"] == res["update_queries"] == 0 and res["proved"] == []  # not compiled
    assert "not compiled" in cap.err and "DIFFERENT" in cap.err


@pytest.mark.parametrize("which", ["threshold", "action", "llr", "header"])
def test_table_edits_are_caught_at_their_line(exported_072, solved_072, tmp_path, which):
    out, path, t = exported_072
    x, k = _separating_entry(t)
    sms = solved_072[1].action_index("SMS")
    g = int(t.group_start[sms]) + 3
    old_t, new_t = E.hexlit(float(t.threshold[k])), E.hexlit(math.nextafter(float(t.threshold[k]), math.inf))
    old_g, new_g = E.hexlit(float(t.group_llr[g])), E.hexlit(math.nextafter(float(t.group_llr[g]), math.inf))
    name = SRC
    if which == "threshold":
        def edit(s): return re.sub(rf"^    {re.escape(old_t)},(?= +/\* \[{k}\])", f"    {new_t},", s, count=1, flags=re.M)
    elif which == "action":
        def edit(s):
            i = s.index("lifedet_above_action[LIFEDET_N_REGION_ENTRIES] = {")
            j = s.index(f"    /* x={x} */ ", i)
            end = s.index("\n", j)
            vals = s[j:end].split("*/ ")[1].rstrip(",").split(", ")
            vals[k - int(t.region_start[x])], vals[k - int(t.region_start[x]) - 1] = \
                vals[k - int(t.region_start[x]) - 1], vals[k - int(t.region_start[x])]
            return s[:j] + f"    /* x={x} */ " + ", ".join(vals) + "," + s[end:]
    elif which == "llr":
        def edit(s):
            a = s.index("/* SMS: groups")
            return s[:a] + s[a:].replace(old_g + ",", new_g + ",", 1)
    else:
        name = "lifedet_executor.h"
        def edit(s): return s.replace("#define LIFEDET_N_VOLUMES 101", "#define LIFEDET_N_VOLUMES 100", 1)
    mut = _mutated(out, tmp_path, edit, name)
    res = check_executor(mut, open_policy(path))
    assert not res.ok and not res.code_equal and [d.what for d in res.differences] == ["code"]
    changed = next(i for i, (u, v) in enumerate(zip((out / name).read_text().split("\n"),
                                                      (mut / name).read_text().split("\n"))) if u != v)
    assert res.differences[0].message.startswith(f"{name}:{changed + 1} differs")
    assert res.differences[0].actual != res.differences[0].expected


def test_a_foreign_policy_is_caught_by_identity_and_text(hand_policy, exported_072, solved_072, default_mission,
                                                         tmp_path):
    out, _, _ = exported_072
    other = tmp_path / "other.npz"
    hand_policy(solved_072[1], default_mission, {}).save(other)
    res = check_executor(out, open_policy(other))
    whats = [d.what for d in res.differences]
    assert not res.ok and whats[0] == "identity" and "code" in whats
    assert "policy sha256" in next(d.message for d in res.differences if d.what == "code")


# ---------------------------------------------------------------------------------------------
# generator bugs: the text is the generator's, the compiled comparison must catch them


@needs_cc
def test_a_generator_writing_a_breakpoint_one_ulp_off_is_caught(exported_072, tmp_path, monkeypatch, capsys):
    out, path, t = exported_072
    x, k = _separating_entry(t)

    def off(tab: E.Tables) -> E.Tables:
        th = tab.threshold.copy()
        th[k] = math.nextafter(float(th[k]), math.inf)
        return E.Tables(**{**tab.__dict__, "threshold": th})

    _buggy_generator(monkeypatch, tables=off)
    bad, _ = _export_same(path, tmp_path)
    assert main(["check-executor", str(bad), str(path), "--json"]) == ExitCode.VIOLATION
    captured = capsys.readouterr()
    assert f"action: volume {x}, log-odds" in captured.err and "expected" in captured.err and "C gives" in captured.err
    res = json.loads(captured.out)
    assert res["code_equal"] and res["differences"][0]["volume"] == x and res["differences"][0]["what"] == "action"
    assert res["n_differences"] == 1  # exactly the double between the true and the altered threshold


@needs_cc
@pytest.mark.parametrize("bug", ["swapped actions", "an llr one ulp off"])
def test_a_generator_swapping_actions_or_changing_an_llr_is_caught(exported_072, solved_072, tmp_path, monkeypatch,
                                                                   bug):
    out, path, t = exported_072
    x, k = _separating_entry(t)
    sms = solved_072[1].action_index("SMS")
    g = int(t.group_start[sms]) + 3

    def swap(tab: E.Tables) -> E.Tables:
        above = tab.above_action.copy()
        above[k - 1], above[k] = tab.above_action[k], tab.above_action[k - 1]
        return E.Tables(**{**tab.__dict__, "above_action": above})

    def llr(tab: E.Tables) -> E.Tables:
        v = tab.group_llr.copy()
        v[g] = math.nextafter(float(v[g]), math.inf)
        return E.Tables(**{**tab.__dict__, "group_llr": v})

    _buggy_generator(monkeypatch, tables=swap if bug == "swapped actions" else llr)
    bad, _ = _export_same(path, tmp_path)
    res = check_executor(bad, open_policy(path))
    assert res.code_equal and not res.ok
    if bug == "swapped actions":
        assert {d.volume for d in res.differences if d.what == "action"} == {x}
        d = next(d for d in res.differences if d.what == "action")
        assert d.expected != d.actual and f"expected {d.expected}" in d.message and f"C gives {d.actual}" in d.message
    else:
        assert {d.what for d in res.differences} == {"table", "update"}
        upd = next(d for d in res.differences if d.what == "update")
        assert upd.message.startswith("SMS outcome") and "expected UPDATED" in upd.message


@needs_cc
def test_an_update_wrong_at_one_volume_only_is_caught_by_the_all_volume_sweep(exported_072, solved_072, tmp_path,
                                                                              monkeypatch):
    """Edit 3 of the issue made by the generator: one HRMS outcome wrong at volume 50 only (the
    old checker ran outcomes at the last informative volume alone)."""
    out, path, t = exported_072
    anchor, inserted = _code_edits(t, solved_072[1])["one HRMS outcome at volume 50"]
    _buggy_generator(monkeypatch, text=lambda s: s.replace(anchor, inserted + "\n" + anchor, 1))
    bad, _ = _export_same(path, tmp_path)
    res = check_executor(bad, open_policy(path))
    assert res.code_equal and not res.ok
    assert {(d.what, d.volume) for d in res.differences} == {("update", 50)}
    assert len({d.message.split(" (")[0] for d in res.differences}) == 1  # one outcome
    assert all(d.message.startswith("HRMS outcome ") for d in res.differences)


@needs_cc
def test_a_generator_writing_a_warning_or_a_library_call_is_caught(exported_072, tmp_path, monkeypatch):
    _, path, _ = exported_072
    with monkeypatch.context() as mp:
        _buggy_generator(mp, text=lambda s: s.replace("    double l, s;\n", "    double l, s, unused;\n", 1))
        res = check_executor(_export_same(path, tmp_path / "w")[0], open_policy(path))
    assert [d.what for d in res.differences] == ["build"] and "warning-free" in res.differences[0].message
    assert f"{SRC}:" in res.differences[0].message and "unused" in res.differences[0].message
    with monkeypatch.context() as mp:
        _buggy_generator(mp, text=lambda s: s.replace("            *logodds = l + s;",
                                                      "            *logodds = l + exp(s) - exp(s) + s;", 1))
        res = check_executor(_export_same(path, tmp_path / "m")[0], open_policy(path))
    assert [d.what for d in res.differences] == ["symbols"] and "exp" in res.differences[0].message
    assert res.action_queries == 0  # a module that calls a library is not run


@needs_cc
def test_a_harness_over_its_time_limit_is_killed(exported_072, tmp_path, monkeypatch):
    _, path, _ = exported_072
    monkeypatch.setattr(V, "RUN_LIMITS", (1, 5, 2**30))
    _buggy_generator(monkeypatch, text=lambda s: s.replace(
        "    unsigned long lo, hi, mid;\n", "    unsigned long lo, hi, mid;\n    volatile int spin = 1;\n"
        "    while (spin)\n        ;\n", 1))
    res = check_executor(_export_same(path, tmp_path)[0], open_policy(path))
    assert [d.what for d in res.differences] == ["build"]
    assert "failed at run time" in res.differences[0].message and "killed" in res.differences[0].message


def _export_same(policy_path: Path, root: Path) -> tuple[Path, Path]:
    """Export the policy file as it is (the generator possibly patched)."""
    E.export_executor(open_policy(policy_path), root / "out")
    return root / "out", policy_path


def _checked(path: Path, tmp_path: Path, bug: str | None, header_has: list[str]):
    """Export the policy (the generator possibly patched) and check the module: without a bug
    it is EQUAL and its header declares `header_has` (None); with one, the failed result."""
    out, _ = _export_same(path, tmp_path)
    res = check_executor(out, open_policy(path))
    assert res.code_equal
    if bug is None:
        assert res.ok, res.differences
        header = (out / "lifedet_executor.h").read_text()
        assert all(h in header for h in header_has), header_has
        return None
    assert not res.ok
    return res


# ---------------------------------------------------------------------------------------------
# hostile modules and unusable input: exit 2, and nothing outside the module is ever printed


@pytest.mark.parametrize("directive", [
    '#include "/etc/passwd"', "#include <stdio.h>", "  #  include_next <math.h>", "??=include </etc/passwd>",
    "%:include \"x.h\"", "#\\\ninclude \"/etc/passwd\"", "/* c\n */ #include \"/etc/hostname\"",
    "#include LIFEDET_FILE", "#pragma GCC dependency \"/etc/passwd\"", "#if __has_include(</etc/shadow>)\n#endif",
    '_Pragma("GCC dependency \\"/etc/passwd\\"")', "#import \"x.h\"",
])
def test_an_include_of_anything_else_exits_2_naming_file_and_line(exported_072, tmp_path, capsys, directive):
    out, path, _ = exported_072
    orig = (out / SRC).read_text()
    anchor = "#include <float.h>"
    line = _line_of(orig, anchor)
    mut = _mutated(out, tmp_path, lambda s: s.replace(anchor, directive + "\n" + anchor, 1))
    assert main(["check-executor", str(mut), str(path)]) == ExitCode.INPUT
    err = capsys.readouterr().err
    assert f"{mut / SRC}:{line}:" in err
    assert "root:" not in err


def test_allowed_includes_and_commented_directives_pass_the_include_check(exported_072):
    out, _, _ = exported_072
    for f in (out / SRC, out / "lifedet_executor.h"):
        V.check_includes(str(f), f.read_text(), "lifedet_")
    V.check_includes("x.c", '/* #include "/etc/passwd" */\n// #include <stdio.h>\nconst char *s = "#include <x>";\n'
                     "#include <math.h>\n", "lifedet_")


@needs_cc
def test_compiler_output_about_other_files_is_never_printed(tmp_path):
    src = tmp_path / "lifedet_executor.c"
    src.write_text('#include "/etc/passwd"\nint f(void) { return 0 }\n')
    r = subprocess.run(["cc", *V.CFLAGS, "-c", src.name, "-o", "x.o"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode != 0
    summary = V.compiler_summary(r.stderr, tmp_path, ("lifedet_executor.c",))
    first = Path("/etc/passwd").read_text().split("\n", 1)[0] if Path("/etc/passwd").is_file() else "root:x:"
    assert first[:8] not in summary and "/etc/passwd" not in summary
    assert "error(s)" in summary and "not shown" in summary


def test_a_child_over_its_memory_limit_fails():
    r = V._run([sys.executable, "-c", "x = bytearray(2**31); print('allocated')"], (20, 40, 2**28))
    assert r.returncode != 0 and "allocated" not in r.stdout


def test_module_files_that_are_not_regular_files_in_the_folder_exit_2(exported_072, tmp_path, capsys):
    out, path, _ = exported_072
    link = tmp_path / "link"
    shutil.copytree(out, link)
    outside = tmp_path / "elsewhere.c"
    outside.write_text("secret line\n")
    (link / SRC).unlink()
    (link / SRC).symlink_to(outside)
    assert main(["check-executor", str(link), str(path)]) == ExitCode.INPUT
    err = capsys.readouterr().err
    assert "outside the module folder" in err and "secret" not in err
    if hasattr(os, "mkfifo"):
        fifo = tmp_path / "fifo"
        shutil.copytree(out, fifo)
        (fifo / SRC).unlink()
        os.mkfifo(fifo / SRC)
        assert main(["check-executor", str(fifo), str(path)]) == ExitCode.INPUT
        assert "FIFO" in capsys.readouterr().err
        h = tmp_path / "fifo-h"
        h.mkdir()
        os.mkfifo(h / "lifedet_executor.h")
        assert main(["check-executor", str(h), str(path)]) == ExitCode.INPUT
        assert "FIFO" in capsys.readouterr().err


def test_unusable_input_exits_2(exported_072, tmp_path, capsys):
    out, path, _ = exported_072
    assert main(["check-executor", str(tmp_path), str(path)]) == ExitCode.INPUT
    assert "no lifedet executor" in capsys.readouterr().err
    assert main(["check-executor", str(out), str(tmp_path / "none.npz")]) == ExitCode.INPUT
    assert main(["check-executor", str(out), str(path), "--cc", "no-such-compiler-here"]) == ExitCode.INPUT
    assert "no C compiler" in capsys.readouterr().err
    with pytest.raises(InputError):
        check_executor(tmp_path / "missing", open_policy(path))


def test_the_harness_is_byte_identical_to_the_pre_template_one():
    """Pinned since the harness became a template; re-pinned when the harness gained the
    `states` mode and the lost-run column for product modules (#ifdef'd: a volume-only
    module's harness output is unchanged), and again for the outcome counter's `states` and
    `counts` modes (#ifdef'd the same way)."""
    want = json.loads((Path(__file__).resolve().parents[1] / "data" / "executor-golden.json").read_text())["harness"]
    assert {p: hashlib.sha256(V._harness(p).encode()).hexdigest() for p in want} == want


@needs_cc
def test_a_module_for_hostile_names_compiles_warning_free_and_is_equal(hand_policy, default_model, default_mission,
                                                                       tmp_path):
    """Action and mission names with `*/`, `/*`, a trigraph, a quote, control characters and
    non-ASCII text land
    escaped: the module compiles under -Werror (-Wcomment included) and is proved equal."""
    from lifedet import mission as M
    from lifedet.model import build_model

    text = (default_mission.text.replace('name = "Microscope"', 'name = "M*/i/*c??=\\"\u00e9\\t\\u0000\\n"')
            .replace('name = "orbilander"', 'name = "orbi*/lander??/"'))
    mission = M.loads(text, source="<hostile>")
    model = build_model(mission, likelihoods=default_model.likelihoods)
    out, path = _export(hand_policy(model, mission, {0: [([1.0, 0.0], "declare-abiotic"),
                                                         ([0.4, 0.7], 'M*/i/*c??="\u00e9\t\x00\n')]}), tmp_path)
    res = check_executor(out, open_policy(path))
    assert res.ok, res.render()


@needs_cc
def test_the_report_says_what_is_proved_and_what_is_assumed(exported_072, tmp_path):
    """`lifedet report --executor`: the section carries the check's proved/assumed rows; an
    edited module's rows say NO and that it was not compiled."""
    import html as H

    out, path, _ = exported_072
    page = tmp_path / "r.html"
    main(["report", str(path), "--executor", str(out), "-o", str(page), "--no-selfcheck"])
    text = H.unescape(page.read_text())
    section = text[text.index('id="executor"'):text.index('id="provenance"')]
    assert "<th>equal</th><td>yes</td>" in section
    assert "<th>proved</th><td>the module's tables and code are byte for byte" in section
    assert "<th>assumed</th><td>the C compiler translates C99 faithfully" in section
    mut = _mutated(out, tmp_path / "m", lambda s: s.replace("    double l, s;\n", "    double l, s; /* x */\n", 1))
    rows = check_executor(mut, open_policy(path)).report_rows()
    assert rows["equal"] == "NO" and "not compiled" in rows["checker"] and rows["proved"].startswith("nothing")


# ---------------------------------------------------------------------------------------------
# a policy over (volume, energy, age): `[resources]`


@needs_cc
@pytest.mark.parametrize("bug", [None, "a lost run that updates", "state() off by one"])
def test_a_policy_over_volume_energy_and_age(tiny_power_text, tmp_path, monkeypatch, bug):
    """The module of a product policy keys its tables by state(volume, energy, age) and resets
    the belief on a run that loses the sample; check-executor proves both (a generator that
    forgets the lost runs, or computes the index one off, is caught)."""
    import numpy as np

    from lifedet import mission as M
    from lifedet import solvers
    from lifedet.model import build_model

    mission = M.loads(tiny_power_text("cheap-loss"), source="<tiny-power>")
    model = build_model(mission)
    sol = solvers.run(model, "sarsop", precision=1e-4, timeout=60)
    path = tmp_path / "p.npz"
    sol.to_policy(model, mission).save(path)
    assert model.ends is not None and model.ends[model.instruments].any()
    if bug == "a lost run that updates":
        _buggy_generator(monkeypatch, tables=lambda t: E.Tables(**{**t.__dict__, "lost": np.zeros_like(t.lost)}))
    elif bug == "state() off by one":
        _buggy_generator(monkeypatch, text=lambda s: s.replace("* LIFEDET_N_AGE_LEVELS + age;",
                                                               "* LIFEDET_N_AGE_LEVELS + age + 1;", 1))
    res = _checked(path, tmp_path, bug, ["#define LIFEDET_N_ENERGY_LEVELS 5", "int lifedet_state("])
    if res is None:
        return
    whats = {d.what for d in res.differences}
    if bug == "a lost run that updates":
        assert whats == {"table", "update"}
        assert any("sample lost at volume" in d.message for d in res.differences)
        assert any("expected RESET" in d.message for d in res.differences if d.what == "update")
    else:
        assert any(d.message.startswith("state(): ") for d in res.differences), res.differences


# ---------------------------------------------------------------------------------------------
# a policy whose state carries the outcome counter (`[rules]` with k ≥ 2)


@needs_cc
@pytest.mark.parametrize("bug", [None, "a counter that does not cap", "a counter kept on a reset"])
def test_a_policy_with_the_outcome_counter_in_its_state(tiny_mission, tmp_path, monkeypatch, bug):
    """k = 2: the module keys its tables by state(volume, energy, age, outcomes) and gives the
    caller `outcomes_after(status, outcomes)`; check-executor proves the index, the counter
    rule, and that the rule fed the update's status gives the model's successor counter at every
    state (a generator whose counter does not cap, or survives a reset, is caught)."""
    from lifedet import mission as M
    from lifedet import solvers
    from lifedet.model import build_model

    rules = ("\n[rules]\nmin_outcomes_before_declaration = 2\n\n[rules.declare-biotic]\nmin_posterior = 0.95\n"
             "\n[rules.declare-abiotic]\nmin_posterior = 0.95\n")
    mission = M.loads(tiny_mission.text.rstrip() + "\n" + rules, source="<tiny, k = 2>")
    model = build_model(mission)
    assert model.space.n_count == 3
    path = tmp_path / "p.npz"
    solvers.run(model, precision=1e-4, timeout=120).to_policy(model, mission).save(path)
    if bug == "a counter that does not cap":
        _buggy_generator(monkeypatch, text=lambda s: s.replace(
            "? outcomes + 1 : outcomes;", "? outcomes + 1 : outcomes + 1;", 1))
    elif bug == "a counter kept on a reset":
        _buggy_generator(monkeypatch, text=lambda s: s.replace(
            "    if (status == LIFEDET_RESET)\n        return 0;\n", "", 1))
    res = _checked(path, tmp_path, bug, ["#define LIFEDET_N_OUTCOME_LEVELS 3",
                                         "int lifedet_outcomes_after(int status, int outcomes);"])
    if res is None:
        return
    assert any(d.message.startswith("outcomes_after(): ") for d in res.differences), res.differences
