"""Shared, session-scoped fixtures: missions and models are built once per test run (pgmpy
inference takes a second or two), policies are solved once. Tests must not mutate them."""
from __future__ import annotations

import json
import os
import re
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


@pytest.fixture(scope="session", autouse=True)
def _private_model_cache(tmp_path_factory):
    """The whole run uses a compiled-model cache of its own, never the user's (tests that
    need an empty or a broken cache point LIFEDET_CACHE_DIR elsewhere with monkeypatch)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LIFEDET_CACHE_DIR", str(tmp_path_factory.mktemp("lifedet-cache")))
        mp.delenv("LIFEDET_NO_CACHE", raising=False)
        yield


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache folder of this test's own (LIFEDET_CACHE_DIR; the cache tests)."""
    d = tmp_path / "cache"
    monkeypatch.setenv("LIFEDET_CACHE_DIR", str(d))
    monkeypatch.delenv("LIFEDET_NO_CACHE", raising=False)
    return d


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
    return mission, model, sol, sol.to_policy(model, mission)


@pytest.fixture(scope="session")
def solved_072(default_mission, default_model):
    """(mission, model, Solution, policy) for the default mission at λ = 0.72."""
    return _solve(default_model, default_mission, 0.72)


@pytest.fixture(scope="session")
def solved_0935(default_mission, default_model):
    """(mission, model, Solution, policy) for the default mission at λ = 0.935."""
    return _solve(default_model, default_mission, 0.935)


@pytest.fixture(scope="session")
def tiny_mission(default_mission) -> M.Mission:
    """Capacity 3, three cheap instruments: every belief reachable under any action is a
    finite set (instruments consume volume, accumulation returns to the prior)."""
    text = default_mission.text
    head, rest = text.split("[[instruments]]", 1)
    tail = rest[rest.index("# ----------------------------------------------------------------------------------------------\n# Bayesian network"):]
    insts = """[[instruments]]
name = "ESA"
observes = ["o7", "o8"]
use = 2

[[instruments]]
name = "Microscope"
observes = ["o2", "o3"]
use = 1

[[instruments]]
name = "Nanopore"
observes = ["o1"]
use = 1

"""
    text = head + insts + tail
    text = re.sub(r"capacity = 100", "capacity = 3", text)
    text = re.sub(r"rate = 0.03 ", "rate = 0.34 ", text)
    text = re.sub(r"lambda = 0.72 ", "lambda = 0.98 ", text)  # cheap measurement: worth it
    return M.loads(text, source="<tiny>")


def _hand_policy(model, mission, special: dict[int, list[tuple[list[float], str]]]):
    """Rows per volume: `special[x]` as (alpha, action name), else the two declarations (which
    tie exactly at b = 1/2, where the lower row, declare-abiotic, wins)."""
    import numpy as np

    from lifedet.policy import assemble

    names = model.action_names
    alpha, action, volume = [], [], []
    for x in range(model.n_volumes):
        for a, n in special.get(x, [([1.0, 0.0], "declare-abiotic"), ([0.0, 1.0], "declare-biotic")]):
            alpha.append(a)
            action.append(names.index(n))
            volume.append(x)
    return assemble(np.array(alpha), np.array(action), np.array(volume), model=model,
                    mission_toml=mission.text, solver={})


@pytest.fixture(scope="session")
def hand_policy():
    """A policy built by hand, `hand_policy(model, mission, {x: [(alpha, action name), ...]})`
    (the executor's tests: point regions, ties, regions next to certainty)."""
    return _hand_policy
