"""Offline solvers for the mixed-observability model.

`sarsop` is the production solver (point-based, anytime, returns bounds); `grid` is the
certified dense-grid reference that checks it. Both return a `Solution`.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from lifedet.model import Model
    from lifedet.solvers.solution import Solution

SOLVERS = {
    "sarsop": "point-based SARSOP on the mixed-observability model (production)",
    "grid": "certified dense log-odds grid (reference: checks SARSOP)",
}
DEFAULT_SOLVER = "sarsop"
DEFAULT_PRECISION = 1e-6  # target root gap (max over volumes at the prior)
DEFAULT_TIMEOUT = 200.0  # seconds, the authors' SARSOP budget


def run(model: "Model", solver: str = DEFAULT_SOLVER, *, precision: float = DEFAULT_PRECISION,
        timeout: float = DEFAULT_TIMEOUT, seed: int = 0, progress=None) -> "Solution":
    """Solve `model`; `progress(report: dict)` receives time, iterations, bounds and alpha count."""
    if solver == "sarsop":
        from lifedet.solvers import sarsop

        return sarsop.solve(model, precision=precision, timeout=timeout, seed=seed, progress=progress)
    if solver == "grid":
        from lifedet.solvers import grid
        from lifedet.solvers.solution import Solution

        def grid_progress(sweep, wall, lo, up):
            if progress is not None:
                progress({"time": wall, "sweeps": sweep, "lower": float(lo[0]),
                          "upper": float(up[0]), "gap": float((up - lo).max())})

        r = grid.solve(model, precision=precision, timeout=timeout, progress=grid_progress)
        return Solution(solver=grid.NAME, version=grid.VERSION, alpha=r.alpha, action=r.action,
                        volume=r.volume, root_lower=r.root_lower, root_upper=r.root_upper,
                        iterations={"sweeps": r.sweeps}, stop_reason=r.stop_reason,
                        wall_s=r.wall_s,
                        options={"precision": precision, "timeout": timeout if math.isfinite(timeout) else None,
                                 "grid_points": r.grid_points, "spacing": r.spacing})
    raise ValueError(f"unknown solver '{solver}' (expected one of {', '.join(SOLVERS)})")
