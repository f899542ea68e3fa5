"""The C executor generator (`lifedet.executor`): exact thresholds, hex literals, tables that
reproduce the regions and the update, deterministic output, provenance, input errors. The
compiled module is proved equal to the verified policy in tests/verify/test_executor.py."""
from __future__ import annotations

import hashlib
import json
import math
import os
import random
import re
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from lifedet import belief as B
from lifedet import executor as E
from lifedet.cli import main
from lifedet.errors import ExitCode, InputError
from lifedet.model import ActionKind
from lifedet.policy import open_policy


def _exp_sign(l: float, p: Fraction) -> int:
    """sign(expit(l) − p) by an independent route (decimal exp at 80 digits, ample here)."""
    import decimal

    ctx = decimal.Context(prec=80, Emax=decimal.MAX_EMAX, Emin=decimal.MIN_EMIN)
    e = Fraction(ctx.exp(decimal.Decimal(l)))
    v = e / (1 + e) - p
    return (v > 0) - (v < 0)


def test_ceil_logodds_is_the_least_double_above_the_breakpoint():
    rng = random.Random(1)
    ps = [Fraction(rng.randint(1, 10**12), 10**12 + 1) for _ in range(150)]
    ps += [Fraction(1, 3), Fraction(1, 4), Fraction(3, 4), Fraction(1, 10**300), 1 - Fraction(1, 10**300),
           Fraction(float(np.nextafter(0.5, 1))), Fraction(float(np.nextafter(0.5, 0)))]
    for p in ps:
        t = E.ceil_logodds(p)
        assert _exp_sign(t, p) > 0 and _exp_sign(math.nextafter(t, -math.inf), p) < 0, p
    assert E.ceil_logodds(Fraction(1, 2)) == 0.0
    assert E.ceil_logodds(Fraction(0)) == -math.inf and E.ceil_logodds(Fraction(1)) == math.inf


def test_hex_literals_read_back_bit_for_bit():
    vals = [0.0, -0.0, 1.0, -2.5, 0.1, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
            math.pi, -1e-300] + [random.Random(2).uniform(-50, 50) for _ in range(200)]
    for v in vals:
        lit = E.hexlit(v)
        assert lit.startswith(("0x", "-0x")) and "p" in lit
        assert np.float64(float.fromhex(lit)).view(np.uint64) == np.float64(v).view(np.uint64)
    assert E.hexlit(math.inf) == "INFINITY" and E.hexlit(-math.inf) == "-INFINITY"
    with pytest.raises(ValueError):
        E.hexlit(math.nan)


def test_exact_envelope_agrees_with_the_float_regions(solved_072):
    _, model, _, policy = solved_072
    reg = policy.regions
    for x in range(0, policy.n_volumes, 7):
        pts, prow, orow = E.exact_envelope(policy.alpha, range(int(policy.start[x]), int(policy.start[x + 1])))
        s, e = int(reg.start[x]), int(reg.start[x + 1])
        assert list(reg.point_row[s:e]) == prow and list(reg.open_row[s:e - 1]) == orow
        assert np.max(np.abs(reg.points[s:e] - np.array([float(p) for p in pts]))) < 1e-9


def test_tables_reproduce_the_regions_and_merge_same_action_neighbours(solved_072):
    _, model, _, policy = solved_072
    t = E.build_tables(policy, model)
    assert t.n_volumes == model.n_volumes
    for x in range(model.n_volumes):
        s, e = int(t.region_start[x]), int(t.region_start[x + 1])
        th = t.threshold[s:e]
        assert th[0] == -math.inf and th[-1] == math.inf and np.all(np.diff(th) > 0)
        # every interior threshold separates two actions
        assert np.all(t.above_action[s:e - 2] != t.above_action[s + 1:e - 1])
        # midpoints of each table interval: the float regions' action there (far from breakpoints)
        fin = th[1:-1]
        mids = np.concatenate([[fin[0] - 1.0] if len(fin) else [0.0], 0.5 * (fin[:-1] + fin[1:]),
                               [fin[-1] + 1.0] if len(fin) else []])
        want = policy.regions.actions(np.full(len(mids), x), B.expit(mids))
        assert list(t.above_action[s:e - 1]) == list(want)


