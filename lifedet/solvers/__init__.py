"""Offline solvers for the mixed-observability model: a registry of `Solver` records.

`sarsop` is the production solver (point-based, anytime, returns bounds); `grid` is the
certified dense-grid reference that checks it. Every solver is a module with `NAME`, `VERSION`
and `solution(model, *, precision, timeout, seed, progress) -> Solution` (or another function of
that signature, `Solver.function`); `run` looks it up here
(imported on first use, so a command that never solves does not pay for it).
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from lifedet.model import Model
    from lifedet.solvers.solution import Solution


@dataclass(frozen=True)
class Solver:
    """A solver: its name, what it is for, and the module that implements `solution`."""

    name: str
    description: str
    module: str
    function: str = "solution"  # the module's function that solves

    def solve(self, model: "Model", *, precision: float, timeout: float, seed: int = 0,
              progress=None) -> "Solution":
        fn = getattr(importlib.import_module(self.module), self.function)
        return fn(model, precision=precision, timeout=timeout, seed=seed, progress=progress)


REGISTRY: dict[str, Solver] = {s.name: s for s in (
    Solver("sarsop", "point-based SARSOP on the mixed-observability model (production)", "lifedet.solvers.sarsop"),
    Solver("grid", "certified dense log-odds grid (reference: checks SARSOP)", "lifedet.solvers.grid"),
)}
SOLVERS = {name: s.description for name, s in REGISTRY.items()}  # name -> description (CLI help)
RULED = {  # inside flight rules (`lifedet.solvers.ruled`): the same bounds, with or without trials
    "sarsop": Solver("sarsop", "SARSOP inside flight rules (validity intervals, cell upper bound)", "lifedet.solvers.ruled"),
    "grid": Solver("grid", "dense sweeps inside flight rules (the ruled bounds, no trials)", "lifedet.solvers.ruled",
                   "grid_solution"),
}
DEFAULT_SOLVER = "sarsop"
DEFAULT_PRECISION = 1e-6  # target root gap (max over volumes at the prior)
RULED_PRECISION = 1e-3  # inside flight rules (`lifedet solve` when the mission has [rules]; the demo)
DEFAULT_TIMEOUT = 200.0  # seconds, the authors' SARSOP budget


def run(model: "Model", solver: str = DEFAULT_SOLVER, *, precision: float | None = None,
        timeout: float = DEFAULT_TIMEOUT, seed: int = 0, progress=None) -> "Solution":
    """Solve `model` to root gap `precision` (default `DEFAULT_PRECISION`, or `RULED_PRECISION`
    when the model has flight rules); `progress(report: dict)` receives time, iterations,
    bounds and alpha count."""
    if precision is None:
        precision = RULED_PRECISION if model.rules else DEFAULT_PRECISION
    try:
        s = REGISTRY[solver]
    except KeyError:
        raise ValueError(f"unknown solver '{solver}' (expected one of {', '.join(REGISTRY)})") from None
    if model.rules:  # plan inside the flight rules: the optimum over rule-compliant policies
        s = RULED[solver]
    return s.solve(model, precision=precision, timeout=timeout, seed=seed, progress=progress)
