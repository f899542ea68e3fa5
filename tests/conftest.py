"""Shared, session-scoped fixtures: missions and models are built once per test run (pgmpy
inference takes a second or two), policies are solved once. Tests must not mutate them."""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from hypothesis import settings

from lifedet import mission as M
from lifedet.model import build_model

DATA = Path(__file__).resolve().parent / "data"

# CI runs derandomised (the same examples every run, so a red build is reproducible)
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(scope="session")
def default_mission() -> M.Mission:
    return M.load()


@pytest.fixture(scope="session")
def default_model(default_mission):
    return build_model(default_mission)


@pytest.fixture(scope="session")
def authors_mission() -> M.Mission:
    return M.load("orbilander-authors")


@pytest.fixture(scope="session")
def authors_model(authors_mission):
    return build_model(authors_mission)


@pytest.fixture(scope="session")
def tiger_mission() -> M.Mission:
    return M.load("tiger")


@pytest.fixture(scope="session")
def tiger_model(tiger_mission):
    return build_model(tiger_mission)


@pytest.fixture(scope="session")
def reference_tables() -> dict:
    """The paper authors' tables, re-derived independently from their public code (every CPD,
    both network versions, the full HRMS likelihoods; the numbers docs/model.md quotes)."""
    return json.loads((DATA / "reference-model-tables.json").read_text())


def _solve(model, mission, lam=None, precision=1e-6):
    from lifedet import solvers

    if lam is not None:
        mission = mission.with_overrides(lam=lam)
        model = build_model(mission, likelihoods=model.likelihoods)
    sol = solvers.run(model, "sarsop", precision=precision, timeout=120)
    lam_v = mission.reward.lam if mission.reward else None
    return mission, model, sol, sol.to_policy(model, mission.text, lam_v)


@pytest.fixture(scope="session")
def solved_072(default_mission, default_model):
    """(mission, model, Solution, policy) for the default mission at λ = 0.72."""
    return _solve(default_model, default_mission, 0.72)


@pytest.fixture(scope="session")
def solved_0935(default_mission, default_model):
    """(mission, model, Solution, policy) for the default mission at λ = 0.935."""
    return _solve(default_model, default_mission, 0.935)
