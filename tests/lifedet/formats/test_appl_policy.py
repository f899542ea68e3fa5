"""APPL `.policy` files onto lifedet policies: both vector forms, both layouts, every defect an
exit 2 naming the vector and the field; the imported npz works with inspect/simulate/verify."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from lifedet import cli
from lifedet.errors import InputError
from lifedet.formats import layout
from lifedet.formats.appl_policy import import_policy, read_policy
from lifedet.policy import AlphaVectorPolicy

DATA = Path(__file__).resolve().parents[2] / "data"


def appl_xml(rows, actions, obs, vector_length, num_obs, sparse=(), numvectors=True) -> str:
    """An APPL-style policy document (rows in `sparse` as <SparseVector>)."""
    out = ['<?xml version="1.0" encoding="ISO-8859-1"?>',
           '<Policy version="0.1" type="value" model="test">',
           f'<AlphaVector vectorLength="{vector_length}" numObsValue="{num_obs}"'
           + (f' numVectors="{len(rows)}">' if numvectors else ">")]
    for i, (r, a, o) in enumerate(zip(rows, actions, obs)):
        if i in sparse:
            ents = "".join(f"<Entry>{k} {float(v)!r}</Entry>" for k, v in enumerate(r) if v != 0)
            out.append(f'<SparseVector action="{a}" obsValue="{o}">{ents}</SparseVector>')
        else:
            out.append(f'<Vector action="{a}" obsValue="{o}">' + " ".join(repr(float(v)) for v in r) + " </Vector>")
    out.append("</AlphaVector> </Policy>")
    return "\n".join(out) + "\n"


def momdp_rows(policy: AlphaVectorPolicy, model):
    L = layout(model)
    rows = np.zeros((len(policy.alpha), L.per_volume))
    rows[:, :2] = policy.alpha
    return rows, policy.action, policy.volume


def flat_rows(policy: AlphaVectorPolicy, model):
    """Each lifedet row as a flat vector: its volume's entries, -1e6 elsewhere (never wins)."""
    L = layout(model)
    rows = np.full((len(policy.alpha), L.n_volumes, L.per_volume), -1e6)
    rows[np.arange(len(policy.alpha)), policy.volume, :2] = policy.alpha
    rows[:, :, 2] = 0.0
    return rows.reshape(len(policy.alpha), -1), policy.action, np.zeros(len(policy.alpha), dtype=int)


def same_actions(p: AlphaVectorPolicy, q: AlphaVectorPolicy, n_volumes: int) -> None:
    b = np.concatenate([np.linspace(0, 1, 2001), [0.1]])
    for x in range(n_volumes):
        xs = np.full(len(b), x)
        np.testing.assert_array_equal(p.regions.actions(xs, b), q.regions.actions(xs, b))
        np.testing.assert_allclose(p.value(x, np.c_[1 - b, b]), q.value(x, np.c_[1 - b, b]), atol=1e-12)


def _run(argv, capsys):
    code = cli.main(argv)
    out = capsys.readouterr()
    assert "Traceback" not in out.err and "internal error" not in out.err
    return code, out


# ---------------------------------------------------------------------------------------------


def test_tiger_fixture_dense_and_sparse(tiger_model, tiger_mission):
    ap = read_policy(DATA / "tiger.policy")
    assert (ap.vector_length, ap.num_obs_value, ap.sparse) == (2, 1, 2)
    np.testing.assert_array_equal(ap.alpha, [[28.4028, -81.5972], [24.6957, 3.01478], [19.3714, 19.3714],
                                             [3.01478, 24.6957], [-81.5972, 28.4028]])
    np.testing.assert_array_equal(ap.action, [2, 0, 0, 0, 1])
    pol, info = import_policy(ap, tiger_model, mission_toml=tiger_mission.text, solver={"name": "t"})
    assert info["form"] == "momdp" and info["rows_kept"] == 5  # every vector wins somewhere
    np.testing.assert_array_equal(pol.alpha, ap.alpha)
    np.testing.assert_array_equal(pol.action, ap.action)
    assert pol.act(0, [0.5, 0.5]) == 0 and pol.act(0, [0.99, 0.01]) == 2 and pol.act(0, [0.01, 0.99]) == 1


