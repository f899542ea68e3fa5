"""A planted or wrong kernel never yields a verdict (issue 18): the compiled kernels come only
from the installed package, and every result they return is checked
(`verify.abstraction.checks`), so a kernel that lies makes the run an internal error (exit 3,
"tool check failed"), never PROVED."""
from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from lifedet.cli import main
from verify.abstraction import checks, native

ROOT = Path(__file__).resolve().parents[3]
P072 = ROOT / "reports" / "policies" / "orbilander-lambda-0.72.npz"
SPEC = """[[property]]
id = "mis"
kind = "misclassification_bound"
epsilon = 1e-4
paired_with = "dw"

[[property]]
id = "dw"
kind = "declares_within"
steps = 200
probability = 0.5
"""
# bodies planted in place of interval_apply_cells: the "returns at once" (outputs left
# as numpy.empty gave them), a kernel claiming [0, 0] everywhere, and one claiming [1, 0]
PLANTS = {
    "returns-at-once": "",
    "zeros": "for (int64_t i = 0; i < n; i++) { out_lo[i] = 0.0; out_hi[i] = 0.0; }",
    "crossed": "for (int64_t i = 0; i < n; i++) { out_lo[i] = 1.0; out_hi[i] = 0.0; }",
}
needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler to build a planted kernel")


def _spec(tmp_path: Path) -> Path:
    p = tmp_path / "mis.toml"
    p.write_text(SPEC)
    return p


def _planted(tmp_path: Path, body: str) -> Path:
    """kernels.c with interval_apply_cells's body replaced, compiled: a kernel that carries
    the right digest and every symbol, and lies."""
    src = (ROOT / "verify" / "abstraction" / "kernels.c").read_text()
    head = src.index("void interval_apply_cells(")
    open_ = src.index("{", head)
    close = src.index("\n}\n", open_)
    text = src[:open_ + 1] + "\n    " + body + src[close:]
    digest = native.source_digest()
    c, so = tmp_path / "planted.c", tmp_path / "planted.so"
    c.write_text(text)
    subprocess.run(["cc", "-O2", "-shared", "-fPIC", f'-DLIFEDET_KERNEL_DIGEST="{digest}"', "-o", str(so), str(c),
                    "-lm"], check=True, capture_output=True)
    return so


@pytest.fixture
def plant(monkeypatch):
    """Make the verifier load a given library as its kernels (as if it had been planted)."""
    def use(so: Path) -> None:
        lib = lru_cache(maxsize=1)(lambda: ctypes.CDLL(str(so)))
        monkeypatch.setattr(native, "_library", lib)
        native.function.cache_clear()
    yield use
    native.function.cache_clear()


def test_the_unplanted_verdict_is_violated(tmp_path, capsys):
    assert main(["verify", str(P072), str(_spec(tmp_path))]) == 1
    assert "VIOLATED" in capsys.readouterr().out


@needs_cc
@pytest.mark.parametrize("name", sorted(PLANTS))
def test_a_lying_interval_kernel_is_a_tool_failure_never_a_verdict(tmp_path, plant, capsys, name):
    plant(_planted(tmp_path, PLANTS[name]))
    rc = main(["verify", str(P072), str(_spec(tmp_path)), "--json-out", str(tmp_path / "v.json")])
    out = capsys.readouterr()
    assert rc == 3, out
    assert "tool check failed" in out.err and "PROVED" not in out.out
    assert not (tmp_path / "v.json").exists()


@needs_cc
def test_a_kernel_planted_in_the_cache_folder_is_never_loaded(tmp_path, monkeypatch, capsys):
    """The first version compiled the kernels into the cache folder and loaded them by file
    name: a planted `native/interval-*.so` turned VIOLATED into PROVED. Now the library comes
    from the package only."""
    cache = tmp_path / "cache"
    (cache / "native").mkdir(parents=True)
    so = _planted(tmp_path, PLANTS["zeros"])
    for name in ("interval-0123456789abcdef.so", "interval.so", "_kernels.so"):
        shutil.copy(so, cache / "native" / name)
    monkeypatch.setenv("LIFEDET_CACHE_DIR", str(cache))
    native.reset()
    try:
        lib = native._library()
        assert lib is not None and Path(lib._name).parent == ROOT / "verify" / "abstraction"
        assert main(["verify", str(P072), str(_spec(tmp_path))]) == 1
        assert "VIOLATED" in capsys.readouterr().out
    finally:
        native.reset()


def test_a_stale_build_falls_back_to_numpy_with_a_warning(monkeypatch):
    native.reset()
    monkeypatch.setattr(native, "source_digest", lambda: "0" * 64)
    try:
        with pytest.warns(native.StaleKernels, match="built from another kernels.c"):
            assert native.function("interval_apply_cells") is None
    finally:
        monkeypatch.undo()
        native.reset()
    assert native.function("interval_apply_cells") is not None


