"""The `[uncertainty]` table (its schema and parser in lifedet/uncertaintytable.py, below the
mission; the draws in lifedet/uncertainty.py, above it): validation with key and line, and the
draws: reproducible from (seed, i) alone, the nominal model's shapes and support, the nominal
mission itself when nothing is uncertain, and no effect on the model fingerprint."""
from __future__ import annotations

import re

import numpy as np
import pytest

from lifedet import mission as M
from lifedet import uncertainty as U
from lifedet.cli import main
from lifedet.errors import MissionError
from lifedet.model import build_model
from lifedet.tomlsource import line_of


def _without_table(text: str) -> str:
    return text[:text.index("\n[uncertainty]")] + "\n"


def _with(default_mission, table: str) -> M.Mission:
    return M.loads(_without_table(default_mission.text) + table, source="<test>")


def test_the_default_mission_ships_a_documented_table(default_mission):
    u = default_mission.uncertainty
    assert u is not None and not u.is_zero
    assert {n.node for n in u.nodes} >= {"sL", "o5", "o6"}
    block = default_mission.text[default_mission.text.index("\n[uncertainty]"):]
    assert "ASSUMPTION" in default_mission.text
    for n in u.nodes:  # every node line says where its numbers come from
        line = next(x for x in block.splitlines() if x.startswith(f"{n.node} ="))
        assert "#" in line, line


