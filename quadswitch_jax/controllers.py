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
``pd``
    Fixed-gain inverse-dynamics PD with the nominal (phase-1) mass and inertia of (A1): the
    commanded acceleration v = q_d'' - Kp e - Kd e' is inverted through the nominal model,
    T = m_1 (v_z + g) / max(cos phi cos theta, 0.1), tau_phi = (Ixx_1 v_phi + (Izz_1 - Iyy_1) theta' psi') / l, ...
    With a heavier payload its steady height error is e_z = g (1 - m / m_1) / Kp_z. It does not feed
    back the measured q''.
``pid``
    PID on z and attitude with gravity feed-forward and no model inversion: u = -Kp e - Ki int(e) - Kd e',
    T = m_1 (g + u_z), tau_phi = Ixx_1 u_phi / l, tau_theta = Iyy_1 u_theta / l, tau_psi = Izz_1 u_psi;
    int(e) by forward Euler, clamped to +-``integral_limit`` (anti-windup). No steady error under a
    constant payload within the integral's authority, |g (m / m_1 - 1)| <= Ki_z * limit_z; beyond it
    e_z = -sign(u*) (|u*| - Ki_z limit_z) / Kp_z with u* = g (m / m_1 - 1). It does not feed back q''.

The baselines read ``scenario.baseline`` (:class:`~quadswitch_jax.params.BaselineGains`: gains and
the fixed nominal body m_1, I_1 they assume); the adaptive ones ``scenario.gains`` and ``scenario.adaptive_init``.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from quadswitch_jax.adaptive import adaptive_update
from quadswitch_jax.controller import control_law
from quadswitch_jax.fastmath import sincos, stack
from quadswitch_jax.linalg import safe_norm


class Measurement(NamedTuple):
    """What the controller sees at t_k (after the sensor model), all ``(4,)`` over q = (z, phi, theta, psi).

    Attributes:
        q: measured q.
        q_dot: measured q'.
        error: e = q - q_d (measured q, the reference of the inner loop).
        error_rate: e' = q' - q_d'.
        qdd_desired: q_d''.
        accel: measured q'' (Assumption 1, Remark 4), possibly delayed, biased and noisy.
    """

    q: jax.Array
    q_dot: jax.Array
    error: jax.Array
    error_rate: jax.Array
    qdd_desired: jax.Array
    accel: jax.Array


class ControlOutput(NamedTuple):
    """One evaluation of a law: the command and what observers record about it.

    Attributes:
        tau: ``(4,)`` commanded (T, tau_phi, tau_theta, tau_psi), held over the control period.
        r_norm: ``()`` ||r_sigma|| of (4) (0 for the baselines).
        rho: ``()`` rho_sigma of (8) (0 for the baselines).
        xi_norm: ``()`` ||xi|| = ||(e, e')|| of the measured error.
    """

    tau: jax.Array
    r_norm: jax.Array
    rho: jax.Array
    xi_norm: jax.Array


class Controller(NamedTuple):
    """A controller as a pure ``(init, step)`` pair (see the module docstring).

    Attributes:
        name: the ``SimConfig.controller`` name.
        init: ``scenario -> state``.
        step: ``(state, measurement, scenario, derived, sigma, dt) -> (ControlOutput, state)``.
        switched: True when the law follows the controller's switching signal; False when it
            always uses subsystem 1 (``sigma`` is then 0 for it and in the recorded modes).
        static_error: ``(scenario, plant_mode, controller_mode) -> e_z*``, the height error the law
            settles to under a constant payload (what sweeps measure re-settling around).
    """

    name: str
    init: Callable[[Any], Any]
    step: Callable[..., tuple[ControlOutput, Any]]
    switched: bool
    static_error: Callable[..., jax.Array]


class PIDState(NamedTuple):
    """State of the PID baseline: ``integral`` ``(4,)``, the clamped running integral of e."""

    integral: jax.Array


def _adaptive_init(scenario):
    return scenario.adaptive_init


def _adaptive_step(state, m: Measurement, scenario, derived, sigma, dt):
    """(5a) with (8), then (9) advanced exactly over the held step (``adaptive.adaptive_update``)."""
    gains = scenario.gains
    terms = control_law(m.error, m.error_rate, m.qdd_desired, m.accel, gains, derived.blocks, state, sigma)
    new = adaptive_update(state, sigma, terms.r_norm, terms.regressor, gains, derived.varrho_sigma, dt,
                          derived.theta_blend)
    return ControlOutput(terms.tau, terms.r_norm, terms.rho, terms.regressor[1]), new


