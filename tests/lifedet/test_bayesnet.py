"""The Bayesian network: CPDs against the independently derived reference tables, instrument
likelihoods against the reference and against a brute-force numpy enumeration of the joint,
discretisation against hand computations, support sizes and the informativeness rules."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from lifedet import mission as M
from lifedet.bayesnet import build_network, instrument_likelihoods, outcome_cards
from lifedet.distributions import Dist, Domain, discretise

TOL = 1e-6
SIMPLE = ("o1", "o2", "o3", "o4", "o5", "o6", "o7", "o10")  # one parent, stored [parent][child]
INSTRUMENT_KEYS = {  # instrument -> key of the reference table (index order = observes order)
    "HRMS": "HRMS[o5][o7][o8][o10]",
    "SMS": "SMS_and_uCE-LIF[o5][o6]",
    "uCE-LIF": "SMS_and_uCE-LIF[o5][o6]",
    "ESA": "ESA[o7][o8]",
    "Microscope": "Microscope[o2][o3]",
    "Nanopore": "Nanopore[o1]",
}


@pytest.fixture(scope="module")
def ref_a(reference_tables):
    return reference_tables["version_A"]


def ref_likelihood(ref_a, inst_name: str) -> np.ndarray:
    t = ref_a["instrument_likelihoods_P(outcome|sL)"][INSTRUMENT_KEYS[inst_name]]
    return np.stack([np.asarray(t["abiotic"], float).ravel(order="C"),
                     np.asarray(t["biotic"], float).ravel(order="C")], axis=1)


def close(got, want, tol=TOL):
    got, want = np.asarray(got, float), np.asarray(want, float)
    assert got.shape == want.shape, (got.shape, want.shape)
    np.testing.assert_allclose(got, want, rtol=0, atol=tol)


# ---------------------------------------------------------------------------------------------
# CPDs


def test_authors_cpds_match_reference(authors_mission, ref_a):
    n = authors_mission.nodes
    close(n["sL"].cpd, ref_a["sL"])
    close(authors_mission.prior, ref_a["sL"])
    for name in SIMPLE:
        close(n[name].cpd, ref_a[name])
    close(n["o8"].cpd, ref_a["o8_as_coded[o4][o5][o8]"])
    close(n["o9"].cpd, ref_a["o9_as_coded[o1][o5][o9]"])
    assert n["o8"].parents == ("o4", "o5") and n["o9"].parents == ("o1", "o5")


def test_default_cpds_match_reference(default_mission, ref_a):
    n = default_mission.nodes
    close(n["sL"].cpd, ref_a["sL"])
    for name in SIMPLE:
        close(n[name].cpd, ref_a[name])
    close(n["o8"].cpd, ref_a["o8_intended[o4][o5][o8]"])
    # o9 is an unobserved leaf: check it from its components in the intended order
    f = np.asarray(ref_a["o9_o1_components"], float)  # (2, 14) by o1
    g = np.asarray(ref_a["o9_o5_components"], float)  # (23, 14) by o5
    want = f[:, None, :] * g[None, :, :]
    want /= want.sum(axis=-1, keepdims=True)
    close(n["o9"].cpd, want)


def test_o8_intended_is_the_component_product(default_mission, ref_a):
    """The reference's own o8 components, multiplied in the intended order, give the default
    CPD (a second, component-level route to the same table)."""
    f = np.asarray(ref_a["o8_o4_components"], float)
    g = np.asarray(ref_a["o8_o5_components"], float)
    want = f[:, None, :] * g[None, :, :]
    close(default_mission.nodes["o8"].cpd, want / want.sum(-1, keepdims=True))


def test_authors_o8_is_scrambled(authors_mission, ref_a):
    """As coded, entry (a, b) was built from components (k // 23, k % 23), k = a + 2b."""
    f = np.asarray(ref_a["o8_o4_components"], float)
    g = np.asarray(ref_a["o8_o5_components"], float)
    cpd = authors_mission.nodes["o8"].cpd
    for a in range(2):
        for b in range(23):
            k = a + 2 * b
            w = f[k // 23] * g[k % 23]
            close(cpd[a, b], w / w.sum())
    # and the scramble really differs from the intended table
    assert np.abs(cpd - np.asarray(ref_a["o8_intended[o4][o5][o8]"])).max() > 0.1


@pytest.mark.parametrize("which", ["default", "authors"])
def test_every_cpd_row_sums_to_one(which, default_mission, authors_mission):
    m = default_mission if which == "default" else authors_mission
    for n in m.nodes.values():
        assert n.cpd.shape == tuple(m.nodes[p].card for p in n.parents) + (n.card,)
        assert np.all(n.cpd >= 0), n.name
        np.testing.assert_allclose(n.cpd.sum(axis=-1), 1.0, rtol=0, atol=1e-12, err_msg=n.name)


def test_pgmpy_network_carries_the_mission(default_mission):
    net = build_network(default_mission)
    edges = {(p, n.name) for n in default_mission.nodes.values() for p in n.parents}
    assert set(net.edges()) == edges
    assert set(net.nodes()) == set(default_mission.nodes)
    for n in default_mission.nodes.values():
        cpd = net.get_cpds(n.name)
        assert list(cpd.variables) == [n.name, *n.parents]
        # pgmpy's values are (child, *parents); ours (*parents, child)
        np.testing.assert_array_equal(np.moveaxis(cpd.values, 0, -1), n.cpd)


# ---------------------------------------------------------------------------------------------
# instrument likelihoods


def test_authors_instrument_tables_match_reference(authors_mission, authors_model, ref_a):
    for a, inst in enumerate(authors_mission.instruments):
        got = authors_model.obs[a]
        want = ref_likelihood(ref_a, inst.name)
        close(got, want)
        # the zero pattern (certainty outcomes) is exact, not merely small
        np.testing.assert_array_equal(got > 0, want > 0, err_msg=inst.name)


def test_outcome_counts(default_mission, default_model, authors_model):
    for model in (default_model, authors_model):
        assert [model.obs[a].shape for a in model.instruments] == [
            (5750, 2), (230, 2), (230, 2), (25, 2), (4, 2), (2, 2)]
    assert [outcome_cards(default_mission, i) for i in range(6)] == [
        (23, 5, 5, 10), (23, 10), (23, 10), (5, 5), (2, 2), (2,)]


def _full_joint(mission) -> tuple[np.ndarray, list[str]]:
    """P(all 11 nodes) as one dense array (axis order = mission node order), by einsum over the
    CPD arrays only: no pgmpy, no lifedet.bayesnet."""
    names = list(mission.nodes)
    operands = []
    for n in names:
        node = mission.nodes[n]
        operands += [node.cpd, [names.index(p) for p in node.parents] + [names.index(n)]]
    return np.einsum(*operands, list(range(len(names))), optimize=True), names


def _brute_force_tables(mission) -> list[np.ndarray]:
    joint, names = _full_joint(mission)
    assert joint.ndim == 11 and abs(joint.sum() - 1.0) < 1e-12
    hidden = names.index(mission.hidden_node)
    prior = joint.sum(axis=tuple(i for i in range(joint.ndim) if i != hidden))
    np.testing.assert_allclose(prior, mission.prior, rtol=0, atol=1e-14)
    out = []
    for inst in mission.instruments:
        keep = [names.index(o) for o in inst.observes] + [hidden]
        drop = tuple(i for i in range(joint.ndim) if i not in keep)
        marg = joint.sum(axis=drop)  # axes in ascending original order
        order = sorted(keep)
        marg = np.transpose(marg, [order.index(k) for k in keep])
        out.append(marg.reshape(-1, len(prior)) / prior)
    del joint
    return out


@pytest.mark.parametrize("which", ["default", "authors"])
def test_instrument_tables_equal_brute_force_enumeration(which, default_mission, default_model,
                                                         authors_mission, authors_model):
    mission, model = ((default_mission, default_model) if which == "default"
                      else (authors_mission, authors_model))
    ref = _brute_force_tables(mission)
    for a, want in enumerate(ref):
        got = model.obs[a]
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-15,
                                   err_msg=mission.instruments[a].name)
        np.testing.assert_allclose(got.sum(axis=0), 1.0, rtol=0, atol=1e-12)


def test_hrms_factorises_as_documented(default_mission, default_model):
    """§5: P(o5,o7,o8,o10|y) = P(o5|y)·[Σ_o2 P(o2|y)P(o7|o2)]·[Σ_o4 P(o4|y)P(o8|o4,o5)]·P(o10|o5)."""
    n = {k: v.cpd for k, v in default_mission.nodes.items()}
    p5 = n["o5"]                                   # (y, o5)
    p7 = n["o2"] @ n["o7"]                         # (y, o7)
    p8 = np.einsum("ya,abk->ybk", n["o4"], n["o8"])  # (y, o5, o8)
    p10 = n["o10"]                                 # (o5, o10)
    want = np.einsum("yb,yc,ybd,be->bcdey", p5, p7, p8, p10).reshape(-1, 2)
    np.testing.assert_allclose(default_model.obs[0], want, rtol=1e-9, atol=1e-15)


def test_likelihoods_are_reused_not_recomputed(default_mission, default_model):
    """instrument_likelihoods is deterministic: a second call gives identical arrays."""
    again = instrument_likelihoods(default_mission)
    for x, y in zip(again, default_model.likelihoods):
        np.testing.assert_array_equal(x, y)


# ---------------------------------------------------------------------------------------------
# support sizes and informativeness


def _support(lik):
    nz = lik > 0
    return int(nz[:, 0].sum()), int(nz[:, 1].sum()), int(nz.any(axis=1).sum())


def test_authors_support_sizes(authors_model):
    """docs/model.md §5: HRMS 3120 per class (union 3280), SMS 176/220 (228), ESA 25/20,
    microscope 4, nanopore 2."""
    sizes = [_support(authors_model.obs[a]) for a in authors_model.instruments]
    assert sizes == [(3120, 3120, 3280), (176, 220, 228), (176, 220, 228), (25, 20, 25),
                     (4, 4, 4), (2, 2, 2)]


def test_default_sms_esa_support(default_model):
    """o5 and o6 are as in the authors' model, so SMS support is unchanged. With the intended
    o8, bin 1 needs o5 count 0, which is impossible if biotic: biotic ESA support is 5 × 4."""
    assert _support(default_model.obs[1]) == (176, 220, 228)
    assert _support(default_model.obs[3]) == (25, 20, 25)


def test_authors_nanopore_never_informative(authors_model):
    x = np.arange(authors_model.n_volumes)
    assert not authors_model.informative[5].any()  # needs x >= 178 > V = 100
    for a in authors_model.instruments:
        u = authors_model.use[a]
        np.testing.assert_array_equal(authors_model.informative[a], x - u >= u)
    assert authors_model.feasible[5].sum() == 12  # it can still run (and cost volume) at 89..100


def test_default_informative_whenever_feasible(default_model):
    x = np.arange(default_model.n_volumes)
    for a, u in zip(default_model.instruments, [1, 6, 1, 3, 1, 89]):
        np.testing.assert_array_equal(default_model.informative[a], x >= u)
    assert default_model.informative[5].sum() == 12
    assert not default_model.informative[6:].any()  # accumulate and declarations never inform


# ---------------------------------------------------------------------------------------------
# discretisation against hand computations


def _beta(a, b):
    return Dist("beta", (float(a), float(b)), "test")


def _gauss(mu, sd):
    return Dist("gaussian", (float(mu), float(sd)), "test")


UNIT = Domain(0.0, 1.0, 0)  # beta ignores the domain (it always lives on [0, 1])


def test_point_beta_1_10_on_23_points():
    x = np.arange(23) / 22
    w = 10 * (1 - x) ** 9  # Beta(1, 10) density; finite (= 10) at 0
    got = discretise(_beta(1, 10), Domain(0, 22, 23), 23, "point")
    close(got, w / w.sum(), 1e-15)
    assert got[0] == pytest.approx(0.365761, abs=1e-6) and got[22] == 0.0  # §4.4 table
    assert got[21] == pytest.approx(3.02966e-13, rel=1e-5)


def test_point_beta_3_1_and_3_3():
    x = np.arange(23) / 22
    w = 3 * x ** 2
    close(discretise(_beta(3, 1), UNIT, 23, "point"), w / w.sum(), 1e-15)
    x = np.arange(10) / 9
    w = 30 * x ** 2 * (1 - x) ** 2
    got = discretise(_beta(3, 3), UNIT, 10, "point")
    close(got, w / w.sum(), 1e-15)
    close(got[:5], [0, 0.0325203, 0.0995935, 0.164634, 0.203252])


def test_point_beta_1_1_uniform_and_2_1_linear():
    close(discretise(_beta(1, 1), UNIT, 5, "point"), [0.2] * 5, 1e-15)
    close(discretise(_beta(2, 1), UNIT, 5, "point"), [0, 0.1, 0.2, 0.3, 0.4], 1e-15)
    # Beta(1.2, 1): density 1.2 x^0.2 is 0 at x = 0
    x = np.linspace(0, 1, 5)
    w = 1.2 * x ** 0.2
    close(discretise(_beta(1.2, 1), UNIT, 5, "point"), w / w.sum(), 1e-15)


@pytest.mark.parametrize("a,b", [(0.25, 0.25), (0.5, 3), (3, 0.9)])
def test_point_beta_below_1_is_rejected(a, b):
    with pytest.raises(ValueError, match="infinite density"):
        discretise(_beta(a, b), UNIT, 10, "point")


def test_bin_beta_closed_forms():
    e = np.linspace(0, 1, 24)
    cdf = 1 - (1 - e) ** 10  # Beta(1, 10)
    close(discretise(_beta(1, 10), UNIT, 23, "bin"), np.diff(cdf), 1e-14)
    cdf = e ** 3  # Beta(3, 1)
    close(discretise(_beta(3, 1), UNIT, 23, "bin"), np.diff(cdf), 1e-14)
    e = np.linspace(0, 1, 11)
    cdf = 2 / np.pi * np.arcsin(np.sqrt(e))  # Beta(1/2, 1/2), infinite density at both ends
    close(discretise(_beta(0.5, 0.5), UNIT, 10, "bin"), np.diff(cdf), 1e-14)


@pytest.mark.parametrize("a,b,n", [(3, 3, 10), (1.2, 1, 5), (2, 13, 5), (0.25, 0.25, 10)])
def test_bin_beta_against_scipy_cdf(a, b, n):
    w = np.diff(stats.beta.cdf(np.linspace(0, 1, n + 1), a, b))
    close(discretise(_beta(a, b), UNIT, n, "bin"), w / w.sum(), 1e-13)


def test_point_and_bin_differ():
    p = discretise(_beta(3, 3), UNIT, 10, "point")
    b = discretise(_beta(3, 3), UNIT, 10, "bin")
    assert p[0] == 0.0 and b[0] > 0.008  # the bin [0, 0.1) has mass; the point 0 has none
    close(b[0], 0.00856, 1e-5)  # §9.4: equal-width binned Beta(3,3)


def test_point_gaussian_at_bin_centres():
    c = np.arange(14) + 0.5  # pH: lo 0, hi 14, 14 bins
    w = np.exp(-0.5 * ((c - 9.0) / 7.0) ** 2)
    got = discretise(_gauss(9, 7), Domain(0, 14, 14), 14, "point")
    close(got, w / w.sum(), 1e-15)
    close(got, [0.04109, 0.0483772, 0.0558063, 0.0630757, 0.0698518, 0.0757932, 0.0805786,
                0.0839356, 0.0856662, 0.0856662, 0.0839356, 0.0805786, 0.0757932, 0.0698518])


def test_bin_gaussian_integrates_over_the_domain():
    e = np.linspace(-0.5, 0.0, 11)
    cdf = np.array([0.5 * (1 + math.erf((v + 0.2) / (0.1 * math.sqrt(2)))) for v in e])
    w = np.diff(cdf)
    close(discretise(_gauss(-0.2, 0.1), Domain(-0.5, 0.0, 10), 10, "bin"), w / w.sum(), 1e-14)


def test_probs_and_weights():
    close(discretise(Dist("probs", (0.25, 0.75), "t"), None, 2, "point"), [0.25, 0.75], 0)
    w = [4.5, 2.6, 1.7, 1.2, 0.9, 0.9, 1.2, 1.7, 2.6, 4.5]
    got = discretise(Dist("weights", tuple(w), "t"), None, 10, "bin")
    close(got, np.array(w) / 21.8, 1e-15)
    close(got[:3], [0.206422, 0.119266, 0.0779817])


def test_bin_mission_uses_bin_integration(default_mission):
    text = default_mission.text.replace('discretisation = "point"', 'discretisation = "bin"', 1)
    m = M.loads(text)
    e = np.linspace(0, 1, 24)
    close(m.nodes["o5"].cpd[0], np.diff(1 - (1 - e) ** 10), 1e-14)
    close(m.nodes["o5"].cpd[1], np.diff(e ** 3), 1e-14)
    # explicit probabilities are untouched by the discretisation choice
    np.testing.assert_array_equal(m.nodes["o1"].cpd, default_mission.nodes["o1"].cpd)


def test_likelihoods_do_not_depend_on_the_hash_seed(tmp_path):
    """pgmpy iterates over sets of node names; with string names the last bit of a likelihood
    depended on PYTHONHASHSEED (two fresh processes could build different models). Numbered
    queries give the same bits in every process."""
    import os
    import subprocess
    import sys

    code = ("import hashlib, numpy as np\n"
            "from lifedet import mission as M\n"
            "from lifedet.bayesnet import instrument_likelihoods\n"
            "out = instrument_likelihoods(M.load())\n"
            "print(hashlib.sha256(b''.join(np.ascontiguousarray(o).tobytes() for o in out)).hexdigest())\n")
    digests = set()
    for seed in ("0", "1"):  # 0 gave other bits than 1..3 with string node names
        env = {**os.environ, "PYTHONHASHSEED": seed, "LIFEDET_NO_CACHE": "1"}
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        digests.add(r.stdout.strip().splitlines()[-1])
    assert len(digests) == 1, digests


# sha256 of the default mission's likelihood tables (C order, float64): the same bits on every
# CPU. pgmpy's BLAS contractions gave other last bits under OpenBLAS's AVX-512 kernel than
# under its AVX2 one (14 of 12,482 entries), which moved executor tables and breakpoints.
DEFAULT_LIKELIHOODS_SHA256 = "4402d7d228e42226157927f05ad213f38bff6bd809e34de63de3660ca4f88e12"


def _digest(tables) -> str:
    import hashlib

    return hashlib.sha256(b"".join(np.ascontiguousarray(a).tobytes() for a in tables)).hexdigest()


def test_likelihood_bits_do_not_depend_on_the_blas_kernel_or_simd():
    import os
    import subprocess
    import sys

    assert _digest(instrument_likelihoods(M.load())) == DEFAULT_LIKELIHOODS_SHA256
    code = ("import hashlib, numpy as np; from lifedet import mission as M; "
            "from lifedet.bayesnet import instrument_likelihoods as f; "
            "print(hashlib.sha256(b''.join(np.ascontiguousarray(a).tobytes() for a in f(M.load()))).hexdigest())")
    for env in ({"OPENBLAS_CORETYPE": "Prescott"}, {"OPENBLAS_CORETYPE": "Haswell"},
                {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL"}):
        r = subprocess.run([sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == DEFAULT_LIKELIHOODS_SHA256, env


def test_a_disagreement_with_pgmpy_stops_the_build(monkeypatch):
    from lifedet import bayesnet

    real = bayesnet.joint
    monkeypatch.setattr(bayesnet, "joint", lambda m, want: real(m, want) * (1 + 1e-9))
    with pytest.raises(RuntimeError, match="disagree"):
        instrument_likelihoods(M.load())
