"""The committed reports (`reports/`: the default mission's and orbilander-power's) are current: regenerated from the
committed policies they equal the files, apart from the run line (date, machine, versions,
timings). Regenerate with `python scripts/make_reports.py`."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from verify.html import strip_run_line

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("make_reports", ROOT / "scripts" / "make_reports.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
@pytest.mark.parametrize("lam", [0.72, 0.935])
def test_committed_report_is_current(lam):
    mk = _script()
    path = mk.report_path(lam)
    assert path.exists() and mk.policy_path(lam).exists(), "run `python scripts/make_reports.py`"
    fresh = mk.render(lam)
    old = path.read_text(encoding="utf-8")
    assert strip_run_line(fresh) == strip_run_line(old), \
        f"{path.relative_to(ROOT)} is stale: run `python scripts/make_reports.py` and commit the result"


@pytest.mark.slow
def test_committed_power_report_is_current():
    """The report of the mission with battery energy and sample age (`orbilander-power`)."""
    mk = _script()
    path = mk.power_report_path()
    assert path.exists() and mk.power_policy_path().exists(), "run `python scripts/make_reports.py`"
    assert strip_run_line(mk.render_power()) == strip_run_line(path.read_text(encoding="utf-8")), \
        f"{path.relative_to(ROOT)} is stale: run `python scripts/make_reports.py` and commit the result"
