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


# ---------------------------------------------------------------------------------------------
# a tiny mission with energy and sample age (tests of lifedet.resources and the verifier's kinds)

TINY_POWER_TABLES = """[resources.energy]
capacity = 4
initial = 4
recharge = 1
reserve = 1
accumulate = 1
declare = 1

[resources.sample_age]
max_age = 3
loss_cost = 0.5

[[instruments]]
name = "ESA"
observes = ["o7", "o8"]
use = 2
energy = 3

[[instruments]]
name = "Microscope"
observes = ["o2", "o3"]
use = 1
energy = 2

[[instruments]]
name = "Nanopore"
observes = ["o1"]
use = 1
energy = 1

"""


def _tiny_power_text(default_text: str) -> str:
    """The default mission cut down to capacity 3 with three instruments and `[resources]`
    (the same edit as the capacity-3 `tiny_mission` fixture, plus energy draws and an age limit)."""
    head, rest = default_text.split("[[instruments]]", 1)
    marker = "# ----------------------------------------------------------------------------------------------\n# Bayesian network"
    tail = rest[rest.index(marker):]
    text = head + TINY_POWER_TABLES + tail
    text = re.sub(r"capacity = 100", "capacity = 3", text)
    text = re.sub(r"rate = 0.03 ", "rate = 0.34 ", text)
    return re.sub(r"lambda = 0.72 ", "lambda = 0.98 ", text)


# the reference mission, one where losing the sample is optimal at the age limit (no loss cost,
# a shorter limit), and one whose accumulation drains the battery below the reserve
TINY_POWER_VARIANTS = {
    "brief": {},
    "cheap-loss": {"max_age = 3": "max_age = 2", "loss_cost = 0.5": "loss_cost = 0.0"},
    "drain": {"accumulate = 1\ndeclare = 1": "accumulate = 2\ndeclare = 1"},
}


@pytest.fixture(scope="session")
def tiny_power_text(default_mission):
    """`tiny_power_text(variant)`: the TOML text of a `TINY_POWER_VARIANTS` mission (capacity
    3, energy 0..4, age ≤ 3 for the reference one)."""
    def text(variant: str = "brief") -> str:
        out = _tiny_power_text(default_mission.text)
        for old, new in TINY_POWER_VARIANTS[variant].items():
            assert out.count(old) == 1, old
            out = out.replace(old, new)
        return out
    return text
