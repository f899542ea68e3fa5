"""Mission file loader: every kind of bad file is rejected with a message naming the file, the
dotted key, the line (where the loader can find it) and what was expected — both through
`lifedet.mission.load` and through the `lifedet model` command (exit 2, one line, no traceback).

Each bad file is a small textual edit of a shipped mission, so that it isolates one defect.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lifedet import mission as M
from lifedet.errors import InputError, MissionError

BASE = M.default_path().read_text(encoding="utf-8")
AUTHORS = M.mission_path("orbilander-authors").read_text(encoding="utf-8")
TIGER = M.mission_path("tiger").read_text(encoding="utf-8")

HRMS_USE = 'observes = ["o5", "o7", "o8", "o10"]\nuse = 1'
O2_BLOCK = ('parents = ["sL"]\nstates = ["absent", "present"]\n'
            'cpd.given = [{ probs = [0.95, 0.05] }, { probs = [0.20, 0.80] }]')
U_SHAPE = "{ weights = [4.5, 2.6, 1.7, 1.2, 0.9, 0.9, 1.2, 1.7, 2.6, 4.5] }"


def edit(text: str, *pairs: tuple[str, str]) -> str:
    """Apply exact, unique replacements (so a shipped-file change cannot silently void a case)."""
    for old, new in pairs:
        assert text.count(old) == 1, f"edit anchor {old!r} occurs {text.count(old)} times"
        text = text.replace(old, new)
    return text


def line_no(text: str, target: str, after: str | None = None) -> int:
    """1-based line of the first line containing `target` (at or after the line holding
    `after`), found by scanning the text — independently of lifedet.tomlsource."""
    lines = text.splitlines()
    start = 0
    if after is not None:
        start = next(i for i, ln in enumerate(lines) if after in ln)
    return next(i for i in range(start, len(lines)) if target in lines[i]) + 1


@dataclass(frozen=True)
class Bad:
    id: str
    text: str
    # acceptable dotted keys -> (target, after) locating the expected line, or None (no line)
    keys: dict
    says: str  # a fragment of the "expected" part of the message (case-insensitive)


BAD = [
    Bad("missing-key", edit(BASE, ("capacity = 100 ", "# capacity = 100 ")),
        {"chamber.capacity": ("[chamber]", None)}, "missing required key"),
    Bad("missing-top-level-key", edit(BASE, ("discount = 0.9 ", "# discount = 0.9 ")),
        {"discount": None}, "missing required key"),
    Bad("unknown-key", edit(BASE, ('volume_unit = "1 % of chamber capacity"',
                                   'volume_unit = "1 % of chamber capacity"\ncolour = "blue"')),
        {"chamber.colour": ('colour = "blue"', None)}, "unknown key"),
    Bad("unknown-key-in-node", edit(BASE, ('[nodes.o1]\nmeaning = "polyelectrolyte presence"\n'
                                           'parents = ["sL"]',
                                           '[nodes.o1]\nmeaning = "polyelectrolyte presence"\n'
                                           'parent = ["sL"]')),
        {"nodes.o1.parent": ('parent = ["sL"]', None)}, "unknown key"),
    Bad("wrong-type", edit(BASE, ("capacity = 100 ", 'capacity = "100" ')),
        {"chamber.capacity": ('capacity = "100"', None)}, "expected an integer"),
    Bad("wrong-type-lambda", edit(BASE, ("lambda = 0.72 ", 'lambda = "0.72" ')),
        {"reward.lambda": ('lambda = "0.72"', None)}, "expected a number"),
    Bad("probs-not-summing", edit(BASE, ("{ probs = [0.15, 0.85] }", "{ probs = [0.15, 0.850000002] }")),
        {"nodes.o1.cpd.given[1].probs": ("0.850000002", None)}, "sum to 1 within 1e-09"),
    Bad("table-row-not-summing",
        edit(BASE, ("cpd.given = [{ probs = [0.95, 0.05] }, { probs = [0.15, 0.85] }]",
                    "cpd.table = [[0.95, 0.05], [0.15, 0.86]]")),
        {"nodes.o1.cpd.table[1]": ("cpd.table = [[0.95, 0.05], [0.15, 0.86]]", None)},
        "sum to 1 within 1e-09"),
    Bad("authors-table-row-not-summing",
        edit(AUTHORS, ("[0.3254009068957252, 0.2818054517861927,",
                       "[0.3254009088957252, 0.2818054517861927,")),  # +2e-9
        {"nodes.o8.cpd.table[0][0]": ("cpd.table = [", "[nodes.o8]")}, "sum to 1 within 1e-09"),
    Bad("table-negative-entry",
        edit(BASE, ("cpd.given = [{ probs = [0.95, 0.05] }, { probs = [0.15, 0.85] }]",
                    "cpd.table = [[0.95, 0.05], [1.15, -0.15]]")),
        {"nodes.o1.cpd.table[1]": ("cpd.table = [[0.95, 0.05], [1.15, -0.15]]", None)},
        "non-negative"),
    Bad("unknown-parent", edit(BASE, ('parents = ["o2"]', 'parents = ["o22"]')),
        {"nodes.o7.parents": ('parents = ["o22"]', None)}, "unknown parent 'o22'"),
    Bad("cycle", edit(BASE, (O2_BLOCK, O2_BLOCK.replace('["sL"]', '["o7"]'))),
        {"nodes.o7.parents": ("parents =", "[nodes.o7]"),
         "nodes.o2.parents": ('parents = ["o7"]', None)}, "cycle"),
    Bad("negative-use", edit(BASE, (HRMS_USE, HRMS_USE.replace("use = 1", "use = -1"))),
        {"instruments[0].use": ("use = -1", None)}, "non-negative integer"),
    Bad("non-integer-use", edit(BASE, (HRMS_USE, HRMS_USE.replace("use = 1", "use = 1.5"))),
        {"instruments[0].use": ("use = 1.5", None)}, "integer"),
    Bad("use-above-capacity", edit(BASE, ("use = 89", "use = 101")),
        {"instruments[5].use": ("use = 101", None)}, "at most the chamber capacity"),
    Bad("observes-unknown-node", edit(BASE, ('observes = ["o5", "o7", "o8", "o10"]',
                                             'observes = ["o5", "o7", "o8", "o11"]')),
        {"instruments[0].observes": ('"o11"', None)}, "unknown node 'o11'"),
    Bad("observes-hidden-node", edit(BASE, ('observes = ["o1"]', 'observes = ["sL"]')),
        {"instruments[5].observes": ('observes = ["sL"]', None)}, "hidden node"),
    Bad("toml-syntax", edit(BASE, ("lambda = 0.72 ", "lambda = = 0.72 ")),
        {"<syntax>": ("lambda = = 0.72", None)}, "not valid toml"),
    Bad("beta-below-1-point", edit(BASE, (U_SHAPE, "{ beta = [0.25, 0.25] }")),
        {"nodes.o6.cpd.given[1].beta": ("{ beta = [0.25, 0.25] }", None)}, "infinite density"),
    Bad("wrong-number-of-given", edit(BASE, ("{ beta = [1, 10] }, { beta = [3, 1] }",
                                             "{ beta = [1, 10] }")),
        {"nodes.o5.cpd.given": ("cpd.given = [{ beta = [1, 10] }]", None)}, "expected 2 entries"),
    Bad("wrong-number-of-probs", edit(BASE, ("{ probs = [0.95, 0.05] }, { probs = [0.10, 0.90] }",
                                             "{ probs = [0.9, 0.05, 0.05] }, { probs = [0.10, 0.90] }")),
        {"nodes.o3.cpd.given[0].probs": ("[0.9, 0.05, 0.05]", None)}, "expected 2 values"),
    Bad("unknown-choice", edit(BASE, ('discretisation = "point"', 'discretisation = "spline"')),
        {"choices.discretisation": ('discretisation = "spline"', None)}, "expected one of point, bin"),
    Bad("product-factor-order", edit(BASE, ('parents = ["o4", "o5"]', 'parents = ["o5", "o4"]')),
        {"nodes.o8.cpd.product": ("cpd.product = [", "[nodes.o8]")}, "one factor per parent"),
    Bad("lambda-out-of-range", edit(BASE, ("lambda = 0.72 ", "lambda = 1.5 ")),
        {"reward.lambda": ("lambda = 1.5", None)}, "in [0, 1]"),
    Bad("duplicate-instrument", edit(BASE, ('name = "SMS"', 'name = "HRMS"')),
        {"instruments[1].name": ('name = "HRMS"', 'observes = ["o5", "o7", "o8", "o10"]')}, "unique"),
    Bad("format-version", edit(BASE, ("format_version = 1", "format_version = 2")),
        {"format_version": ("format_version = 2", None)}, "expected 1"),
    Bad("sd-zero-truncated-normal", edit(BASE, ("sd_fraction = 0.5 ", "sd_fraction = 0.0 ")),
        {"accumulation.sd_fraction": ("sd_fraction = 0.0", None)}, "deterministic"),
    Bad("tabular-likelihood-row", edit(TIGER, ("[[0.85, 0.15], [0.15, 0.85]]",
                                               "[[0.85, 0.15], [0.15, 0.75]]")),
        {"actions[0].likelihood[1]": ("likelihood = [[0.85", None)}, "sum to 1 within 1e-09"),
]
BAD_IDS = [b.id for b in BAD]


@pytest.fixture(scope="module")
def bad_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("bad-missions")
    for b in BAD:
        (d / f"{b.id}.toml").write_text(b.text, encoding="utf-8")
    return d


def expected_lines(b: Bad) -> dict:
    return {k: (None if v is None else line_no(b.text, *v)) for k, v in b.keys.items()}


def check_message(msg: str, path: Path, b: Bad) -> None:
    """One line; names the file, the key and (where known) file:line; says what was expected."""
    assert "\n" not in msg.strip()
    assert "Traceback" not in msg
    assert str(path) in msg
    lines = expected_lines(b)
    named = [k for k in lines if f"key '{k}'" in msg]
    assert len(named) == 1, f"message names none of the keys {sorted(lines)}: {msg}"
    want = lines[named[0]]
    if want is not None:
        assert f"{path}:{want}: " in msg, f"expected line {want}: {msg}"
    assert b.says.lower() in msg.lower(), msg


@pytest.mark.parametrize("b", BAD, ids=BAD_IDS)
def test_loader_rejects_bad_file(b: Bad, bad_dir: Path):
    path = bad_dir / f"{b.id}.toml"
    with pytest.raises(MissionError) as ei:
        M.load(path)
    e = ei.value
    assert isinstance(e, InputError)
    assert e.file == str(path)
    lines = expected_lines(b)
    assert e.key in lines, f"key {e.key!r}, expected one of {sorted(lines)}"
    assert e.line == lines[e.key]
    check_message(str(e), path, b)


def test_every_bad_file_differs_from_its_base_in_few_lines():
    """Each case isolates one defect: at most a handful of lines differ from the shipped file."""
    import difflib

    for b in BAD:
        base = AUTHORS if b.id.startswith("authors") else TIGER if b.id.startswith("tabular") else BASE
        d = [ln for ln in difflib.ndiff(base.splitlines(), b.text.splitlines())
             if ln[:2] in ("+ ", "- ")]
        assert 1 <= len(d) <= 2, (b.id, d)


def test_probs_within_tolerance_are_accepted():
    """1 ± 5e-10 is within the documented 1e-9; 1 + 2e-9 (the bad case above) is not."""
    m = M.loads(edit(BASE, ("{ probs = [0.15, 0.85] }", "{ probs = [0.15, 0.8500000005] }")))
    assert m.nodes["o1"].cpd[1, 1] == 0.8500000005


def test_missing_file(tmp_path):
    p = tmp_path / "nope.toml"
    with pytest.raises(MissionError) as ei:
        M.load(p)
    assert str(p) in str(ei.value) and "not found" in str(ei.value)


def test_not_utf8(tmp_path):
    p = tmp_path / "latin1.toml"
    p.write_bytes(BASE.encode("utf-8").replace(b'"sL"', b'"s\xe9L"'))  # a lone latin-1 byte
    with pytest.raises(MissionError) as ei:
        M.load(p)
    assert str(p) in str(ei.value) and "UTF-8" in str(ei.value)


# ---------------------------------------------------------------------------------------------
# the CLI on bad files

def _run_cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "lifedet.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


CLI_SAMPLE = ["missing-key", "toml-syntax", "cycle", "beta-below-1-point", "non-integer-use"]


def test_cli_exit_2_one_message(bad_dir: Path):
    """A handful of kinds through a real `python -m lifedet.cli model --mission BAD.toml`."""
    procs = {i: _run_cli("model", "--mission", str(bad_dir / f"{i}.toml")) for i in CLI_SAMPLE}
    byid = {b.id: b for b in BAD}
    for i, p in procs.items():
        out, err = p.communicate(timeout=120)
        assert p.returncode == 2, (i, err)
        assert out == ""
        assert err.startswith("lifedet: error: ") and err.endswith("\n")
        check_message(err, bad_dir / f"{i}.toml", byid[i])


def test_cli_console_script(bad_dir: Path):
    """The installed `lifedet` entry point behaves the same as `python -m lifedet.cli`."""
    import shutil

    exe = shutil.which("lifedet")
    if exe is None:
        pytest.skip("console script not on PATH")
    path = bad_dir / "unknown-parent.toml"
    p = subprocess.run([exe, "model", "--mission", str(path)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    check_message(p.stderr, path, {b.id: b for b in BAD}["unknown-parent"])


_LOOP = r"""
import contextlib, io, json, sys, traceback
from lifedet.cli import main
out = {}
for f in sys.argv[1:]:
    err, std = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
        try:
            rc = main(["model", "--mission", f])
        except SystemExit as e:
            rc = e.code
        except BaseException:
            rc = "escaped: " + traceback.format_exc()
    out[f] = {"rc": rc, "stderr": err.getvalue(), "stdout": std.getvalue()}