def _nominal(scenario):
    """The body the baselines were designed for: m_1, (Ixx_1, Iyy_1, Izz_1) of ``scenario.baseline`` (the
    paper's phase 1 by default; not the variant's true body), and the vehicle's l, g."""
    b, v = scenario.baseline, scenario.vehicle
    return b.nominal_mass, b.nominal_inertia, v.arm, v.gravity


def _zero_info(tau, m: Measurement):
    zero = jnp.zeros((), tau.dtype)
    return ControlOutput(tau, zero, zero, xi_norm(m.error, m.error_rate))


TILT_FLOOR = 0.1
"""Lower bound on cos(phi) cos(theta) in the PD's thrust (its tilt compensation saturates there)."""


def inverse_dynamics(v, q, q_dot, scenario):
    """tau that gives q'' = v on the nominal phase-1 body of (A1) (no disturbance)."""
    mass, inertia, arm, gravity = _nominal(scenario)
    ixx, iyy, izz = inertia[0], inertia[1], inertia[2]
    phi, theta = q[1], q[2]
    p, t, y = q_dot[1], q_dot[2], q_dot[3]
    # the tilt compensation is capped at 1 / TILT_FLOOR (about 84 deg of tilt): T stays finite and positive
    (_, cf), (_, ct) = sincos(phi), sincos(theta)
    thrust = mass * (v[0] + gravity) / jnp.maximum(cf * ct, TILT_FLOOR)
    tau_phi = (ixx * v[1] + (izz - iyy) * t * y) / arm
    tau_theta = (iyy * v[2] + (ixx - izz) * p * y) / arm
    tau_psi = izz * v[3] + (iyy - ixx) * p * t
    return stack([thrust, tau_phi, tau_theta, tau_psi])


def _pd_init(scenario):
    del scenario
    return ()


def _pd_step(state, m: Measurement, scenario, derived, sigma, dt):
    del derived, sigma, dt
    b = scenario.baseline
    v = m.qdd_desired - b.kp * m.error - b.kd * m.error_rate
    return _zero_info(inverse_dynamics(v, m.q, m.q_dot, scenario), m), state


def _pid_init(scenario):
    return PIDState(jnp.zeros_like(scenario.baseline.kp))


def _pid_step(state: PIDState, m: Measurement, scenario, derived, sigma, dt):
    del derived, sigma
    b = scenario.baseline
    mass, inertia, arm, gravity = _nominal(scenario)
    u = -b.kp * m.error - b.ki * state.integral - b.kd * m.error_rate
    tau = stack([mass * (gravity + u[0]), inertia[0] * u[1] / arm, inertia[1] * u[2] / arm, inertia[2] * u[3]])
    integral = jnp.clip(state.integral + m.error * dt, -b.integral_limit, b.integral_limit)
    return _zero_info(tau, m), PIDState(integral)


def _adaptive_static_error(scenario, plant_mode, controller_mode):
    """(5a) with rho ~ 0: e_z* = -m g / (D_z K1_z) (PAPER_NOTES)."""
    v, g = scenario.vehicle, scenario.gains
    return -v.mass[plant_mode] * v.gravity / (g.d[controller_mode, 0] * g.k1[controller_mode, 0])


def _pd_static_error(scenario, plant_mode, controller_mode):
    """Inverse dynamics on the nominal model m_1: e_z* = g (1 - m / m_1) / Kp_z."""
    del controller_mode
    v, b = scenario.vehicle, scenario.baseline
    return v.gravity * (1.0 - v.mass[plant_mode] / b.nominal_mass) / b.kp[0]


def _pid_static_error(scenario, plant_mode, controller_mode):
    """0 while the clamped integral can supply u* = g (m / m_1 - 1), i.e. |u*| <= Ki_z L_z, and
    -sign(u*) (|u*| - Ki_z L_z) / Kp_z beyond (L_z the integral limit)."""
    del controller_mode
    v, b = scenario.vehicle, scenario.baseline
    u = v.gravity * (v.mass[plant_mode] / b.nominal_mass - 1.0)
    return -jnp.sign(u) * jnp.maximum(jnp.abs(u) - b.ki[0] * b.integral_limit[0], 0.0) / b.kp[0]


CONTROLLERS = {
    "switched_adaptive": Controller("switched_adaptive", _adaptive_init, _adaptive_step, True, _adaptive_static_error),
    "single_mode_adaptive": Controller("single_mode_adaptive", _adaptive_init, _adaptive_step, False, _adaptive_static_error),
    "pd": Controller("pd", _pd_init, _pd_step, False, _pd_static_error),
    "pid": Controller("pid", _pid_init, _pid_step, False, _pid_static_error),
}


def xi_norm(error, error_rate):
    """||xi|| = ||(e, e')||."""
    return safe_norm(jnp.concatenate([error, error_rate]))
