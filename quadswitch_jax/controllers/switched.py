"""The paper's robust adaptive law as a controller: (4), (5), (8) with the adaptive laws (9) for the
controller's subsystem sigma (``switched_adaptive``), or for subsystem 1 throughout (``single_mode_adaptive``).

The law itself is :mod:`quadswitch_jax.controllers.law`, the adaptive laws :mod:`quadswitch_jax.controllers.adaptive`."""

from __future__ import annotations

from quadswitch_jax.controllers.adaptive import adaptive_rates, adaptive_update
from quadswitch_jax.controllers.base import Controller, ControlOutput, Measurement
from quadswitch_jax.controllers.law import control_law


def _adaptive_init(scenario):
    return scenario.adaptive_init


def _adaptive_step(state, m: Measurement, scenario, derived, sigma, dt):
    """(5a) with (8), then (9) advanced exactly over the held step (``adaptive.adaptive_update``)."""
    gains = scenario.gains
    terms = control_law(m.error, m.error_rate, m.qdd_desired, m.accel, gains, derived.blocks, state, sigma)
    new = adaptive_update(state, sigma, terms.r_norm, terms.regressor, gains, derived.varrho_sigma, dt,
                          derived.theta_blend)
    return ControlOutput(terms.tau, terms.r_norm, terms.rho, terms.regressor[1]), new


def _adaptive_rates(state, m: Measurement, scenario, derived, sigma):
    """(5a) with (8) and the rates of (9a)-(9d): the continuous-time reading of the paper."""
    gains = scenario.gains
    terms = control_law(m.error, m.error_rate, m.qdd_desired, m.accel, gains, derived.blocks, state, sigma)
    rates = adaptive_rates(state, sigma, terms.r_norm, terms.regressor, gains, derived.varrho_sigma)
    return ControlOutput(terms.tau, terms.r_norm, terms.rho, terms.regressor[1]), rates


def _adaptive_static_error(scenario, plant_mode, controller_mode):
    """(5a) with rho ~ 0: e_z* = -m g / (D_z K1_z) (docs/model.md, steady error)."""
    v, g = scenario.vehicle, scenario.gains
    return -v.mass[plant_mode] * v.gravity / (g.d[controller_mode, 0] * g.k1[controller_mode, 0])


def _no_checks(scenario, config):
    """The core's validation covers the adaptive law's parameters (gains, (9e), (9f))."""
    del scenario, config


TUNABLE = ("k1", "k2", "q", "d", "alpha", "boundary_layer")
"""Gain leaves of the adaptive law the tuner can move (eps, eps_bar and kappa_fraction stay fixed)."""

TUNED_BY_DEFAULT = ("k1", "k2", "d", "alpha")
"""The default for the adaptive law: K1, K2 per subsystem, D and alpha."""

SWITCHED_ADAPTIVE = Controller("switched_adaptive", _adaptive_init, _adaptive_step, True, _adaptive_static_error,
                               gains_group="gains", adaptive=True, feeds_back_accel=True, validate=_no_checks,
                               tunable=TUNABLE, tuned_by_default=TUNED_BY_DEFAULT, rates=_adaptive_rates)
SINGLE_MODE_ADAPTIVE = Controller("single_mode_adaptive", _adaptive_init, _adaptive_step, False, _adaptive_static_error,
                                  gains_group="gains", adaptive=True, feeds_back_accel=True, validate=_no_checks,
                                  tunable=TUNABLE, tuned_by_default=TUNED_BY_DEFAULT, rates=_adaptive_rates)
