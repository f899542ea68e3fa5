"""The real APPL solver on our exports, when `pomdpsol` is on PATH (never in CI).

Build it outside the repository (docs/interop.md), put it on PATH, then
`pytest -q tests/lifedet/formats/test_appl_solver.py`."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from lifedet import cli

POMDPSOL = shutil.which("pomdpsol")
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(POMDPSOL is None, reason="APPL's pomdpsol is not on PATH (see docs/interop.md "
                                                "to build it; CI does not have it)"),
]
DATA = Path(__file__).resolve().parents[2] / "data"
ROW = re.compile(r"^\s*[\d.]+\s+\d+\s+\d+\s+(-?[\d.e+-]+)\s+(-?[\d.e+-]+)\s+", re.M)


def pomdpsol(model: Path, policy: Path, precision: str = "1e-3", timeout: str = "60") -> tuple[float, float]:
    """Run APPL; its last table row's (LBound, UBound) at the initial belief."""
    res = subprocess.run([POMDPSOL, str(model), "--precision", precision, "--timeout", timeout,
                          "-o", str(policy)], capture_output=True, text=True, timeout=600, check=True)
    rows = ROW.findall(res.stdout)
    assert rows and policy.exists(), res.stdout[-2000:]
    lo, up = (float(v) for v in rows[-1])
    return lo, up


def _import(policy: Path, out: Path, *extra: str) -> dict:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = cli.main(["import-policy", str(policy), *extra, "-o", str(out), "--json"])
    assert code == 0
    return json.loads(buf.getvalue())


def test_tiger_pomdp_through_appl(tmp_path):
    lo, up = pomdpsol(DATA / "tiger.pomdp", tmp_path / "t.policy", precision="1e-4")
    assert 19.36 < lo <= up < 19.38
    s = _import(tmp_path / "t.policy", tmp_path / "t.npz", "--pomdp", str(DATA / "tiger.pomdp"))
    assert lo - 1e-4 <= s["start"]["value"] <= up + 1e-4


def test_default_pomdpx_through_appl(tmp_path, capsys):
    px = tmp_path / "orbilander.pomdpx"
    assert cli.main(["export", "--format", "pomdpx", "-o", str(px)]) == 0
    capsys.readouterr()
    lo, up = pomdpsol(px, tmp_path / "o.policy")
    s = _import(tmp_path / "o.policy", tmp_path / "o.npz")
    assert s["form"] == "momdp"
    drop = 1e-5  # APPL's 6 digits plus the documented small-probability drop
    assert lo - drop <= s["start"]["value"] <= up + drop
    # the optimum (lifedet's bounds) lies within APPL's reported bounds, up to the same drop
    assert lo - drop <= s["start"]["lifedet_lower"] and s["start"]["lifedet_upper"] <= up + drop
    assert cli.main(["verify", str(tmp_path / "o.npz")]) in (0, 1)  # verifies (verdicts either way)