def test_import_command_tiger(tmp_path, capsys):
    out = tmp_path / "tiger.npz"
    code, res = _run(["import-policy", str(DATA / "tiger.policy"), "--pomdp", str(DATA / "tiger.pomdp"),
                      "--solver-name", "sarsop.jl", "-o", str(out), "--json"], capsys)
    assert code == 0, res.err
    summary = json.loads(res.out)
    assert summary["start"]["value"] == pytest.approx(19.3714)
    assert summary["start"]["lifedet_lower"] <= 19.371369 <= summary["start"]["lifedet_upper"]
    pol = AlphaVectorPolicy.load(out)
    meta = pol.solver
    assert meta["name"] == "sarsop.jl" and meta["stop_reason"] == "imported"
    assert meta["options"]["sha256"] == hashlib.sha256((DATA / "tiger.policy").read_bytes()).hexdigest()
    assert meta["root_gap"] == pytest.approx(meta["root_upper"][0] - meta["root_lower"][0])
    # 19.3714 is above the optimum 19.37137 by less than the 6-digit rounding: no warning
    assert "warning" not in res.err
    code, res = _run(["inspect", str(out)], capsys)
    assert code == 0 and "open-left" in res.out


def test_pomdp_file_states_in_file_order(tmp_path, capsys):
    """With --pomdp the vectors follow the file's states: here the absorbing one comes first."""
    text = (DATA / "tiger-terminal.pomdp").read_text().replace(
        "states: tiger-left tiger-right done", "states: done tiger-left tiger-right").replace(
        "0.0 0.0 1.0", "1.0 0.0 0.0").replace("O: listen : tiger-left\n0.85 0.15", "O: listen : tiger-left : 0 0.85\n"
                                              "O: listen : tiger-left : 1 0.15")
    pomdp = tmp_path / "t.pomdp"
    pomdp.write_text(text)
    pol = tmp_path / "t.policy"
    pol.write_text(appl_xml([[0.0, 5.0, -20.0], [0.0, -20.0, 5.0], [0.0, 3.0, 3.0]], [2, 1, 0], [0, 0, 0], 3, 1))
    out = tmp_path / "t.npz"
    code, res = _run(["import-policy", str(pol), "--pomdp", str(pomdp), "-o", str(out)], capsys)
    assert code == 0, res.err
    p = AlphaVectorPolicy.load(out)
    np.testing.assert_array_equal(p.alpha, [[5.0, -20.0], [-20.0, 5.0], [3.0, 3.0]])
    np.testing.assert_array_equal(p.action, [2, 1, 0])
    code, res = _run(["import-policy", str(DATA / "tiger.policy"), "--pomdp", str(pomdp), "-o", str(out)], capsys)
    assert code == 2 and "expected vectorLength 3 (the .pomdp file's states)" in res.err


@pytest.mark.parametrize("form", ["momdp", "flat"])
def test_default_policy_round_trip(solved_072, form, tmp_path, capsys):
    """A lifedet policy written as an APPL file (half the vectors sparse) imports to the same
    actions and values at every belief, and the commands read the result unchanged."""
    mission, model, _sol, policy = solved_072
    L = layout(model)
    rows, acts, obs = (momdp_rows if form == "momdp" else flat_rows)(policy, model)
    n_len, n_obs = (L.per_volume, L.n_volumes) if form == "momdp" else (L.n_states, 1)
    path = tmp_path / f"{form}.policy"
    path.write_text(appl_xml(rows, acts, obs, n_len, n_obs, sparse=set(range(0, len(rows), 2))))
    ap = read_policy(path)
    assert ap.sparse == (len(rows) + 1) // 2
    imported, info = import_policy(ap, model, mission_toml=mission.text, solver={"name": "x"})
    assert info["form"] == form
    same_actions(imported, policy, model.n_volumes)
    assert imported.model_fingerprint == policy.model_fingerprint
    out = tmp_path / f"{form}.npz"
    code, res = _run(["import-policy", str(path), "--lambda", "0.72", "--strict", "-o", str(out)], capsys)
    assert code == 0, res.err
    assert "warning" not in res.err  # the vectors belong to this model: nothing to say
    code, res = _run(["simulate", str(out), "--episodes", "200", "--steps", "20", "--json"], capsys)
    assert code == 0, res.err
    code, res = _run(["inspect", str(out), "--volume", "30"], capsys)
    assert code == 0 and "declare-abiotic" in res.out


@pytest.mark.slow
def test_imported_policy_verifies_like_the_original(solved_072, tmp_path, capsys):
    mission, model, _sol, policy = solved_072
    rows, acts, obs = momdp_rows(policy, model)
    path = tmp_path / "p.policy"
    path.write_text(appl_xml(rows, acts, obs, 3, model.n_volumes))
    out = tmp_path / "p.npz"
    assert _run(["import-policy", str(path), "-o", str(out)], capsys)[0] == 0
    policy.save(tmp_path / "orig.npz")
    code_i, res_i = _run(["verify", str(out), "--json"], capsys)
    code_o, res_o = _run(["verify", str(tmp_path / "orig.npz"), "--json"], capsys)
    assert code_i == code_o == 1  # the λ = 0.72 policy violates major properties (README Findings)
    ver_i = {v["id"]: v["status"] for v in json.loads(res_i.out)["verdicts"]}
    ver_o = {v["id"]: v["status"] for v in json.loads(res_o.out)["verdicts"]}
    assert ver_i == ver_o