def test_loading_a_mission_parses_the_table_without_the_draws():
    """The mission loader needs only the schema and parser: the draws (and what they import)
    stay out of every command that merely loads a mission."""
    import subprocess
    import sys

    code = ("import sys; from lifedet import mission as M; m = M.load(); "
            "print(type(m.uncertainty).__module__, 'lifedet.uncertainty' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == ["lifedet.uncertaintytable", "False"]
    assert U.Uncertainty is type(M.load().uncertainty)  # the draws module re-exports the types


def test_the_table_is_not_part_of_the_model(default_mission, default_model):
    bare = M.loads(_without_table(default_mission.text))
    assert bare.uncertainty is None
    assert build_model(bare, cache=False).fingerprint == default_model.fingerprint


@pytest.mark.parametrize("table, key, words", [
    ("[uncertainty]\nfoo = 1\n", "uncertainty.foo", "unknown key"),
    ("[uncertainty.nodes]\no99 = { concentration = 5 }\n", "uncertainty.nodes.o99", "unknown node"),
    ("[uncertainty.nodes]\no5 = { spread = -0.1 }\n", "uncertainty.nodes.o5.spread", "[0, 1]"),
    ("[uncertainty.nodes]\no5 = { spread = 2 }\n", "uncertainty.nodes.o5.spread", "[0, 1]"),
    ("[uncertainty.nodes]\no1 = { spread = 0.1 }\n", "uncertainty.nodes.o1.spread", "no beta or gaussian"),
    ("[uncertainty.nodes]\no5 = { temper = \"a\" }\n", "uncertainty.nodes.o5.temper", "expected a number"),
    ("[uncertainty.nodes]\no6 = { concentration = 0 }\n", "uncertainty.nodes.o6.concentration", "positive"),
    ("[uncertainty.nodes]\no6 = { concentration = nan }\n", "uncertainty.nodes.o6.concentration", "finite"),
    ("[uncertainty.nodes]\no6 = { weight = 3 }\n", "uncertainty.nodes.o6.weight", "unknown key"),
    ("[uncertainty.nodes]\no6 = {}\n", "uncertainty.nodes.o6", "at least one"),
    ("[uncertainty]\nnodes = 3\n", "uncertainty.nodes", "expected a table"),
])
def test_bad_values_name_the_key_and_its_line(default_mission, table, key, words):
    text = _without_table(default_mission.text) + table
    with pytest.raises(MissionError) as e:
        M.loads(text, source="bad.toml")
    assert e.value.key == key and words in str(e.value)
    assert e.value.line is not None and e.value.line == line_of(text, key.split("."))
    assert f"bad.toml:{e.value.line}" in str(e.value)


def test_bad_values_exit_2_on_the_command_line(default_mission, tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(_without_table(default_mission.text) + "[uncertainty.nodes]\no5 = { spread = 3 }\n")
    assert main(["model", "--mission", str(p)]) == 2
    err = capsys.readouterr().err
    line = len(p.read_text().splitlines())
    assert f"{p}:{line}: key 'uncertainty.nodes.o5.spread'" in err


def test_draws_depend_only_on_seed_and_index(default_mission):
    a = U.draw(default_mission, 7, 3)
    for i in (0, 5, 1):  # other draws in between change nothing
        U.draw(default_mission, 7, i)
    b = U.draw(default_mission, 7, 3)
    assert a.text == b.text
    for n in a.nodes:
        assert np.array_equal(a.nodes[n].cpd, b.nodes[n].cpd)
    assert not np.array_equal(a.nodes["o5"].cpd, U.draw(default_mission, 7, 4).nodes["o5"].cpd)
    assert not np.array_equal(a.nodes["o5"].cpd, U.draw(default_mission, 8, 3).nodes["o5"].cpd)
    assert np.array_equal(a.nodes["o9"].cpd, default_mission.nodes["o9"].cpd)  # not uncertain


def test_a_draw_keeps_shapes_and_support_and_is_a_mission_file(default_mission, default_model):
    for i in range(3):
        d = U.draw(default_mission, 0, i)
        assert d.uncertainty is None and "[uncertainty]" not in d.text
        again = M.loads(d.text)  # a draw is a valid mission that parses back to itself
        for name, node in default_mission.nodes.items():
            cpd = d.nodes[name].cpd
            assert cpd.shape == node.cpd.shape
            assert np.array_equal(cpd > 0, node.cpd > 0), name  # certain outcomes stay certain
            assert np.allclose(cpd.sum(axis=-1), 1.0)
            assert np.array_equal(again.nodes[name].cpd, cpd)
        m = build_model(d, cache=False)
        for o, p in zip(m.obs, default_model.obs):
            assert (o is None) == (p is None)
            if o is not None:
                assert o.shape == p.shape and np.array_equal(o > 0, p > 0)
        assert m.acc_kernel.shape == default_model.acc_kernel.shape
        assert 0 < U.divergence(default_model.obs, m.obs) < 1


def test_prior_false_keeps_the_prior_and_draws_the_same_network(default_mission):
    full = U.draw(default_mission, 2, 9)
    world = U.draw(default_mission, 2, 9, prior=False)
    assert not np.array_equal(full.prior, default_mission.prior)
    assert np.array_equal(world.prior, default_mission.prior)
    for n in default_mission.nodes:
        if n != "sL":
            assert np.array_equal(world.nodes[n].cpd, full.nodes[n].cpd)


def test_zero_uncertainty_draws_are_the_nominal_mission(default_mission):
    for table in ("[uncertainty]\n", "[uncertainty.nodes]\no5 = { spread = 0.0, temper = 0 }\n"):
        m = _with(default_mission, table)
        assert m.uncertainty.is_zero
        assert U.draw(m, 0, 0) is m and U.draw(m, 11, 123) is m
    with pytest.raises(ValueError):
        U.draw(M.loads(_without_table(default_mission.text)), 0, 0)


def test_each_mechanism_varies_what_it_says(default_mission):
    only = {
        "spread": "[uncertainty.nodes]\no5 = { spread = 0.2 }\n",
        "temper": "[uncertainty.nodes]\no5 = { temper = 0.2 }\n",
        "concentration": "[uncertainty.nodes]\no5 = { concentration = 30 }\n",
    }
    nominal = default_mission.nodes["o5"].cpd
    for name, table in only.items():
        d = U.draw(_with(default_mission, table), 0, 1)
        cpd = d.nodes["o5"].cpd
        assert not np.array_equal(cpd, nominal), name
        assert np.array_equal(cpd > 0, nominal > 0), name
        for other in ("o6", "sL", "o8"):
            assert np.array_equal(d.nodes[other].cpd, default_mission.nodes[other].cpd)
    # tempering scales every log-likelihood ratio of the node by one factor
    d = U.draw(_with(default_mission, only["temper"]), 0, 1)
    pos = (nominal > 0).all(axis=0)
    r_nom = np.log(nominal[1, pos]) - np.log(nominal[0, pos])
    r_new = np.log(d.nodes["o5"].cpd[1, pos]) - np.log(d.nodes["o5"].cpd[0, pos])
    k = (r_new - r_new.mean()) / (r_nom - r_nom.mean())
    assert np.allclose(k, k[0]) and k[0] != 1.0


def test_dirichlet_draws_never_underflow_to_zero():
    g = np.random.default_rng(0)
    mean = np.array([1e-300, 1e-20, 0.0, 1.0 - 1e-20])
    for _ in range(50):
        x = U.dirichlet(g, mean, 10.0)
        assert x[2] == 0.0 and np.all(x[[0, 1, 3]] > 0) and abs(x.sum() - 1.0) < 1e-12


def test_concentration_sets_the_spread_of_a_probability(default_mission):
    m = _with(default_mission, "[uncertainty.nodes]\nsL = { concentration = 100 }\n")
    u, node = m.uncertainty.of("sL"), m.nodes["sL"]
    p = np.array([U.perturbed_cpd(m, node, u, 0, i)[1] for i in range(2000)])
    assert abs(p.mean() - 0.1) < 0.003
    assert abs(p.std() - np.sqrt(0.1 * 0.9 / 101)) < 0.002
    assert np.array_equal(U.draw(m, 0, 5).prior, U.perturbed_cpd(m, node, u, 0, 5))


def test_the_authors_missions_inherit_or_skip_the_table():
    authors = M.load("orbilander-authors")
    assert authors.uncertainty is not None  # generated from orbilander.toml
    assert M.load("orbilander-authors-testnet").uncertainty is None
    d = U.draw(authors, 0, 0)
    assert np.array_equal(d.nodes["o8"].cpd > 0, authors.nodes["o8"].cpd > 0)


def test_tabular_missions_refuse_the_table(tiger_mission):
    text = tiger_mission.text + "\n[uncertainty]\n"
    with pytest.raises(MissionError, match=re.escape("uncertainty")):
        M.loads(text)