def test_llr_groups_are_bit_exact_per_outcome(hand_policy, default_model, default_mission):
    m = default_model
    t = E.build_tables(hand_policy(m, default_mission, {}), m)
    for a in range(m.n_actions):
        s, e = int(t.outcome_start[a]), int(t.outcome_start[a + 1])
        if m.kind[a] != ActionKind.INSTRUMENT:
            assert e == s
            continue
        ref = B.log_likelihood_ratio(m.obs[a])
        g = t.outcome_group[s:e]
        assert np.array_equal(g < 0, np.isnan(ref))
        got = t.group_llr[g[g >= 0]]
        assert np.array_equal(got.view(np.uint64), ref[~np.isnan(ref)].view(np.uint64))
        gs, ge = int(t.group_start[a]), int(t.group_start[a + 1])
        assert len(np.unique(t.group_llr[gs:ge])) == ge - gs  # one group per distinct double
    hrms = m.action_index("HRMS")
    assert int(t.group_start[hrms + 1] - t.group_start[hrms]) < 0.3 * len(m.obs[hrms])


def test_point_regions_and_ties(hand_policy, default_model, default_mission):
    m = default_model
    pol = hand_policy(m, default_mission, {
        0: [([1.0, 0.0], "declare-abiotic"), ([1.0, 2.0], "HRMS")],  # the point {b = 0}: declare-abiotic
        1: [([0.0, 1.0], "declare-biotic"), ([2.0, 1.0], "accumulate")],  # the point {b = 1}: declare-biotic
        2: [([0.5, 0.5], "SMS"), ([1.0, 0.0], "declare-abiotic"), ([0.0, 1.0], "declare-biotic")],  # 3-way tie at 1/2
        3: [([0.75, 0.75], "ESA"), ([1.0, 0.0], "declare-abiotic"), ([0.0, 3.0], "declare-biotic")],  # at 1/4
        4: [([1.0, 0.0], "declare-abiotic"), ([0.2, 0.9], "Microscope"), ([0.2, 0.9], "Nanopore"),
            ([0.0, 1.0], "declare-biotic")],  # duplicate rows: the lower one acts
    })
    t = E.build_tables(pol, m)
    n = m.action_names.index

    def vol(x):
        s, e = int(t.region_start[x]), int(t.region_start[x + 1])
        return t.threshold[s:e].tolist(), t.at_action[s:e].tolist(), t.above_action[s:e].tolist()

    assert vol(0) == ([-math.inf, math.inf], [n("declare-abiotic"), n("HRMS")], [n("HRMS"), n("HRMS")])
    assert vol(1) == ([-math.inf, math.inf], [n("accumulate"), n("declare-biotic")],
                      [n("accumulate"), n("declare-biotic")])
    th, at, ab = vol(2)
    assert th == [-math.inf, 0.0, math.inf] and at[1] == n("SMS")
    assert ab[:2] == [n("declare-abiotic"), n("declare-biotic")]
    th, at, ab = vol(3)  # logit(1/4) = -log 3 is no double: the tie's row (ESA) never acts
    assert th[1] == E.ceil_logodds(Fraction(1, 4)) and at[1] == ab[1] == n("declare-biotic")
    assert n("ESA") not in at + ab
    _, at, ab = vol(4)
    assert n("Microscope") in ab and n("Nanopore") not in at + ab
    th, at, ab = vol(5)  # the default rows: tie at 1/2, the lower row (declare-abiotic) wins there
    assert th == [-math.inf, 0.0, math.inf] and at[1] == n("declare-abiotic") and ab[1] == n("declare-biotic")


def test_a_region_within_1e_16_of_certainty_is_kept(hand_policy, default_model, default_mission):
    """b = 1 − 1e-300 is no double, so the float regions cannot see the region above it; its
    log-odds (~690.8) is, and the executor keeps it."""
    m = default_model
    pol = hand_policy(m, default_mission, {0: [([1.0, 0.0], "declare-abiotic"), ([0.0, 1e-300], "declare-biotic")]})
    t = E.build_tables(pol, m)
    th = t.threshold[: int(t.region_start[1])]
    assert len(th) == 3 and 690 < th[1] < 691
    assert list(t.above_action[:2]) == [m.action_index("declare-abiotic"), m.action_index("declare-biotic")]


def _export(policy, tmp_path, name="p.npz", out="out", **kw):
    path = tmp_path / name
    policy.save(path)
    return E.export_executor(open_policy(path, kw.pop("mission_path", None)), tmp_path / out, **kw), path


