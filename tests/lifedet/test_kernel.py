"""The accumulation kernel in memory linear in the capacity (`lifedet.kernel`) against the dense
construction it replaces (kept here as the reference), entry by entry; its products, draws and
edges against the dense ones; the model fingerprint over it; and the size check that refuses a
model too big to build."""
from __future__ import annotations

import dataclasses
import time
import tracemalloc

import numpy as np
import pytest

from lifedet import mission as M
from lifedet import testnet as TN
from lifedet.cli import main
from lifedet.errors import MissionError
from lifedet.kernel import DENSE_PRODUCT_LEVELS, EXACT_LEVELS, accumulation_kernel, deterministic_kernel
from lifedet.model import _canon, _canon_chunks, _kernel_chunks, check_fits, estimate_model_bytes


def reference_kernel(V: int, rate: float, sd_fraction: float, kernel: str,
                     support_sd: float = 12.0) -> np.ndarray:
    """The dense (V+1)² construction lifedet used before the linear kernel (verbatim)."""
    X = V + 1
    K = np.zeros((X, X))
    mu = rate * V
    if kernel == "deterministic":
        step = int(round(mu))
        K[np.arange(X), np.minimum(np.arange(X) + step, V)] = 1.0
        return K
    sigma = sd_fraction * mu
    d = np.arange(X)
    z = (d - mu) / sigma
    logw = -0.5 * z ** 2
    inside = np.abs(z) <= support_sd
    for x in range(X):
        ok = inside[: X - x]
        if not ok.any():
            K[x, V] = 1.0
            continue
        lw = np.where(ok, logw[: X - x], -np.inf)
        w = np.exp(lw - lw.max())
        K[x, x:] = w / w.sum()
    return K


def reference_canon(a: np.ndarray) -> bytes:
    """`lifedet.model._canon` before it streamed (verbatim)."""
    a = np.asarray(a)
    head = f"{a.dtype.kind}{a.shape}".encode()
    if a.dtype.kind == "f":
        flat = (np.where(np.abs(a) < 1e-300, 0.0, a).ravel() + 0.0).tolist()
        return head + ",".join(f"{v:.11e}" for v in flat).encode()
    return head + ",".join(str(int(v)) for v in a.ravel().tolist()).encode()


# (V, rate, sd_fraction, support_sd): nominal, fast, narrow, wide, a support below one unit
# (every row fills), μ − support below 0 and above 0 (rows that fill near capacity), rate 1
CASES = [(V, r, s, k) for V in (1, 2, 5, 37, 100) for r, s, k in
         ((0.03, 0.5, 12.0), (0.1, 0.5, 12.0), (0.3, 0.05, 3.0), (0.5, 1.5, 30.0), (0.5, 0.001, 1.0),
          (1.0, 0.5, 1.0))]
CASES += [(255, 0.03, 0.5, 12.0), (256, 0.1, 0.2, 2.0), (257, 0.03, 0.5, 12.0), (600, 0.25, 0.1, 4.0),
          (EXACT_LEVELS - 1, 0.03, 0.5, 12.0)]
BAND = [(EXACT_LEVELS, 0.03, 0.5, 12.0), (2600, 0.2, 0.1, 3.0)]  # beyond the exact construction
KINDS = ("truncated_normal", "deterministic")


@pytest.fixture(scope="module")
def kernels():
    out = {}
    for case in CASES + BAND:
        for kind in KINDS:
            V, r, s, k = case
            out[case, kind] = (accumulation_kernel(V, r, s, kind, k), reference_kernel(V, r, s, kind, k))
    return out


def _all(cases=CASES + BAND):
    return [pytest.param(c, kind, id=f"V{c[0]}-r{c[1]}-s{c[2]}-k{c[3]}-{kind[:5]}") for c in cases for kind in KINDS]


