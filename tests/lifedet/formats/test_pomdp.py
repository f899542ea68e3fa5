"""The flat model, the Cassandra `.pomdp` writer and reader, and `lifedet solve --pomdp`."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import tomlkit

from lifedet import cli
from lifedet import mission as M
from lifedet.errors import InputError
from lifedet.formats import flat_model, format_numbers, informative_end, layout
from lifedet.formats.pomdp import load_mission, read_pomdp, to_mission_text, write_pomdp
from lifedet.model import ActionKind, build_model
from lifedet.policy import AlphaVectorPolicy, rebuild_model

DATA = Path(__file__).resolve().parents[2] / "data"


def small_variant(mission, model, choices: dict | None = None):
    """The mission with a 14-unit chamber (and other edits), reusing the network likelihoods."""
    doc = tomlkit.parse(mission.text)
    doc["chamber"]["capacity"] = 14
    doc["instruments"][5]["use"] = 7  # the nanopore fits (and informs from 14 under post_volume)
    doc["accumulation"]["rate"] = 0.2
    for key, value in (choices or {}).items():
        doc["choices"][key] = value
    text = tomlkit.dumps(doc)
    m = M.loads(text, source="<small>")
    return m, build_model(m, likelihoods=model.likelihoods)


@pytest.fixture(scope="module")
def small_models(default_mission, default_model):
    """Small BN models: the default rules, the authors' post_volume rule, resetting declarations."""
    return {
        "feasible": small_variant(default_mission, default_model)[1],
        "post_volume": small_variant(default_mission, default_model, {"informative": "post_volume"})[1],
        "reset": small_variant(default_mission, default_model, {"declaration": "reset"})[1],
    }


def _dense(mats):
    return np.stack([m.toarray() for m in mats])


def assert_flat_equal(a, b, tol=1e-12):
    assert len(a.T) == len(b.T) and len(a.O) == len(b.O)
    for ta, tb in zip(a.T, b.T):
        assert abs(ta - tb).max() <= tol
    for oa, ob in zip(a.O, b.O):
        assert oa.shape == ob.shape and abs(oa - ob).max() <= tol
    np.testing.assert_allclose(a.R, b.R, atol=tol, rtol=0)
    np.testing.assert_allclose(a.start, b.start, atol=tol, rtol=0)


# ---------------------------------------------------------------------------------------------
# the flat model against the model's own arrays (an independent construction)


@pytest.mark.parametrize("which", ["feasible", "post_volume", "reset"])
def test_flat_model_is_the_model(small_models, which):
    model = small_models[which]
    fm = flat_model(model)
    L = layout(model)
    X, ny, m = L.n_volumes, L.n_hidden, L.per_volume
    assert L.terminal == (model.declaration == "terminal")
    prior = model.prior
    kernel = model.acc_kernel.dense()
    for a in range(model.n_actions):
        T = fm.T[a].toarray().reshape(X, m, X, m)
        O = fm.O[a].toarray().reshape(X, m, X, L.n_outcomes)
        np.testing.assert_allclose(T.sum(axis=(2, 3)), 1.0, atol=1e-12)
        np.testing.assert_allclose(O.sum(axis=(2, 3)), 1.0, atol=1e-12)
        for x in range(X):
            for y in range(ny):
                row = T[x, y]
                np.testing.assert_array_equal(fm.R.reshape(-1, X, m)[a, x, y], model.reward[a, x, y])
                kind = model.kind[a]
                exp = np.zeros((X, m))
                if kind == ActionKind.INSTRUMENT:
                    exp[model.next_volume[a, x], y] = 1.0
                elif kind == ActionKind.ACCUMULATE:
                    exp[:, :ny] = kernel[x][:, None] * prior[None, :]
                elif model.declaration == "terminal":
                    exp[x, ny] = 1.0
                else:
                    exp[x, :ny] = prior
                np.testing.assert_allclose(row, exp, atol=1e-12, rtol=0)
                if kind == ActionKind.INSTRUMENT:
                    xe = model.next_volume[a, x]
                    orow = O[xe, y]
                    if model.informative[a, x]:
                        K = model.obs[a].shape[0]
                        np.testing.assert_allclose(orow[xe, :K], model.obs[a][:, y], atol=1e-13, rtol=0)
                        assert orow.sum() == pytest.approx(orow[xe, :K].sum())
                    elif model.feasible[a, x]:  # feasible but uninformative: the single outcome
                        assert orow[xe, 0] == 1.0
                    # an infeasible use (x < use, penalised, never in a policy) shares its end
                    # volume 0 with the use at x = use: the documented departure
                    else:
                        assert xe == 0
            if L.terminal:  # absorbing as APPL detects it
                assert T[x, ny, x, ny] == 1.0
                assert fm.R.reshape(-1, X, m)[a, x, ny] == 0.0
                assert O[x, ny, x, 0] == 1.0
    # the documented departure only ever concerns infeasible uses
    inf_end = informative_end(model)
    for a in model.instruments:
        for x in range(X):
            if model.feasible[a, x]:
                assert inf_end[a, model.next_volume[a, x]] == model.informative[a, x]