print(json.dumps(out))
"""


def test_cli_all_bad_files_in_one_process(bad_dir: Path):
    files = [str(bad_dir / f"{b.id}.toml") for b in BAD]
    p = subprocess.run([sys.executable, "-c", _LOOP, *files], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert "Traceback" not in p.stderr
    res = json.loads(p.stdout)
    for b, f in zip(BAD, files):
        r = res[f]
        assert r["rc"] == 2, (b.id, r)
        assert r["stdout"] == ""
        assert r["stderr"].startswith("lifedet: error: "), (b.id, r["stderr"])
        check_message(r["stderr"], Path(f), b)


# ---------------------------------------------------------------------------------------------
# good behaviour


def test_default_mission_values(default_mission):
    m = default_mission
    assert m.name == "orbilander" and m.kind == "bayesnet"
    assert m.capacity == 100 and m.n_volumes == 101
    assert [i.name for i in m.instruments] == ["HRMS", "SMS", "uCE-LIF", "ESA", "Microscope",
                                               "Nanopore"]
    assert [i.use for i in m.instruments] == [1, 6, 1, 3, 1, 89]
    assert [i.observes for i in m.instruments] == [("o5", "o7", "o8", "o10"), ("o5", "o6"),
                                                   ("o5", "o6"), ("o7", "o8"), ("o2", "o3"),
                                                   ("o1",)]
    assert list(m.nodes) == ["sL", "o1", "o2", "o3", "o4", "o5", "o6", "o7", "o8", "o9", "o10"]
    assert {n: m.nodes[n].card for n in m.nodes} == {
        "sL": 2, "o1": 2, "o2": 2, "o3": 2, "o4": 2, "o5": 23, "o6": 10, "o7": 5, "o8": 5,
        "o9": 14, "o10": 10}
    assert m.hidden_states == ("abiotic", "biotic") and m.hidden_node == "sL"
    assert m.prior.tolist() == [0.9, 0.1]
    assert (m.reward.lam, m.reward.tau, m.reward.infeasible_penalty) == (0.72, 0.0, -10000.0)
    assert m.reward.running_cost == "current_volume"
    assert m.discount == 0.9
    assert (m.accumulation.rate, m.accumulation.sd_fraction, m.accumulation.kernel) == (
        0.03, 0.5, "truncated_normal")
    assert m.choices == M.Choices(discretisation="point", informative="feasible",
                                  declaration="terminal", zero_likelihood="keep_belief",
                                  conops="algorithm1")
    assert M.load(M.default_path()).text == BASE


def test_authors_mission_differs_only_where_documented(default_mission, authors_mission):
    a, d = authors_mission, default_mission
    assert a.choices.informative == "post_volume" and d.choices.informative == "feasible"
    assert a.nodes["o8"].form == "table" and a.nodes["o9"].form == "table"
    for n in d.nodes:
        if n not in ("o8", "o9"):
            np.testing.assert_array_equal(a.nodes[n].cpd, d.nodes[n].cpd)
    assert [i.use for i in a.instruments] == [i.use for i in d.instruments]


def test_load_by_shipped_name_and_path(tmp_path):
    t = M.load("tiger")
    assert t.kind == "tabular" and t.name == "tiger"
    assert t.hidden_states == ("tiger-left", "tiger-right")
    assert t.prior.tolist() == [0.5, 0.5] and t.discount == 0.95
    assert [i.name for i in t.instruments] == ["listen"]
    assert [d.name for d in t.declarations] == ["open-left", "open-right"]
    assert [d.declares for d in t.declarations] == [1, 0]
    assert t.choices.declaration == "reset"
    assert {"orbilander", "orbilander-authors", "tiger"} <= set(M.shipped_missions())
    p = tmp_path / "tiger-copy.toml"
    p.write_text(TIGER)
    assert M.load(str(p)).name == "tiger" and M.load(p).source == str(p)


def test_tabular_likelihood_orientation():
    """File rows are hidden states, columns outcomes; the Instrument stores (K, n_y)."""
    text = edit(TIGER, ("[[0.85, 0.15], [0.15, 0.85]]", "[[0.7, 0.3], [0.1, 0.9]]"))
    lik = M.loads(text).instruments[0].likelihood
    np.testing.assert_array_equal(lik, [[0.7, 0.1], [0.3, 0.9]])
    np.testing.assert_array_equal(M.loads(text).declarations[0].reward, [-100.0, 10.0])


def test_beta_below_1_accepted_with_bin_discretisation():
    """The V_B chirality Beta(0.25, 0.25) is undefined by points but fine by bin integration."""
    from scipy import stats

    text = edit(BASE, (U_SHAPE, "{ beta = [0.25, 0.25] }"),
                ('discretisation = "point"', 'discretisation = "bin"'))
    m = M.loads(text)
    # Beta(1/4, 1/4) is symmetric: cdf via scipy, independently of the loader's call order
    want = np.diff(stats.beta.cdf(np.linspace(0, 1, 11), 0.25, 0.25))
    np.testing.assert_allclose(m.nodes["o6"].cpd[1], want / want.sum(), rtol=0, atol=1e-12)
    assert np.all(np.isfinite(m.nodes["o6"].cpd))


def _data_without(d: dict, *paths: tuple[str, str]) -> dict:
    d = json.loads(json.dumps(d))
    for sec, key in paths:
        del d[sec][key]
    return d


def test_with_overrides_rewrites_text_in_place(default_mission):
    m = default_mission
    new = m.with_overrides(lam=0.935, accumulation_rate=0.1)
    assert new.reward.lam == 0.935 and new.accumulation.rate == 0.1
    # the original is untouched
    assert m.reward.lam == 0.72 and m.accumulation.rate == 0.03 and m.text == BASE
    old_lines, new_lines = m.text.splitlines(), new.text.splitlines()
    assert len(old_lines) == len(new_lines)
    diff = [(a, b) for a, b in zip(old_lines, new_lines) if a != b]
    assert len(diff) == 2
    (l_old, l_new), (r_old, r_new) = diff
    assert l_old.startswith("lambda = 0.72") and l_new.startswith("lambda = 0.935")
    assert r_old.startswith("rate = 0.03") and r_new.startswith("rate = 0.1")
    # comments preserved on the rewritten lines, and everywhere else
    assert l_new.endswith("# paper: the Pareto-frontier policy")
    assert r_new.split("#", 1)[1] == r_old.split("#", 1)[1]
    assert [ln for ln in new_lines if ln.lstrip().startswith("#")] == \
        [ln for ln in old_lines if ln.lstrip().startswith("#")]
    # everything else parses to the same data
    a, b = tomllib.loads(m.text), tomllib.loads(new.text)
    assert b["reward"]["lambda"] == 0.935 and b["accumulation"]["rate"] == 0.1
    assert _data_without(a, ("reward", "lambda"), ("accumulation", "rate")) == \
        _data_without(b, ("reward", "lambda"), ("accumulation", "rate"))
    assert new.reward.tau == m.reward.tau and new.discount == m.discount
    assert new.accumulation.sd_fraction == 0.5 and new.capacity == 100
    assert new.source == m.source
    for n in m.nodes:
        np.testing.assert_array_equal(new.nodes[n].cpd, m.nodes[n].cpd)


def test_with_overrides_tau_and_only_one(default_mission):
    new = default_mission.with_overrides(tau=0.25)
    assert new.reward.tau == 0.25 and new.reward.lam == 0.72 and new.accumulation.rate == 0.03
    only = default_mission.with_overrides(lam=0.5)
    assert only.accumulation.rate == 0.03
    assert sum(a != b for a, b in zip(only.text.splitlines(), BASE.splitlines())) == 1


def test_with_overrides_adds_missing_key():
    """A file without `tau` gets the key written under its section."""
    m = M.loads(edit(BASE, ("tau = 0.0 ", "# tau = 0.0 ")))
    assert m.reward.tau == 0.0
    new = m.with_overrides(tau=0.5)
    assert new.reward.tau == 0.5 and tomllib.loads(new.text)["reward"]["tau"] == 0.5


def test_with_overrides_needs_bayesnet():
    with pytest.raises(MissionError):
        M.load("tiger").with_overrides(lam=0.5)


@settings(max_examples=25, deadline=None)
@given(lam=st.floats(0.0, 1.0), rate=st.floats(1e-6, 1.0))
def test_with_overrides_round_trips_any_float(default_mission, lam, rate):
    new = default_mission.with_overrides(lam=lam, accumulation_rate=rate)
    assert new.reward.lam == lam and new.accumulation.rate == rate
    assert M.loads(new.text).reward.lam == lam
    assert not math.isnan(new.reward.lam)


# ---------------------------------------------------------------------------------------------
# [resources] (lifedet.resources)


@pytest.mark.parametrize("old,new,key", [
    ("reserve = 2 ", "reserve = 20 ", "resources.energy.reserve"),  # above the capacity
    ("initial = 8 ", "initial = 1 ", "resources.energy.initial"),  # below the reserve
    ("recharge = 3.0 ", 'recharge = "x" ', "resources.energy.recharge"),
    ("degradation = 0.22 ", "degradation = 1.5 ", "resources.energy.degradation"),
    ("declare = 1 ", "declare = 1\nfoo = 2 ", "resources.energy.foo"),
    ("max_age = 6 ", "max_age = 0 ", "resources.sample_age.max_age"),
    ("loss_cost = 1.0 ", "loss_cost = -1.0 ", "resources.sample_age.loss_cost"),
    ("energy = 3                # assumption: the separation", "energy = 9 # ", "instruments[1].energy"),
    ("energy = 2                # assumption: a mass", "# ", "instruments[0].energy"),  # required
])
def test_bad_resource_tables_name_key_and_line(old, new, key):
    text = M.load("orbilander-power").text
    assert text.count(old) == 1, old
    bad = text.replace(old, new)
    with pytest.raises(MissionError) as ei:
        M.loads(bad, source="power.toml")
    e = ei.value
    assert e.key == key and e.file == "power.toml"
    if key != "instruments[0].energy":  # a missing key is named at its table
        assert e.line is not None and key.split(".")[-1] in bad.splitlines()[e.line - 1]


def test_an_energy_draw_without_an_energy_table_is_refused():
    text = M.load().text.replace('use = 6\n', 'use = 6\nenergy = 2\n', 1)
    with pytest.raises(MissionError, match=r"needs a \[resources.energy\] table") as ei:
        M.loads(text)
    assert ei.value.key == "instruments[1].energy"


def test_the_power_mission_is_the_default_mission_plus_resources():
    """Without its [resources] table and energy draws orbilander-power compiles to the default
    mission's model (the fingerprint hashes no names)."""
    import re

    from lifedet.model import build_model

    text = M.load("orbilander-power").text
    text = re.sub(r"\n\[resources\.energy\].*?\n(?=\n# -{20})", "\n", text, flags=re.S)
    text = re.sub(r"\nenergy = \d+[^\n]*", "", text)
    assert not re.search(r"^\[resources", text, re.M) and not re.search(r"^energy =", text, re.M)
    plain = M.loads(text)
    assert build_model(plain).fingerprint == build_model(M.load()).fingerprint
    power = build_model(M.load("orbilander-power"))
    assert power.n_volumes == 101 * 9 * 7 and power.start_state == power.space.encode(0, 8, 0)
