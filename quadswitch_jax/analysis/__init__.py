"""Design analysis from the differentiable closed-loop step: sampled-data stability, margins, a report.

For a scenario, a ``SimConfig`` and a payload phase sigma (0-based here, 1-based in reports), the
analysis linearises the project's own one-step map x_{k+1} = F(x_k) (:func:`quadswitch_jax.sim.rollout.step`,
so every controller, plant, actuation and sensor option the config builds) about a hover trim, with
``jax.jacfwd`` on the flat state vector, and reads off the sampled closed loop's modes, its spectral
radius, the largest stable control period, the steady error and the ADT threshold (10). Method and
assumptions: docs/analysis.md; equations: docs/model.md.

* :mod:`~quadswitch_jax.analysis.trim` -- the frozen (time-invariant) scenario and the trim point:
  :func:`trim_point`, :func:`frozen_scenario`, :func:`settle_run`;
* :mod:`~quadswitch_jax.analysis.jacobian` -- :func:`linearize` (the Jacobian), :func:`modes`,
  :func:`spectral_radius` (differentiable), :func:`stability_edge` (bisection in dt),
  :func:`simulated_edge` (the edge by simulation, from a settled hover);
* :mod:`~quadswitch_jax.analysis.report` -- :func:`design_report` -> :class:`DesignReport`
  (``to_json``, ``to_markdown``), :func:`save_figures`;
* :mod:`~quadswitch_jax.analysis.warning` -- :func:`stability_warning` (before every run), :func:`visited_phases`;
* ``quadswitch analyze`` (its options and ``analyze_main``) is :mod:`quadswitch_jax.cli.analyze`.
"""

from quadswitch_jax.analysis.jacobian import Linearization, Mode, StateLayout, linearize, modes, state_layout
from quadswitch_jax.analysis.stability import (
    DEFAULT_DT_BOUNDS,
    SimulatedEdge,
    StabilityEdge,
    power_radius,
    search_edge,
    simulated_edge,
    spectral_radius,
    stability_edge,
)
from quadswitch_jax.analysis.report import (
    DesignReport,
    PhaseReport,
    design_report,
    save_figures,
)
from quadswitch_jax.analysis.trim import (
    ADAPTIVE_OPTIONS,
    DISTURBANCE_OPTIONS,
    Trim,
    frozen_scenario,
    settle_run,
    trim_point,
)
from quadswitch_jax.analysis.warning import stability_warning, visited_phases

__all__ = [
    "ADAPTIVE_OPTIONS", "DEFAULT_DT_BOUNDS", "DISTURBANCE_OPTIONS", "DesignReport", "Linearization", "Mode",
    "PhaseReport", "SimulatedEdge", "StabilityEdge", "StateLayout", "Trim", "design_report", "frozen_scenario",
    "linearize", "modes", "power_radius", "save_figures", "search_edge", "settle_run", "simulated_edge",
    "spectral_radius", "stability_edge", "stability_warning", "state_layout", "trim_point", "visited_phases",
]
