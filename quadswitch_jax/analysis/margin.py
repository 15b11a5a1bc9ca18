"""The stability margin of a set of gains: how far the control period may grow before the sampled
closed loop of a payload phase loses stability (the analysis' own edge, docs/analysis.md).

Two questions, both per phase the plant schedule visits, linearised about hover with the adaptive
states at (9f) and the disturbance off (as :func:`~quadswitch_jax.analysis.warning.stability_warning`):

* :func:`margin_holds` -- is the spectral radius below 1 at every control period of a log grid over
  [dt, factor x dt]? Cheap (a few Jacobians per phase): the tuner asks it of every candidate it would
  choose.
* :func:`phase_edges` -- the largest stable control period of each phase (grid and bisection), for the
  verdict's report.

Both use the analysis' level-3 Jacobian at the scenario's width (a float32 tune: float32), where the warning
computes in float64; near an edge the two can differ by float32's rounding (docs/analysis.md).
"""

from __future__ import annotations

import math

import numpy as np

from quadswitch_jax.analysis.jacobian import checked_layout, radius_function
from quadswitch_jax.analysis.warning import visited_phases
from quadswitch_jax.analysis.stability import DEFAULT_DT_BOUNDS, search_edge
from quadswitch_jax.analysis.trim import trim_point
from quadswitch_jax.sim.params import Scenario, SimConfig


def _radius(scenario: Scenario, config: SimConfig, sigma: int):
    trim = trim_point(scenario, config, sigma, adaptive="initial")
    layout, _ = checked_layout(trim, config, sigma, include_adaptive=False, dt=float(config.dt))
    return radius_function(trim, config, layout)


def margin_holds(scenario: Scenario, config: SimConfig, factor: float, *, n_grid: int = 6) -> tuple[bool, dict]:
    """(holds, {phase (1-based): largest spectral radius found on the grid}) for the log grid of ``n_grid``
    control periods over [dt, factor x dt]: holds when every radius is below 1. ``factor`` <= 1: the
    grid is dt alone."""
    if not (isinstance(factor, (int, float)) and math.isfinite(factor) and factor > 0):
        raise ValueError(f"factor must be a finite number > 0; got {factor!r}")
    dt = float(config.dt)
    grid = np.geomspace(dt, max(factor, 1.0) * dt, n_grid if factor > 1 else 1)
    worst = {}
    for sigma in visited_phases(scenario, config):
        radius = _radius(scenario, config, sigma)
        rho = 0.0
        for d in grid:
            rho = max(rho, radius(float(d)))
            if rho >= 1.0:
                break
        worst[sigma + 1] = float(rho)
    return all(r < 1.0 for r in worst.values()), worst


def phase_edges(scenario: Scenario, config: SimConfig, factor: float = 3.0) -> dict:
    """{phase (1-based): largest stable control period (s; the upper bound searched if stable throughout,
    0 if unstable at the lower bound)} of each visited phase; the search reaches at least 2 x ``factor`` x dt,
    so an edge beyond the margin asked for is never cut below it."""
    dt = float(config.dt)
    bounds = (min(DEFAULT_DT_BOUNDS[0], dt / 10.0), max(DEFAULT_DT_BOUNDS[1], 10.0 * dt, 2.0 * factor * dt))
    edges = {}
    for sigma in visited_phases(scenario, config):
        edge = search_edge(_radius(scenario, config, sigma), bounds, rtol=1e-3)
        edges[sigma + 1] = 0.0 if edge.dt_edge is None else float(edge.dt_edge)
    return edges