@pytest.mark.parametrize("case,kind", _all())
def test_entries_equal_the_dense_construction(kernels, case, kind):
    k, ref = kernels[case, kind]
    assert k.shape == ref.shape and k.n_volumes == case[0] + 1
    D = k.dense()
    if k.exact:  # to the bit
        np.testing.assert_array_equal(D, ref)
    else:  # same support; entries to rounding (normalisers are prefix sums)
        np.testing.assert_array_equal(D > 0, ref > 0)
        np.testing.assert_allclose(D, ref, rtol=1e-13, atol=0)
    for x in {0, 1, case[0] // 2, case[0] - 1, case[0]}:
        if 0 <= x <= case[0]:
            nxt, p = k.row(x)
            np.testing.assert_array_equal(nxt, np.flatnonzero(ref[x] > 0))
            assert np.all(p > 0)
            assert k.most_likely(x) == int(np.argmax(ref[x]))
            assert k.probability(x, int(nxt[0])) == D[x, nxt[0]]
            if x:
                assert k.probability(x, x - 1) == 0.0


def test_the_chamber_fills_when_the_free_volume_is_below_the_support():
    """μ = 50, σ = 5, support 2 σ: increments 40..60. From x > 60 the free volume is below 40:
    the chamber fills (x' = V with probability 1), exactly as the dense construction."""
    k, ref = accumulation_kernel(100, 0.5, 0.1, "truncated_normal", 2.0), reference_kernel(100, 0.5, 0.1, "truncated_normal", 2.0)
    for x in range(61, 101):
        nxt, p = k.row(x)
        assert nxt.tolist() == [100] and p.tolist() == [1.0]
    np.testing.assert_array_equal(k.dense(), ref)
    # no integer in the support at all: every row fills
    k0 = accumulation_kernel(10, 0.35, 0.001, "truncated_normal", 1.0)
    assert k0.width == 0 and all(k0.row(x)[0].tolist() == [10] for x in range(11))
    np.testing.assert_array_equal(k0.dense(), reference_kernel(10, 0.35, 0.001, "truncated_normal", 1.0))


@pytest.mark.parametrize("case,kind", _all())
def test_products_equal_the_dense_products(kernels, case, kind):
    k, ref = kernels[case, kind]
    rng = np.random.default_rng(case[0])
    for v in (rng.normal(size=k.n_volumes) * 10, np.arange(k.n_volumes, dtype=float),
              -np.abs(rng.normal(size=k.n_volumes))):
        if k.n_volumes <= DENSE_PRODUCT_LEVELS:  # the same BLAS calls as before: to the bit
            np.testing.assert_array_equal(k.matvec(v), ref @ v)
            assert all(k.dot(x, v) == float(ref[x] @ v) for x in range(k.n_volumes))
        else:  # a correlation over the band: to rounding
            scale = np.abs(v).max()
            np.testing.assert_allclose(k.matvec(v), ref @ v, rtol=1e-12, atol=1e-13 * scale)
            xs = np.unique(np.linspace(0, case[0], 25).astype(int))
            np.testing.assert_allclose([k.dot(x, v) for x in xs], ref[xs] @ v, rtol=1e-12, atol=1e-13 * scale)


@pytest.mark.parametrize("case,kind", _all())
def test_draws_equal_the_dense_inverse_cdf(kernels, case, kind):
    """x' = #(cdf_rows(dense)[x] ≤ u), the draw the simulator made on the dense kernel, for the
    same uniforms, including uniforms sitting exactly on (and next to) the cumulative values.
    Beyond EXACT_LEVELS the entries differ from the old ones in the last bits, so the draws are
    checked against the inverse CDF of the kernel's own dense rows."""
    k, ref = kernels[case, kind]
    cdf = TN.cdf_rows(ref if k.exact else k.dense())  # beyond EXACT_LEVELS: its own entries
    rng = np.random.default_rng(7)
    X = k.n_volumes
    x = rng.integers(0, X, 4000)
    u = rng.random(4000)
    xb = np.repeat(np.arange(X), 3)  # every row, on its cumulative values and either side
    c = cdf[xb, np.minimum(xb + rng.integers(0, 30, len(xb)), X - 1)]
    ub = np.clip(np.concatenate([c, np.nextafter(c, 0), np.nextafter(c, 1)]), 0, np.nextafter(1, 0))
    x, u = np.concatenate([x, np.tile(xb, 3)]), np.concatenate([u, ub])
    want = TN.draw_rows(cdf[x], u)
    np.testing.assert_array_equal(k.sample(x, u), want)
    if k.exact:  # the dense cumulative rows themselves, on their positive entries
        for xi in range(0, X, max(1, X // 40)):
            nxt, cr = k.cdf(xi)
            np.testing.assert_array_equal(cr, cdf[xi, nxt])
    for xi, ui in zip(x[:300], u[:300]):  # the scalar draw of rollout_reference
        assert k.sample_one(int(xi), float(ui)) == int(np.searchsorted(cdf[xi], ui, side="right"))


@pytest.mark.parametrize("case,kind", _all())
def test_edges_equal_the_nonzeros_of_the_dense_rows(kernels, case, kind):
    k, ref = kernels[case, kind]
    xs = np.random.default_rng(3).integers(0, k.n_volumes, 300)
    i, nxt, p = k.edges(xs)
    ri, rx = np.nonzero(ref[xs] > 0)
    np.testing.assert_array_equal(i, ri)
    np.testing.assert_array_equal(nxt, rx)
    if k.exact:
        np.testing.assert_array_equal(p, ref[xs][ri, rx])
    else:
        np.testing.assert_allclose(p, ref[xs][ri, rx], rtol=1e-13, atol=0)


def test_deterministic_kernel_is_clipped_at_capacity():
    k = deterministic_kernel(10, 3)
    assert [k.row(x)[0].tolist() for x in (0, 7, 8, 10)] == [[3], [10], [10], [10]]
    np.testing.assert_array_equal(k.dense(), reference_kernel(10, 0.3, 0.0, "deterministic"))
    assert deterministic_kernel(10, 11).row(0)[0].tolist() == [10]
    np.testing.assert_array_equal(deterministic_kernel(0, 0).dense(), np.ones((1, 1)))  # tabular


def test_memory_is_linear_in_capacity():
    """A capacity-100,000 kernel holds base weights over its support and one normaliser per
    level: ~1 MB, not the 80 GB of the dense matrix; building it and using rows, draws and
    edges allocate nothing quadratic."""
    V = 100_000
    tracemalloc.start()
    t = time.perf_counter()
    k = accumulation_kernel(V, 0.03, 0.5, "truncated_normal")
    x = np.random.default_rng(0).integers(0, V + 1, 20_000)
    xp = k.sample(x, np.random.default_rng(1).random(len(x)))
    i, nxt, p = k.edges(np.array([0, V // 2, V - 10, V]))
    nz, pr = k.row(V // 3)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    X = V + 1
    assert not k.exact and k.width == 21_001  # μ = 3000, σ = 1500: increments 0..21000
    assert k.nbytes == 8 * (X + 2 * k.width) and k.nbytes < 1e-4 * 8 * X ** 2
    assert peak < 400 * 2 ** 20  # the draws work in blocks of 2^20 entries
    assert time.perf_counter() - t < 60
    assert np.all(xp >= x) and np.all(xp <= V)
    assert abs(pr.sum() - 1.0) < 1e-12 and len(nz) == k.width
    assert np.allclose(np.bincount(i, weights=p), 1.0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# the fingerprint over the kernel


@pytest.mark.parametrize("k", [deterministic_kernel(0, 0), deterministic_kernel(12, 5),
                               accumulation_kernel(100, 0.03, 0.5, "truncated_normal"),
                               accumulation_kernel(100, 0.5, 0.1, "truncated_normal", 2.0),
                               accumulation_kernel(300, 0.1, 0.5, "truncated_normal")],
                         ids=["tabular", "det", "nominal", "fills", "V300"])
def test_kernel_text_is_the_dense_matrix_text(k):
    """Up to EXACT_LEVELS the kernel is hashed as the dense matrix always was (every existing
    fingerprint stays), streamed row by row."""
    assert b"".join(_kernel_chunks(k)) == reference_canon(k.dense())


def test_streamed_canonical_text_equals_the_old_one():
    rng = np.random.default_rng(0)
    for a in (rng.normal(size=(3, 70_001)), rng.integers(-5, 5, 150_000), np.zeros((0, 3)),
              np.array([1e-310, -0.0, 1.0])):
        assert b"".join(_canon_chunks(a)) == reference_canon(a) == _canon(a)


def test_band_kernels_hash_their_parameters_and_weights():
    a = accumulation_kernel(EXACT_LEVELS + 10, 0.03, 0.5, "truncated_normal")
    b = accumulation_kernel(EXACT_LEVELS + 10, 0.031, 0.5, "truncated_normal")
    text = b"".join(_kernel_chunks(a))
    assert text.startswith(b"acc-kernel-band;truncated_normal;V=2058;lo=0;") and len(text) < 2e6
    assert text != b"".join(_kernel_chunks(b))
    assert text == b"".join(_kernel_chunks(dataclasses.replace(a, base=np.nextafter(a.base, 2.0))))


# ---------------------------------------------------------------------------------------------
# refusing a model that cannot fit


def _with_capacity(text: str, capacity: int) -> str:
    return text.replace("capacity = 100 ", f"capacity = {capacity} ", 1)


def test_estimate_grows_linearly_and_admits_the_default(default_mission):
    e1 = estimate_model_bytes(default_mission)
    big = M.loads(_with_capacity(default_mission.text, 10_000))
    e2 = estimate_model_bytes(big)
    assert e1["total"] < 2 ** 20 < e2["total"] < 200 * e1["total"]
    check_fits(default_mission)  # fits here
    check_fits(big)


def test_a_model_that_cannot_fit_is_refused_naming_the_key(default_mission):
    big = M.loads(_with_capacity(default_mission.text, 10_000), source="big.toml")
    need = estimate_model_bytes(big)["total"]
    with pytest.raises(MissionError) as e:
        check_fits(big, available=need - 1)
    msg = str(e.value)
    assert e.value.key == "chamber.capacity" and e.value.line is not None
    assert msg.startswith("big.toml:") and "capacity 10000" in msg and "available" in msg


@pytest.fixture
def huge_mission(default_mission, tmp_path):
    p = tmp_path / "huge.toml"
    p.write_text(_with_capacity(default_mission.text, 10_000_000))
    return p


def test_capacity_ten_million_exits_2_at_once(huge_mission, capsys, monkeypatch):
    """`capacity = 10000000`: refused before anything is allocated or inferred (the dense
    kernel asked numpy for 728 TiB). The machine's memory is pinned at 16 GiB here so the test
    does not depend on the machine; the next test runs on the real number."""
    import lifedet.model as LM

    monkeypatch.setattr(LM, "available_memory", lambda: 16 * 2 ** 30)
    t = time.perf_counter()
    tracemalloc.start()
    rc = main(["model", "--mission", str(huge_mission)])
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    err = capsys.readouterr().err
    assert rc == 2 and time.perf_counter() - t < 5 and peak < 100 * 2 ** 20
    assert "huge.toml" in err and "chamber.capacity" in err and "16.0 GiB available" in err
    assert "10000001 volume levels" in err
    assert "GiB" in err.split("estimated")[1].split("(")[0]


def test_capacity_ten_million_exits_2_on_this_machine(huge_mission, capsys):
    from lifedet.model import MEMORY_SHARE, available_memory

    have = available_memory()
    if have is None or MEMORY_SHARE * have >= estimate_model_bytes(M.load(huge_mission))["total"]:
        pytest.skip("this machine has the memory for a capacity-10^7 model")
    t = time.perf_counter()
    assert main(["model", "--mission", str(huge_mission)]) == 2
    assert time.perf_counter() - t < 5 and "chamber.capacity" in capsys.readouterr().err


def test_product_kernel_operations_agree_with_its_dense_matrix(tiny_power_text):
    """The kernel over (volume, energy, age) states (`lifedet.observed.ProductKernel`): every
    operation equals the same operation on its dense matrix, and that matrix is the volume
    kernel with the rest of the state moved deterministically."""
    from lifedet import mission as M
    from lifedet.model import build_model
    from lifedet.observed import ProductKernel

    model = build_model(M.loads(tiny_power_text("drain")), cache=False)
    K = model.acc_kernel
    assert isinstance(K, ProductKernel)
    D = K.dense()
    S, sp = K.n_volumes, model.space
    base = K.base.dense()
    for x in range(S):
        for xp in range(S):
            same_rest = xp % sp.rest == K.rest_next[x % sp.rest]
            want = base[x // sp.rest, xp // sp.rest] if same_rest else 0.0
            assert D[x, xp] == want and K.probability(x, xp) == want
        nxt, p = K.row(x)
        assert np.array_equal(nxt, np.flatnonzero(D[x])) and np.array_equal(p, D[x, nxt])
        assert K.most_likely(x) == int(np.argmax(D[x]))
    rng = np.random.default_rng(3)
    v = rng.random(S)
    assert np.allclose(K.matvec(v), D @ v, rtol=1e-15, atol=0)
    assert all(np.isclose(K.dot(x, v), D[x] @ v, rtol=1e-15, atol=0) for x in range(S))
    xs = np.arange(S)
    i, xp, p = K.edges(xs)
    E = np.zeros((S, S))
    E[xs[i], xp] = p
    assert np.array_equal(E, D)
    u = rng.random(S)
    c = np.cumsum(D, axis=1)
    c[np.arange(S), [np.flatnonzero(D[x])[-1] for x in range(S)]] = 1.0
    want = [int(np.flatnonzero(c[x] > u[x])[0]) for x in range(S)]
    assert K.sample(xs, u).tolist() == want == [K.sample_one(x, float(u[x])) for x in range(S)]