def test_output_is_deterministic_and_carries_its_provenance(solved_072, tmp_path):
    _, model, _, policy = solved_072
    f1, path = _export(policy, tmp_path, out="a")
    f2, _ = _export(policy, tmp_path, out="b/c")
    assert f1.header.read_bytes() == f2.header.read_bytes()
    assert f1.source.read_bytes() == f2.source.read_bytes()
    assert f1.sha256 == f2.sha256 == E.module_sha256(f1.header.read_bytes(), f1.source.read_bytes())
    h, c = f1.header.read_text(), f1.source.read_text()
    sha = E.sha256_file(path)
    for text in (h, c):
        assert text.startswith(f"/* {E.MARKER} {E.FORMAT_VERSION} prefix=lifedet_")
        assert sha in text and model.fingerprint in text and f"lifedet {E.lifedet_version()}" in text
        assert "lifedet export-executor p.npz -o DIR" in text
    ident = c.split("const char lifedet_identity[] = ", 1)[1].split(";\n", 1)[0]
    assert sha in ident and model.fingerprint in ident and "export-executor" in ident
    # no decimal float literal in the tables: every double is hex or INFINITY
    body = c.split("lifedet_region_start", 1)[1]
    code = "\n".join(ln.split("/*")[0] for ln in body.splitlines())
    assert not [tok for tok in code.replace(",", " ").split() if "." in tok and not tok.lstrip("-").startswith("0x")
                and tok[0].isdigit()]
    assert E.find_module(tmp_path / "a").sha256 == f1.sha256


def test_prefix(solved_072, tmp_path):
    _, _, _, policy = solved_072
    f, _ = _export(policy, tmp_path, prefix="probe_")
    assert f.header.name == "probe_executor.h" and "int probe_action(int volume, double logodds);" in f.header.read_text()
    assert "--prefix probe_" in f.source.read_text()
    for bad in ("", "1x", "a-b", "x" * 40):
        with pytest.raises(InputError, match="--prefix"):
            E.check_prefix(bad)


def test_reset_prior_rule_is_compiled_in(hand_policy, default_model, default_mission, tmp_path):
    from lifedet import mission as M
    from lifedet.model import build_model

    text = default_mission.text.replace('zero_likelihood = "keep_belief"', 'zero_likelihood = "reset_prior"')
    assert text != default_mission.text
    mission = M.loads(text)
    model = build_model(mission, likelihoods=default_model.likelihoods)
    pol = hand_policy(model, mission, {})
    src = E.render(E.build_tables(pol, model), E.Provenance("p.npz", "0" * 64, model.fingerprint, "m", "s", "v", "c"),
                   model)["lifedet_executor.c"]
    assert "*logodds = lifedet_prior_logodds;  /* reset_prior" in src
    assert '#define LIFEDET_ZERO_LIKELIHOOD_RULE "reset_prior"' in E.render(
        E.build_tables(pol, model), E.Provenance("p", "0", "f", "m", "s", "v", "c"), model)["lifedet_executor.h"]


def test_c_strings_and_comments_are_safe():
    assert E._c_string('a"b\\c??=é') == '"a\\"b\\\\c\\?\\?=\\303\\251"'
    assert "*/" not in E._comment_text("x */ y") and "??" not in E._comment_text("a??/b")
    assert E._comment_text("a/*b\n\x00\t\x7fé") == "a/ *b\\x0a\\x00\\x09\\x7f\\xe9"


def test_cli_export_and_input_errors(solved_072, tmp_path, capsys):
    _, _, _, policy = solved_072
    path = tmp_path / "p.npz"
    policy.save(path)
    assert main(["export-executor", str(path), "-o", str(tmp_path / "out")]) == ExitCode.OK
    assert "check-executor" in capsys.readouterr().out
    assert (tmp_path / "out" / "lifedet_executor.c").is_file()
    assert main(["export-executor", str(tmp_path / "missing.npz"), "-o", str(tmp_path / "o2")]) == ExitCode.INPUT
    assert "missing.npz" in capsys.readouterr().err
    assert main(["export-executor", str(path), "-o", str(tmp_path / "o3"), "--prefix", "9"]) == ExitCode.INPUT
    assert "--prefix" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert main(["export-executor", str(path), "-o", str(tmp_path / "file")]) == ExitCode.INPUT
    assert "-o" in capsys.readouterr().err
    with pytest.raises(InputError, match="no lifedet executor"):
        E.find_module(tmp_path)


