"""APPL's `.pomdpx` writer (MOMDP form), read back with the TBL reader and compared with the
flat model; the small-probability warning; `lifedet export --format pomdpx`."""
from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.sparse as sp
import tomlkit

from lifedet import cli
from lifedet import mission as M
from lifedet.errors import InputError
from lifedet.formats import APPL_DROP, flat_model, layout
from lifedet.formats.pomdpx import dense, read_pomdpx, write_pomdpx
from lifedet.model import build_model


@pytest.fixture(scope="module")
def small_models(default_mission, default_model):
    """14-unit chambers (the network's likelihoods reused): default rules, post_volume, reset."""
    out = {}
    for name, choices in (("feasible", {}), ("post_volume", {"informative": "post_volume"}),
                          ("reset", {"declaration": "reset"})):
        doc = tomlkit.parse(default_mission.text)
        doc["chamber"]["capacity"] = 14
        doc["instruments"][5]["use"] = 7
        doc["accumulation"]["rate"] = 0.2
        for k, v in choices.items():
            doc["choices"][k] = v
        out[name] = build_model(M.loads(tomlkit.dumps(doc)), likelihoods=default_model.likelihoods)
    return out


def px_to_flat(px, model):
    """The factored file as flat arrays in lifedet's layout (T, O, R, start), for comparison."""
    v = px.values
    L = layout(model)
    X, m, K = L.n_volumes, L.per_volume, L.n_outcomes
    A = model.n_actions
    tv = dense(px.transition["vol_1"], v, ("action", "vol_0", "life_0"))  # (A, X, m, X)
    tl = dense(px.transition["life_1"], v, ("action", "life_0"))  # (A, m, m)
    T = tv[:, :, :, :, None] * tl[:, None, :, None, :]  # (A, X, m, X, m)
    ob = dense(px.observation["outcome"], v, ("action", "vol_1", "life_1"))  # (A, X, m, 1 + K_max)
    O = np.zeros((A, X, m, X, K))
    xs = np.arange(X)
    O[:, xs, :, xs, :ob.shape[-1] - 1] = ob[:, :, :, 1:].transpose(1, 0, 2, 3)
    O[:, xs, :, xs, 0] += ob[:, :, :, 0].transpose(1, 0, 2)
    R = dense(px.reward["reward"], v, ("action", "vol_0", "life_0"))[..., 0]
    start = (dense(px.initial["vol_0"], v, ())[:, None] * dense(px.initial["life_0"], v, ())[None, :])
    return T.reshape(A, X * m, X * m), O.reshape(A, X * m, X * K), R.reshape(A, X * m), start.ravel()


@pytest.mark.parametrize("which", ["feasible", "post_volume", "reset"])
def test_pomdpx_round_trip(small_models, which, tmp_path):
    model = small_models[which]
    path = tmp_path / "m.pomdpx"
    write_pomdpx(model, path)
    px = read_pomdpx(path)
    assert px.state_vars == (("vol_0", "vol_1"), ("life_0", "life_1"))
    assert px.fully_observed == {"vol_0": True, "life_0": False}
    assert px.values["action"] == model.action_names and px.discount == model.discount
    T, O, R, start = px_to_flat(px, model)
    fm = flat_model(model)
    for a in range(model.n_actions):
        np.testing.assert_allclose(T[a], fm.T[a].toarray(), atol=1e-12, rtol=0)
        assert abs(sp.csr_matrix(O[a]) - fm.O[a]).max() <= 1e-12
    np.testing.assert_allclose(R, fm.R, atol=0, rtol=0)
    np.testing.assert_allclose(start, fm.start, atol=1e-15, rtol=0)


def test_terminal_is_absorbing_as_appl_detects_it(small_models, tmp_path):
    """Probability-1 self-loop in both variables and reward 0 under every action."""
    model = small_models["feasible"]
    write_pomdpx(model, tmp_path / "m.pomdpx")
    px = read_pomdpx(tmp_path / "m.pomdpx")
    v = px.values
    t = v["life_0"].index("terminal")
    tv = dense(px.transition["vol_1"], v, ("action", "vol_0", "life_0"))
    tl = dense(px.transition["life_1"], v, ("action", "life_0"))
    R = dense(px.reward["reward"], v, ("action", "vol_0", "life_0"))[..., 0]
    for a in range(model.n_actions):
        np.testing.assert_array_equal(tv[a, :, t, :], np.eye(model.n_volumes))
        assert tl[a, t, t] == 1.0
        assert np.all(R[a, :, t] == 0)
    # and no other state is absorbing
    for y in range(2):
        assert not all(tl[a, y, y] == 1 and np.all(np.diag(tv[a, :, y, :]) == 1) and np.all(R[a, :, y] == 0)
                       for a in range(model.n_actions))


