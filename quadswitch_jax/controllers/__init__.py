"""Controllers under one interface: a pure ``(init, step)`` pair over the closed loop's state and params.

``init(scenario) -> state`` gives the controller's own state at t = 0; ``step(state, measurement,
scenario, derived, sigma, dt) -> (ControlOutput, state)`` evaluates the law once per control period
(zero-order hold) and advances the state over it. The rollout, sweeps, tuning and plots take any
of them by name (``SimConfig.controller``):

``switched_adaptive``
    The paper's law (4), (5), (8) with the adaptive laws (9) for the subsystem sigma of the
    controller's switching signal.
``single_mode_adaptive``
    The same robust adaptive law with one mode: subsystem 1's gains (K1, K2, Q, D, alpha, ...) and
    subsystem 1's adaptive gains throughout, whatever the plant does (what switching buys).
``pd``, ``pid``
    The baselines of :mod:`quadswitch_jax.controllers.baselines`.

The registry :data:`CONTROLLERS` maps each name to its :class:`~quadswitch_jax.controllers.base.Controller`
record; option lists (CLI choices, validation) come from it. Adding a controller: write its ``(init, step)``
pair and record in a module here and add one line to :data:`quadswitch_jax.registry.CONTROLLERS`.
"""

from quadswitch_jax.controllers.base import (
           Controller,
           ControlOutput,
           Measurement,
           xi_norm,
)
from quadswitch_jax.controllers.baselines import (
           PD,
           PID,
           TILT_FLOOR,
           BaselineGains,
           PIDState,
           inverse_dynamics,
)
from quadswitch_jax.controllers.switched import SINGLE_MODE_ADAPTIVE, SWITCHED_ADAPTIVE
from quadswitch_jax.registry import CONTROLLERS  # name -> Controller; the default (the paper's) first

__all__ = ["CONTROLLERS", "BaselineGains", "Controller", "ControlOutput", "Measurement", "PIDState", "TILT_FLOOR",
           "inverse_dynamics", "xi_norm"]