def test_an_unusable_output_folder_or_an_output_that_is_an_input_exits_2(solved_072, tmp_path, capsys):
    _, _, _, policy = solved_072
    (tmp_path / "file").write_text("x")
    path = tmp_path / "p.npz"
    policy.save(path)
    assert main(["export-executor", str(path), "-o", str(tmp_path / "file" / "sub")]) == ExitCode.INPUT
    assert "-o" in capsys.readouterr().err
    # the module's source would be written where the policy is (a link to it): refused first
    out = tmp_path / "out"
    out.mkdir()
    (out / "lifedet_executor.c").symlink_to(path)
    before = path.read_bytes()
    assert main(["export-executor", str(path), "-o", str(out)]) == ExitCode.INPUT
    err = capsys.readouterr().err
    assert "-o" in err and "POLICY" in err and "same file" in err
    assert path.read_bytes() == before and not (out / "lifedet_executor.h").exists()
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            assert main(["export-executor", str(path), "-o", str(ro)]) == ExitCode.INPUT
            assert "-o" in capsys.readouterr().err
        finally:
            ro.chmod(0o700)


def test_c_templates_print_only_filtered_values():
    env = E.c_environment("lifedet", "templates/executor")
    assert env.from_string("{{ 3 }} {{ x|c_double }} {{ y|c_comment }} {{ y|c_string }}").render(x=0.1, y="a*/b??=") \
        == '3 0x1.999999999999ap-4 a* /b? ?= "a*/b\\?\\?="'
    for bad in ("x", 1.5, True):
        with pytest.raises(TypeError, match="without a C filter"):
            env.from_string("{{ v }}").render(v=bad)
    with pytest.raises(TypeError, match="without a C filter"):
        env.from_string("{{ v ~ ',' }}").render(v=E.c_ident("a"))
    for bad in ("a b", "1a", "a;b", ""):
        with pytest.raises(ValueError, match="not a C identifier"):
            E.c_ident(bad)


def test_hostile_names_cannot_end_a_comment_or_a_string(hand_policy, default_model, default_mission):
    """An action and a mission named with `*/`, a trigraph, a quote and non-ASCII text: every
    comment in the output closes where the generator closes it, and the identity string reads
    back exactly."""
    from lifedet import mission as M
    from lifedet.model import build_model

    mission = M.loads(default_mission.text.replace('name = "Microscope"', 'name = "M*/i??=\\"\u00e9/*"'),
                      source="<hostile>")
    model = build_model(mission, likelihoods=default_model.likelihoods)
    assert 'M*/i??="\u00e9/*' in model.action_names
    prov = E.Provenance('p*/"q??/.npz', "0" * 64, model.fingerprint, "m*/", "s*/", "v*/", 'c */ "d" ??= \\')
    for text in E.render(E.build_tables(hand_policy(model, mission, {}), model), prov, model).values():
        assert text.isascii() and "??" not in text.replace('\\?\\?', "")
        body = re.sub(r'"(?:\\.|[^"\\\n])*"', '""', text)  # string literals out
        assert body.count("/*") == body.count("*/")
        depth = 0
        for tok in re.findall(r"/\*|\*/", body):
            depth += 1 if tok == "/*" else -1
            assert depth in (0, 1)  # never nested, never closed twice
        if "identity[] =" in text:
            rec = E.recorded_provenance(text, "lifedet_")
            assert rec["policy_name"] == prov.policy_name and rec["command"] == prov.command


# ---------------------------------------------------------------------------------------------
# byte-identical output: the generator's text, pinned by digests of what it wrote before its C
# moved into jinja2 templates (tests/data/executor-golden.json, written once by the old code).
# The cases run in a child with its own, empty model cache. The digests were written again once,
# when the likelihoods stopped depending on the hash seed (lifedet.bayesnet queries a numbered
# network): the last bit of some likelihoods moved, and with them the executor's LLR tables; with
# the previous bayesnet.py and PYTHONHASHSEED=0 the templated generator still reproduced the
# original digests exactly (checked before rewriting them).

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "executor-golden.json"
ROOT = Path(__file__).resolve().parents[2]
COMMITTED = ROOT / "reports" / "policies"
HOSTILE = 'Micro*/scope??="\u00e9'  # closes a comment, a trigraph, a quote, non-ASCII