def test_number_format_round_trips():
    v = np.array([0.5, 1.0, 0.1 + 0.2, 1e-7, 1.2345678901234567e-13, -10000.0, 0.0, -0.0, 1 / 3, 123456.789])
    s = format_numbers(v)
    assert all("e" not in t and not t.startswith(".") and not t.startswith("-.") and "." in t for t in s)
    np.testing.assert_array_equal(np.array([float(t) for t in s]), v + 0.0)
    assert list(format_numbers(np.array([0.5, 1.0, -0.0]))) == ["0.5", "1.0", "0.0"]


# ---------------------------------------------------------------------------------------------
# writer -> reader round trips


@pytest.mark.parametrize("which", ["feasible", "post_volume", "reset"])
def test_pomdp_round_trip_small(small_models, which, tmp_path):
    model = small_models[which]
    path = tmp_path / "m.pomdp"
    st = write_pomdp(model, path)
    pf = read_pomdp(path)
    fm = flat_model(model)
    assert (pf.n_states, pf.n_actions, pf.n_observations) == (st.n_states, model.n_actions, st.n_observations)
    assert pf.discount == model.discount and pf.states == fm.state_names and pf.actions == fm.action_names
    assert_flat_equal(fm, pf)
    numbers = [t for t in path.read_text().split() if _isnum(t)]
    assert numbers and all(not t.startswith((".", "-.")) and "e" not in t.lower() for t in numbers)