class _Graph:
    """A random hypergraph with the interface the iteration reads (cells 0..C−1)."""

    def __init__(self, rng, C=60, H=300):
        from verify.abstraction.graph import _ranges

        self.n_cells = C
        self.src = np.sort(rng.integers(0, C, H))
        first = rng.integers(0, C - 4, H)
        length = rng.integers(1, 4, H)
        self.tstart = np.concatenate([[0], np.cumsum(length)])
        self.tgt = _ranges(first, first + length - 1)
        self.p_lo, self.p_hi = rng.random(H) / 10, rng.random(H) / 10
        self.p_rel = 1e-13


class _OneUlpOff:
    """An operator that answers right but one double too low at one cell."""

    def __init__(self, op, at: int):
        self.op, self.at, self.n_hyperedges = op, at, op.n_hyperedges
        self.rel_lo, self.rel_hi, self.absolute = op.rel_lo, op.rel_hi, op.absolute

    def apply(self, L, U):
        lo, hi = self.op.apply(L, U)
        lo = lo.copy()
        lo[self.at] = np.nextafter(lo[self.at], -np.inf)
        return lo, hi


def test_the_sampled_recomputation_sees_a_one_ulp_lie_and_passes_the_truth():
    from verify.abstraction import iteration as IV

    rng = np.random.default_rng(3)
    g = _Graph(rng)
    cells = np.unique(g.src)
    op = IV._operator(g, cells)
    L = rng.random(g.n_cells) * 0.5
    U = L + rng.random(g.n_cells)
    for _ in range(50):  # the rotating sample reaches every cell; the truth always passes
        op.apply(L, U)
    liar = IV._Checked(_OneUlpOff(op.op, at=7), op.cells, op.ref)
    with pytest.raises(checks.ToolCheckFailed, match="the reference"):
        for _ in range(len(cells)):  # within one rotation the lie is sampled
            liar.apply(L, U)


def test_reachability_certificates_catch_a_missing_cell():
    # cells 0 -> 1 -> 2, cell 3 alone: hstart/tstart/tgt of one hyperedge per cell
    hstart = np.array([0, 1, 2, 3, 4])
    tstart = np.array([0, 1, 2, 3, 4], dtype=np.int32)
    tgt = np.array([1, 2, 2, 3], dtype=np.int32)
    good = np.array([True, True, True, False])
    checks.check_forward(hstart, tstart, tgt, np.array([0]), good, "t")
    with pytest.raises(checks.ToolCheckFailed, match="not closed"):
        checks.check_forward(hstart, tstart, tgt, np.array([0]), np.array([True, True, False, False]), "t")
    with pytest.raises(checks.ToolCheckFailed, match="start cell"):
        checks.check_forward(hstart, tstart, tgt, np.array([3]), good, "t")
    can = np.array([True, True, True, False])  # can reach cell 2
    checks.check_backward(hstart, tstart, tgt, np.array([False, False, True, False]), can, "t")
    with pytest.raises(checks.ToolCheckFailed, match="reaches the set"):
        checks.check_backward(hstart, tstart, tgt, np.array([False, False, True, False]),
                              np.array([False, True, True, False]), "t")
    with pytest.raises(checks.ToolCheckFailed, match="lower bound above"):
        checks.check_bounds(np.array([0.5]), np.array([0.4]), "t", cap=1.0)
    with pytest.raises(checks.ToolCheckFailed, match=re.escape("outside [0, 1]")):
        checks.check_bounds(np.array([0.5]), np.array([1.5]), "t", cap=1.0)


def test_a_tampered_model_cache_entry_cannot_change_a_verdict(tmp_path, monkeypatch, capsys):
    """A careful tamperer rewrites a cached model's likelihoods *and* the fingerprint the entry
    records, so the cache hands out the tampered model; the policy records the fingerprint of
    the model it was solved for, so `verify` refuses (exit 2) instead of verifying another model."""
    from lifedet import mission as M
    from lifedet import modelcache
    from lifedet.model import build_model
    from lifedet.policy import AlphaVectorPolicy

    cache = tmp_path / "cache"
    monkeypatch.setenv("LIFEDET_CACHE_DIR", str(cache))
    policy = AlphaVectorPolicy.load(P072)
    mission = M.loads(policy.mission_toml, source="<policy>")
    model = build_model(mission)  # writes the entry
    (entry,) = sorted((cache / "models").glob("*.npz"))
    with np.load(entry, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    lik = arrays["likelihood_4"].copy()  # the microscope: make it more convincing than it is
    lik[:, 1] = np.roll(lik[:, 1], 1)
    arrays["likelihood_4"] = lik
    tables = tuple(arrays[f"likelihood_{i}"] for i in range(int(arrays["n_tables"])))
    forged = build_model(mission, likelihoods=tables)
    assert forged.fingerprint != model.fingerprint
    arrays["fingerprint"] = np.array(forged.fingerprint)
    np.savez(entry, **arrays)
    assert modelcache.load(mission) is not None  # the entry is accepted as it stands
    assert main(["verify", str(P072), str(_spec(tmp_path))]) == 2
    assert "fingerprint mismatch" in capsys.readouterr().err
    assert main(["--no-cache", "verify", str(P072), str(_spec(tmp_path))]) == 1  # from the mission itself