def golden_cases(tmp: Path) -> dict[str, dict[str, str]]:
    """case -> {file name: text}: both committed policies as `export_executor` writes them
    (default prefix and `probe_`), and rendered hand policies covering point regions, ties,
    certainty-adjacent regions, the reset_prior rule and hostile mission/action names."""
    import conftest

    from lifedet import mission as M
    from lifedet.model import build_model

    out: dict[str, dict[str, str]] = {}
    for lam, prefix in (("0.72", E.DEFAULT_PREFIX), ("0.935", E.DEFAULT_PREFIX), ("0.72", "probe_")):
        f = E.export_executor(open_policy(COMMITTED / f"orbilander-lambda-{lam}.npz"), tmp / f"{lam}-{prefix}", prefix=prefix)
        out[f"committed-{lam}-{prefix}"] = {p.name: p.read_text(encoding="utf-8") for p in (f.header, f.source)}
    special = {
        0: [([1.0, 0.0], "declare-abiotic"), ([1.0, 2.0], "HRMS")],
        1: [([0.0, 1.0], "declare-biotic"), ([2.0, 1.0], "accumulate")],
        2: [([0.5, 0.5], "SMS"), ([1.0, 0.0], "declare-abiotic"), ([0.0, 1.0], "declare-biotic")],
        3: [([0.75, 0.75], "ESA"), ([1.0, 0.0], "declare-abiotic"), ([0.0, 3.0], "declare-biotic")],
        4: [([1.0, 0.0], "declare-abiotic"), ([0.2, 0.9], "Microscope"), ([0.2, 0.9], "Nanopore"),
            ([0.0, 1.0], "declare-biotic")],
        5: [([1.0, 0.0], "declare-abiotic"), ([0.0, 1e-300], "declare-biotic")],
        6: [([1e-300, 0.0], "declare-abiotic"), ([0.0, 1.0], "declare-biotic")],
    }
    default = M.load()
    likelihoods = build_model(default).likelihoods
    reset = M.loads(default.text.replace('zero_likelihood = "keep_belief"', 'zero_likelihood = "reset_prior"'))
    hostile = M.loads(default.text.replace('name = "Microscope"', f'name = "{HOSTILE[:-2]}\\"{HOSTILE[-1]}"')
                      .replace('name = "orbilander"', 'name = "orbi*/lander??/"'), source="<hostile>")
    prov = E.Provenance("p*/q??=.npz", "0" * 64, "f" * 64, "m */ n", "sarsop */ x, lambda 0.72", "9.9*/", "c */ d")
    for name, mission in (("hand-keep", default), ("hand-reset", reset), ("hand-hostile", hostile)):
        model = build_model(mission, likelihoods=likelihoods)
        spec = special if name != "hand-hostile" else {
            x: [(a, HOSTILE if n == "Microscope" else n) for a, n in rows] for x, rows in special.items()}
        pol = conftest._hand_policy(model, mission, spec)
        for prefix in (E.DEFAULT_PREFIX, "Zz_9"):
            out[f"{name}-{prefix}"] = E.render(E.build_tables(pol, model), prov, model, prefix)
    return out


def golden_digests(tmp: Path, keep: Path | None = None) -> dict[str, dict[str, str]]:
    """sha256 of every file of every case (and the files themselves into `keep`)."""
    E.lifedet_version = lambda: "0.1.0"  # the version the digests were taken with (a child process)
    out = {}
    for c, files in sorted(golden_cases(tmp).items()):
        out[c] = {n: hashlib.sha256(t.encode("utf-8")).hexdigest() for n, t in files.items()}
        if keep is not None:
            (keep / c).mkdir(parents=True, exist_ok=True)
            for n, t in files.items():
                (keep / c / n).write_text(t, encoding="utf-8")
    return out


_CHILD = """
import importlib.util, json, sys
from pathlib import Path
sys.path[:0] = [sys.argv[1], sys.argv[1] + "/tests"]
spec = importlib.util.spec_from_file_location("golden", sys.argv[1] + "/tests/lifedet/test_executor.py")
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
print(json.dumps(mod.golden_digests(Path(sys.argv[2]), Path(sys.argv[3]) if len(sys.argv) > 3 else None)))
"""


def run_golden(tmp: Path, keep: Path | None = None) -> dict[str, dict[str, str]]:
    """`golden_digests` in a child with a fixed hash seed and a model cache of its own."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONHASHSEED": "0", "LIFEDET_CACHE_DIR": str(tmp / "cache"),
           "PYTHONPATH": str(ROOT)}
    env.pop("LIFEDET_NO_CACHE", None)
    args = [sys.executable, "-c", _CHILD, str(ROOT), str(tmp)] + ([str(keep)] if keep else [])
    r = subprocess.run(args, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_generated_files_are_byte_identical_to_the_pre_template_generator(tmp_path):
    want = json.loads(GOLDEN.read_text(encoding="utf-8"))
    del want["harness"]  # the checker's harness: tests/verify/test_executor.py
    assert run_golden(tmp_path) == want