def _isnum(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def test_pomdp_uniform_initial(small_models, tmp_path):
    model = small_models["feasible"]
    write_pomdp(model, tmp_path / "u.pomdp", initial="uniform")
    pf = read_pomdp(tmp_path / "u.pomdp")
    start = pf.start.reshape(model.n_volumes, -1)
    np.testing.assert_allclose(start[:, :2], np.tile(model.prior / model.n_volumes, (model.n_volumes, 1)), atol=1e-15)
    assert np.all(start[:, 2] == 0)


def test_tiger_export_round_trip(tiger_model, tmp_path):
    write_pomdp(tiger_model, tmp_path / "t.pomdp")
    pf = read_pomdp(tmp_path / "t.pomdp")
    assert_flat_equal(flat_model(tiger_model), pf)
    m = M.loads(to_mission_text(pf))
    assert build_model(m).fingerprint == tiger_model.fingerprint


@pytest.mark.slow
def test_default_mission_exports_and_reads_back(default_model, tmp_path):
    """The ~35 MB flat file of the default mission: the reader accepts it with the right sizes
    and the same arrays (write ~1 s, read ~5 s here)."""
    path = tmp_path / "default.pomdp"
    st = write_pomdp(default_model, path)
    assert (st.n_states, st.n_observations) == (303, 101 * 5750)
    pf = read_pomdp(path)
    assert (pf.n_states, pf.n_actions, pf.n_observations) == (303, 9, 580_750)
    assert_flat_equal(flat_model(default_model), pf)
    with pytest.raises(InputError, match="non-absorbing states"):  # 202 hidden, not a tabular fit
        to_mission_text(pf)


# ---------------------------------------------------------------------------------------------
# the reader on hand-written files


def test_tiger_fixture(tiger_model):
    pf = read_pomdp(DATA / "tiger.pomdp")
    assert pf.states == ("tiger-left", "tiger-right") and pf.actions == ("listen", "open-left", "open-right")
    np.testing.assert_array_equal(pf.start, [0.5, 0.5])
    np.testing.assert_array_equal(_dense(pf.T), [np.eye(2), np.full((2, 2), 0.5), np.full((2, 2), 0.5)])
    np.testing.assert_array_equal(_dense(pf.O)[0], [[0.85, 0.15], [0.15, 0.85]])
    np.testing.assert_array_equal(pf.R, [[-1, -1], [-100, 10], [10, -100]])
    mission, _ = load_mission(DATA / "tiger.pomdp")
    assert build_model(mission).fingerprint == tiger_model.fingerprint  # the shipped Tiger mission


def test_terminal_fixture():
    """Costs, `start include:`, rows, overrides; the absorbing state makes declarations terminal."""
    pf = read_pomdp(DATA / "tiger-terminal.pomdp")
    np.testing.assert_array_equal(pf.start, [0.5, 0.5, 0.0])
    np.testing.assert_array_equal(pf.R, [[-1, -1, 0], [-100, 10, 0], [10, -100, 0]])
    np.testing.assert_array_equal(_dense(pf.O)[0], [[0.85, 0.15], [0.15, 0.85], [1, 0]])
    mission, _ = load_mission(DATA / "tiger-terminal.pomdp")
    model = build_model(mission)
    assert model.declaration == "terminal" and model.action_names == ("listen", "open-left", "open-right")
    assert mission.declarations[0].declares == 1  # open-left bets on tiger-right


def _write(tmp_path, text, name="f.pomdp") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


HEAD = "discount: 0.9\nvalues: reward\nstates: 3\nactions: a b\nobservations: x y\n"


def test_reader_forms_and_overrides(tmp_path):
    text = HEAD + """
start: 0.2 0.3 0.5
T: a identity
T: b : * : 2 1.0        # every state to 2 (the rest of each row is 0)
T: b : 2
0.4 0.2 0.4
T : b : 2 : 2 0.3       # overrides the row's last entry (spaces before ':' are allowed)
T: b : 2 : 1 0.0
T: b : 2 : 1 0.3
O: * uniform
O: b : 1 : x 1.0
O: b : 1 : y 0.0
R: * : * : * : * 1.0
R: b : 0 : * : * 2.0
R: a : 1 : 1 : * 5.0     # reward depends on the end state; a keeps the state
R: b : 2 : 1 : x 7.0     # ... and on the observation
"""
    pf = read_pomdp(_write(tmp_path, text))
    np.testing.assert_array_equal(pf.start, [0.2, 0.3, 0.5])
    np.testing.assert_array_equal(pf.T[0].toarray(), np.eye(3))
    np.testing.assert_allclose(pf.T[1].toarray(), [[0, 0, 1], [0, 0, 1], [0.4, 0.3, 0.3]], atol=1e-15)
    np.testing.assert_array_equal(pf.O[1].toarray(), [[0.5, 0.5], [1, 0], [0.5, 0.5]])
    # R(b, 2) = Σ T O r = 0.7·1 + 0.3·(O(x|1) = 1)·7 = 2.8
    np.testing.assert_allclose(pf.R, [[1, 5, 1], [2, 1, 2.8]], atol=1e-14)


def test_reader_matrix_and_start_forms(tmp_path):
    text = ("discount: 0.5\nvalues: cost\nstates: s0 s1\nactions: 1\nobservations: 1\n"
            "start: s1\nT: 0\n0.1 0.9\n0.9 0.1\nO: 0 identity_is_not_here\n")
    with pytest.raises(InputError, match=r"f.pomdp:10: expected number 1 of 2 for the observation matrix"):
        read_pomdp(_write(tmp_path, text))
    text = ("discount: 0.5\nvalues: cost\nstates: s0 s1\nactions: 1\nobservations: 1\n"
            "start exclude: s0\nT: 0\n0.1 0.9\n0.9 0.1\nO: 0\n1.0\n1.0\nR: 0 : s0\n4.0\n4.0\n")
    pf = read_pomdp(_write(tmp_path, text))
    np.testing.assert_array_equal(pf.start, [0, 1])
    np.testing.assert_allclose(pf.R, [[-4, 0]])  # a cost


@pytest.mark.parametrize("body, match", [
    ("T: a : 0 : 0 1.0\n", r"f.pomdp:\d+: .*before the declaration"),
    (HEAD + "T: c identity\n", r"f.pomdp:6: T: action: unknown action 'c'"),
    (HEAD + "T: a : 3 : 0 1.0\n", r"f.pomdp:6: .*index 3 out of range"),
    (HEAD + "T: a : 0 : 0 0.x\n", r"f.pomdp:6: expected a .*probability.*0.x"),
    (HEAD + "T: a identity\nT: b identity\nO: * uniform\nQ: 1\n", r"f.pomdp:9: expected a statement"),
    (HEAD + "T: a identity\nT: b\n1.0 0.0 0.0\n0.0 1.0\n", r"f.pomdp:9: expected 9 numbers .*the file ends"),
    (HEAD + "T: a identity\nT: b identity\nO: * uniform\nT: a : 0 : 1 0.5\n",
     r"f.pomdp: T: action 'a', start state '0': transition probabilities sum to 1.5"),
    (HEAD + "T: a identity\nO: * uniform\n", r"f.pomdp: T: action 'b', start state '0': .*none given"),
    ("discount: 0.9\nstates: 2\nactions: 1\n", r"f.pomdp: missing observations"),
    ("discount: 2\n", r"f.pomdp:1: discount must lie in \[0, 1\]"),
    ("states: a a\n", r"f.pomdp:1: states: the name 'a' appears twice"),
])
def test_reader_errors(tmp_path, body, match):
    with pytest.raises(InputError, match=match):
        read_pomdp(_write(tmp_path, body))


# ---------------------------------------------------------------------------------------------
# through the command line: exit 2 with a message, never a traceback


def _run(argv, capsys):
    code = cli.main(argv)
    out = capsys.readouterr()
    assert "Traceback" not in out.err and "internal error" not in out.err
    return code, out


def test_truncated_and_binary_files_exit_2(tmp_path, capsys, small_models):
    write_pomdp(small_models["feasible"], tmp_path / "full.pomdp")
    data = (tmp_path / "full.pomdp").read_bytes()
    cut = tmp_path / "cut.pomdp"
    cut.write_bytes(data[: data.index(b"\nT:") + 4])  # ends inside a T line
    binary = tmp_path / "bin.pomdp"
    binary.write_bytes(bytes(range(256)) * 4)
    latin = tmp_path / "latin.pomdp"
    latin.write_bytes(b"discount: 0.9\n# caf\xe9\n")
    for path, match in ((cut, "expected"), (binary, "NUL byte"), (latin, "not UTF-8"),
                        (tmp_path / "missing.pomdp", "file not found")):
        code, out = _run(["solve", "--pomdp", str(path), "-o", str(tmp_path / "p.npz"), "--quiet"], capsys)
        assert code == 2, out.err
        assert str(path) in out.err and match in out.err


def test_solve_pomdp_tiger(tmp_path, capsys):
    out_npz = tmp_path / "tiger.npz"
    code, out = _run(["solve", "--pomdp", str(DATA / "tiger.pomdp"), "-o", str(out_npz), "--json",
                      "--quiet"], capsys)
    assert code == 0
    summary = json.loads(out.out)
    lo, up = summary["start"]["lower"], summary["start"]["upper"]
    assert 19.36 <= lo <= up <= 19.38  # APPL: 19.3711 / 19.3721; the Tiger mission: [19.3713681, 19.3713690]
    policy = AlphaVectorPolicy.load(out_npz)
    mission, model = rebuild_model(policy)  # the embedded tabular mission rebuilds the same model
    assert mission.kind == "tabular" and model.fingerprint == policy.model_fingerprint
    assert "sha256" in policy.mission_toml
    code, out = _run(["inspect", str(out_npz)], capsys)
    assert code == 0 and "listen" in out.out


def test_solve_pomdp_rejects_unfit_files_and_flags(tmp_path, capsys):
    three = _write(tmp_path, HEAD + "T: * identity\nO: * uniform\nR: * : * : * : * -1.0\n")
    code, out = _run(["solve", "--pomdp", str(three), "-o", str(tmp_path / "p.npz")], capsys)
    assert code == 2 and "3 non-absorbing states" in out.err and "exactly two hidden classes" in out.err
    mixed = _write(tmp_path, "discount: 0.9\nstates: 2\nactions: 1\nobservations: 1\n"
                             "T: 0\n0.5 0.5\n0.0 1.0\nO: 0 uniform\nR: * : * : * : * -1.0\n", "mixed.pomdp")
    code, out = _run(["solve", "--pomdp", str(mixed), "-o", str(tmp_path / "p.npz")], capsys)
    assert code == 2 and "action '0' neither keeps" in out.err
    code, out = _run(["solve", "--pomdp", str(DATA / "tiger.pomdp"), "--lambda", "0.5", "-o",
                      str(tmp_path / "p.npz")], capsys)
    assert code == 2 and "--pomdp: cannot be combined" in out.err


def test_export_command(tmp_path, capsys, small_models):
    code, out = _run(["export", "--mission", "tiger", "-o", str(tmp_path / "t.pomdp")], capsys)
    assert code == 0 and "flat: 2 states" in out.out
    code, out = _run(["export", "--mission", "tiger", "-o", str(tmp_path / "t.txt")], capsys)
    assert code == 2 and "--format" in out.err
    code, out = _run(["export", "--mission", "tiger", "--lambda", "0.5", "-o", str(tmp_path / "t.pomdp")], capsys)
    assert code == 2 and "reward.lambda" in out.err


@pytest.mark.parametrize("reader", ["pomdp", "pomdpx", "appl_policy"])
def test_interop_readers_refuse_what_is_not_a_regular_file(reader, tmp_path):
    """The shared input guard (`lifedet.fileio.read_input_bytes`): /dev/zero and a folder are
    refused at once, naming the file, instead of a read that never ends."""
    from lifedet.formats import appl_policy, pomdpx
    from lifedet.formats import pomdp as P

    read = {"pomdp": P.read_pomdp, "pomdpx": pomdpx.read_pomdpx, "appl_policy": appl_policy.read_policy}[reader]
    with pytest.raises(InputError, match="/dev/zero: is a character device"):
        read("/dev/zero")
    with pytest.raises(InputError, match="is a directory"):
        read(tmp_path)


PREAMBLE = "discount: 0.95\nvalues: reward\nstates: {S}\nactions: {A}\nobservations: 2\n"


@pytest.mark.parametrize("body, claim", [
    (PREAMBLE.format(S=100_000_000, A=3), "states: 100,000,000"),
    (PREAMBLE.format(S=4000, A=3) + "T: * uniform\nO: * uniform\n", "'T: * uniform', 48,000,000 T entries"),
    (PREAMBLE.format(S=100_000, A=3) + "T: 0\n1.0 0.0 0.0\n", "'T: 0' with a 100,000 × 100,000 matrix"),
    (PREAMBLE.format(S=2, A=3).replace("observations: 2", "observations: 50000000"), "observations: 50,000,000"),
    (PREAMBLE.format(S=1_000_000, A=10) + "R: * : * : 0 : * 1\n",
     "'R: * : * …', by end state or observation, for 10,000,000 (action, start state) pairs"),
])
def test_declared_sizes_are_checked_before_allocating(tmp_path, body, claim):
    """A few bytes that declare gigabytes (10⁸ states; `T: * uniform` on 4,000 states, 48 M
    entries, which the old 60 M entry guard let through to fill the memory; a 10¹⁰-entry
    matrix; rewards by end state for 10⁷ (action, state) pairs) are refused at once, naming the file, the line, the claim and the limit, before
    the names, entries or matrix are allocated."""
    import time

    p = tmp_path / "big.pomdp"
    p.write_text(body)
    t = time.perf_counter()
    with pytest.raises(InputError) as ei:
        read_pomdp(p)
    msg = str(ei.value)
    assert time.perf_counter() - t < 5, "refused only after allocating"
    assert msg.startswith(f"{p}:") and f"declares {claim}" in msg and "GiB" in msg, msg
    assert "at most 2 GiB" in msg and "MAX_PARSE_BYTES" in msg, msg


def test_the_memory_estimate_covers_what_the_reader_allocates(tmp_path):
    """The estimate (`BYTES_PER_*`) is not below what reading takes: traced allocations of a
    `T: * uniform` file with 3 M entries (69 bytes an entry; the estimate says 80) stay within it."""
    import tracemalloc

    from lifedet.formats import pomdp as P

    p = tmp_path / "u.pomdp"
    p.write_text(PREAMBLE.format(S=1000, A=3) + "T: * uniform\nO: * uniform\n")
    S, A, Ob = 1000, 3, 2
    n = A * S * S + A * S * Ob
    text = p.read_text()
    est = (P.BYTES_PER_TEXT_BYTE * len(text) + 64 * text.count("\n") + P.BYTES_PER_NAME * (A + S + Ob)
           + P.BYTES_PER_ACTION_STATE * A * S + P.BYTES_PER_ENTRY * n)
    tracemalloc.start()
    try:
        pf = read_pomdp(p)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert pf.T[0].nnz == S * S
    assert peak <= est, (peak, est)