def test_uniform_initial(small_models, tmp_path):
    model = small_models["feasible"]
    write_pomdpx(model, tmp_path / "u.pomdpx", initial="uniform")
    px = read_pomdpx(tmp_path / "u.pomdpx")
    np.testing.assert_allclose(dense(px.initial["vol_0"], px.values, ()), 1 / model.n_volumes, atol=1e-16)


def test_tiger_round_trip(tiger_model, tmp_path):
    write_pomdpx(tiger_model, tmp_path / "t.pomdpx")
    px = read_pomdpx(tmp_path / "t.pomdpx")
    T, O, R, start = px_to_flat(px, tiger_model)
    fm = flat_model(tiger_model)
    for a in range(3):
        np.testing.assert_allclose(T[a], fm.T[a].toarray(), atol=1e-15)
        np.testing.assert_allclose(O[a], fm.O[a].toarray(), atol=1e-15)
    np.testing.assert_array_equal(R, fm.R)
    assert px.values["life_0"] == ("tiger-left", "tiger-right")  # reset: no terminal value


def test_default_export_counts_small_probabilities(default_model, tmp_path, capsys):
    """The warning's numbers are the entries APPL's parser will drop (|p| <= 1e-6)."""
    path = tmp_path / "d.pomdpx"
    code = cli.main(["export", "--format", "pomdpx", "-o", str(path)])
    err = capsys.readouterr().err
    assert code == 0
    assert cli.main(["export", "--format", "pomdpx", "-o", str(tmp_path / "again.pomdpx")]) == 0
    capsys.readouterr()
    assert (tmp_path / "again.pomdpx").read_bytes() == path.read_bytes()  # deterministic
    st = write_pomdpx(default_model, tmp_path / "lib.pomdpx")
    probs = [float(p) for p in re.findall(r"<ProbTable>([^<]+)</ProbTable>", path.read_text())]
    small = [p for p in probs if 0 < p <= APPL_DROP]
    assert st.small_count == len(small) > 0
    assert st.small_mass == pytest.approx(sum(small))
    assert f"{len(small):,} probabilities <= 1e-06" in err and "drops them without renormalising" in err
    assert all("e" not in s and not s.startswith(".") for s in re.findall(r"<ProbTable>([^<]+)<", path.read_text()))
    assert st.bytes < 3e6


def test_default_pomdpx_reads_back(default_model, tmp_path):
    write_pomdpx(default_model, tmp_path / "d.pomdpx")
    px = read_pomdpx(tmp_path / "d.pomdpx")
    assert len(px.values["vol_0"]) == 101 and px.values["life_0"] == ("abiotic", "biotic", "terminal")
    assert len(px.values["outcome"]) == 5751
    ob = px.observation["outcome"].cells.toarray().reshape(9, 101, 3, 5751)
    np.testing.assert_allclose(ob.sum(axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(ob[0, 50, :2, 1:], default_model.obs[0].T, atol=1e-15)


def test_reader_errors(tmp_path):
    bad = tmp_path / "bad.pomdpx"
    bad.write_text("<pomdpx><Variable>\n<StateVar></pomdpx>")
    with pytest.raises(InputError, match=r"bad.pomdpx:2: not well-formed XML"):
        read_pomdpx(bad)
    with pytest.raises(InputError, match="file not found"):
        read_pomdpx(tmp_path / "none.pomdpx")


def test_declared_sizes_are_checked_before_allocating(tmp_path):
    """<NumValues> of 10⁹, and a table whose wildcards expand to 10¹² cells, are refused with
    the claim and the limit before the values or cells are made."""
    big = tmp_path / "big.pomdpx"
    big.write_text('<pomdpx><Variable><StateVar vnamePrev="s0" vnameCurr="s1"><NumValues>1000000000'
                   "</NumValues></StateVar></Variable></pomdpx>")
    with pytest.raises(InputError, match=r"big\.pomdpx: declares <NumValues>1,000,000,000</NumValues>: .*"
                                         r"at most 2 GiB"):
        read_pomdpx(big)
    wide = tmp_path / "wide.pomdpx"
    wide.write_text('<pomdpx><Variable><StateVar vnamePrev="s0" vnameCurr="s1"><NumValues>1000000</NumValues>'
                    '</StateVar><ActionVar vname="a"><NumValues>1</NumValues></ActionVar></Variable>'
                    "<Discount>0.9</Discount><StateTransitionFunction><CondProb><Var>s1</Var><Parent>a s0</Parent>"
                    '<Parameter type="TBL"><Entry><Instance>* * *</Instance><ProbTable>uniform</ProbTable>'
                    "</Entry></Parameter></CondProb></StateTransitionFunction></pomdpx>")
    with pytest.raises(InputError, match=r"wide\.pomdpx: declares <Instance>\* \* \*</Instance> of 's1', "
                                         r"1,000,000,000,000 cells"):
        read_pomdpx(wide)