# ---------------------------------------------------------------------------------------------
# defects: exit 2, naming the vector and the field


def _tiger_model_policy(tmp_path, text, name="p.policy"):
    p = tmp_path / name
    p.write_text(text) if isinstance(text, str) else p.write_bytes(text)
    return p


@pytest.mark.parametrize("text, args, match", [
    ("<Policy><AlphaVector vectorLength='2' numObsValue='1'><Vector action='0' obsValue='0'>1 2",
     ["--mission", "tiger"], r"p.policy:1: not well-formed XML"),
    ("<policyx/>", ["--mission", "tiger"], r"expected an APPL policy \(root element <Policy>\), got <policyx>"),
    (appl_xml([[1.0, 2.0]], [0], [0], 2, 1), [], r"vectorLength=\"2\" numObsValue=\"1\"> fits neither export "
                                                  r"of the model 'orbilander': expected vectorLength 3 and numObsValue 101"),
    (appl_xml([[1.0, 2.0], [0.0, 0.0]], [0, 3], [0, 0], 2, 1), ["--mission", "tiger"],
     r"vector 2: attribute 'action' = 3 outside 0..2"),
    (appl_xml([[1.0, 2.0]], [0], [1], 2, 1), ["--mission", "tiger"], r"vector 1 \(<Vector>\): obsValue 1 outside 0..0"),
    (appl_xml([[1.0, 2.0, 3.0]], [0], [0], 2, 1).replace('vectorLength="3"', 'vectorLength="2"'), ["--mission", "tiger"],
     r"vector 1 \(<Vector>\): 3 values, expected vectorLength = 2"),
    ('<Policy><AlphaVector vectorLength="2" numObsValue="1"><SparseVector action="0" obsValue="0">'
     "<Entry>2 1.0</Entry></SparseVector></AlphaVector></Policy>", ["--mission", "tiger"],
     r"vector 1 \(<SparseVector>\), entry 1: index 2 outside 0..1"),
    ('<Policy><AlphaVector vectorLength="2" numObsValue="1"><Vector obsValue="0">1 2</Vector></AlphaVector></Policy>',
     ["--mission", "tiger"], r"vector 1 \(<Vector>\): missing attribute 'action'"),
    ('<Policy><AlphaVector vectorLength="2" numObsValue="1"><Vector action="x" obsValue="0">1 2</Vector>'
     "</AlphaVector></Policy>", ["--mission", "tiger"], r"attribute 'action' = 'x': expected an integer"),
    ('<Policy><AlphaVector vectorLength="2" numObsValue="1"><Vector action="0" obsValue="0">1 nan</Vector>'
     "</AlphaVector></Policy>", ["--mission", "tiger"], r"vector 1 \(<Vector>\), values: contains NaN"),
    (appl_xml([[1.0, 2.0]], [0], [0], 2, 1).replace('numVectors="1"', 'numVectors="4"'), ["--mission", "tiger"],
     r"numVectors = 4 but 1 vectors are present \(truncated\?\)"),
    ('<!DOCTYPE x [<!ENTITY a "b">]><Policy/>', ["--mission", "tiger"], r"DOCTYPE/ENTITY declaration is refused"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00", ["--mission", "tiger"], r"binary data"),
    (appl_xml([[0.0, 0.0, 0.0]], [6], [0], 3, 101), [], r"no vector for volume level 1 \(obsValue 1\)"),
    # junk is refused where it stands, never dropped (an element, text between vectors, a word,
    # what Python's float() would take but no C number is)
    (appl_xml([[1.0, 2.0]], [0], [0], 2, 1).replace(" </Vector>", " <b>3</b> </Vector>"), ["--mission", "tiger"],
     r"p\.policy:4: vector 1 \(<Vector>\): an element <b> inside <Vector>"),
    (appl_xml([[1.0, 2.0], [2.0, 1.0]], [0, 0], [0, 0], 2, 1).replace("</Vector>\n<Vector", "</Vector>\n7 8\n<Vector", 1),
     ["--mission", "tiger"], r"p\.policy:5: text '7 8' inside <AlphaVector>"),
    ('<Policy><AlphaVector vectorLength="2" numObsValue="1">\n<Vector action="0" obsValue="0">1.5\n'
     "2 junk</Vector></AlphaVector></Policy>", ["--mission", "tiger"],
     r"p\.policy:3: vector 1 \(<Vector>\), values: 'junk' is not a number"),
    ('<Policy><AlphaVector vectorLength="2" numObsValue="1"><Vector action="0" obsValue="0">1_0 2</Vector>'
     "</AlphaVector></Policy>", ["--mission", "tiger"], r"'1_0' is not a number"),
    ('<Policy><AlphaVector vectorLength="2" numObsValue="1"><SparseVector action="0" obsValue="0">'
     "<Entry>0 1.0</Entry>x<Entry>1 2</Entry></SparseVector></AlphaVector></Policy>", ["--mission", "tiger"],
     r"p\.policy:1: vector 1 \(<SparseVector>\): text 'x' inside <SparseVector>"),
    # a declared size is checked before it is allocated: 10⁹ doubles per vector
    ('<Policy><AlphaVector vectorLength="1000000000" numObsValue="1"><SparseVector action="0" obsValue="0">'
     "<Entry>0 1.0</Entry></SparseVector></AlphaVector></Policy>", ["--mission", "tiger"],
     r'p\.policy:1: declares <AlphaVector vectorLength="1,000,000,000"> for up to 1 vectors: reading it would '
     r"take an estimated 14.9 GiB; an APPL .policy file may take at most 2 GiB"),
    (appl_xml([[5.0, 5.0, 0.0]] + [[0.0, 0.0, 0.0]] * 101, [0] + [6] * 101, [0] + list(range(101)), 3, 101), [],
     r"vector 1: attribute 'action' = 0 \('HRMS'\) is infeasible at volume 0"),
])
def test_bad_policies_exit_2(tmp_path, capsys, text, args, match):
    import re

    path = _tiger_model_policy(tmp_path, text)
    code, res = _run(["import-policy", str(path), *args, "-o", str(tmp_path / "p.npz")], capsys)
    assert code == 2, res.err
    assert str(path) in res.err and re.search(match, res.err), res.err
    assert not (tmp_path / "p.npz").exists()


def test_missing_and_foreign_files(tmp_path, capsys):
    code, res = _run(["import-policy", str(tmp_path / "none.policy"), "-o", str(tmp_path / "p.npz")], capsys)
    assert code == 2 and "file not found" in res.err
    with pytest.raises(InputError, match="is a directory"):
        read_policy(tmp_path)


def test_vectors_of_another_lambda_are_flagged(solved_072, tmp_path, capsys):
    """The λ = 0.935 policy's vectors imported onto the λ = 0.72 model claim more than that
    model's fast informed upper bound (by 0.21): a warning, or exit 2 with --strict (nothing
    written); the same vectors onto their own λ import silently (`model_mismatch` is None)."""
    from lifedet.formats.appl_policy import model_mismatch
    from lifedet.policy import rebuild_model

    src = Path(__file__).resolve().parents[3] / "reports" / "policies" / "orbilander-lambda-0.935.npz"
    p935 = AlphaVectorPolicy.load(src)
    _m, model935 = rebuild_model(p935, str(src))
    rows, acts, obs = momdp_rows(p935, model935)
    path = tmp_path / "l0935.policy"
    path.write_text(appl_xml(rows, acts, obs, 3, model935.n_volumes))
    out = tmp_path / "p.npz"
    code, res = _run(["import-policy", str(path), "--strict", "-o", str(out)], capsys)
    assert code == 2 and not out.exists()
    assert (f"{path}: the vectors do not belong to this model" in res.err and "fast informed upper bound" in res.err
            and "λ = 0.72" in res.err and "--strict" in res.err), res.err
    code, res = _run(["import-policy", str(path), "-o", str(out)], capsys)
    assert code == 0 and out.exists()
    assert "warning: " in res.err and "do not belong to this model" in res.err
    assert model_mismatch(p935, model935) is None
    mm = model_mismatch(p935, solved_072[1])
    assert mm is not None and mm["excess"] == pytest.approx(0.208, abs=1e-3) and mm["levels"] == 101


def test_import_never_writes_over_its_input(tmp_path, capsys):
    """-o naming the .policy (here through a symlink ending in .npz) is refused, naming both."""
    src = tmp_path / "t.policy"
    src.write_bytes((DATA / "tiger.policy").read_bytes())
    link = tmp_path / "t.npz"
    link.symlink_to(src)
    code, res = _run(["import-policy", str(src), "--pomdp", str(DATA / "tiger.pomdp"), "-o", str(link)], capsys)
    assert code == 2 and "-o" in res.err and "FILE.policy" in res.err and "same file" in res.err, res.err
    assert src.read_bytes() == (DATA / "tiger.policy").read_bytes()
