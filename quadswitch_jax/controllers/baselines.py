"""Baseline controllers (``SimConfig.controller``), each a pure ``(init, step)`` pair:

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

The baselines read ``scenario.baseline`` (:class:`~quadswitch_jax.sim.params.BaselineGains`: gains and
the fixed nominal body m_1, I_1 they assume); the adaptive ones ``scenario.gains`` and ``scenario.adaptive_init``.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.controllers.base import (
    Controller,
    ControlOutput,
    Measurement,
    xi_norm,
)
from quadswitch_jax.core.checks import check_positive, check_shape, leaf, pytree_dataclass
from quadswitch_jax.core.fastmath import sincos, stack


@pytree_dataclass
class BaselineGains:
    """Design of the baseline controllers (``SimConfig.controller`` = ``"pd"`` or ``"pid"``): gains in
    acceleration units per actuated coordinate q = (z, phi, theta, psi), and the nominal body they were
    designed for (fixed: sweeps that perturb the vehicle leave it alone). Defaults: the PD part of the
    paper's phase-1 design (K1 = 120, K2 = 100), a small integral gain, and the paper's phase-1 body.

    Attributes:
        kp: ``(4,)`` 1/s^2, proportional gain.
        kd: ``(4,)`` 1/s, derivative gain.
        ki: ``(4,)`` 1/s^3, integral gain (PID only).
        integral_limit: ``(4,)`` anti-windup clamp on |integral of e| (m s for z, rad s for angles), > 0:
            the integral's authority is ki * integral_limit (5 m/s^2 on z by default, so the PID removes
            the static error of payloads within 0.49-1.51 x the nominal mass).
        nominal_mass: ``()`` kg, the mass the baselines assume (paper phase 1: 1.5).
        nominal_inertia: ``(3,)`` kg m^2, the (Ixx, Iyy, Izz) they assume (paper phase 1).
    """

    kp: jax.Array = dataclasses.field(default_factory=lambda: leaf(np.full(4, 120.0)))
    kd: jax.Array = dataclasses.field(default_factory=lambda: leaf(np.full(4, 100.0)))
    ki: jax.Array = dataclasses.field(default_factory=lambda: leaf(np.full(4, 50.0)))
    integral_limit: jax.Array = dataclasses.field(default_factory=lambda: leaf([0.1, 0.01, 0.01, 0.01]))
    nominal_mass: jax.Array = dataclasses.field(default_factory=lambda: leaf(1.5))
    nominal_inertia: jax.Array = dataclasses.field(default_factory=lambda: leaf([1.69e-5, 1.69e-5, 3.38e-5]))



class PIDState(NamedTuple):
    """State of the PID baseline: ``integral`` ``(4,)``, the clamped running integral of e."""

    integral: jax.Array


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


def validate_baseline(scenario, config) -> None:
    """Positive gains (ki >= 0), integral limits and nominal body of ``scenario.baseline``."""
    del config
    b = scenario.baseline
    check_positive("baseline.kp", check_shape("baseline.kp", b.kp, (4,)))
    check_positive("baseline.kd", check_shape("baseline.kd", b.kd, (4,)))
    ki = check_shape("baseline.ki", b.ki, (4,))
    if not np.all(ki >= 0):
        raise ValueError(f"baseline.ki must be >= 0; got {ki}")
    check_positive("baseline.integral_limit", check_shape("baseline.integral_limit", b.integral_limit, (4,)))
    check_positive("baseline.nominal_mass (kg)", check_shape("baseline.nominal_mass", b.nominal_mass, ()))
    check_positive("baseline.nominal_inertia (kg m^2)", check_shape("baseline.nominal_inertia", b.nominal_inertia, (3,)))


def _pid_trim_state(scenario, sigma: int, static_error) -> PIDState:
    """The PID integral at the hover trim of phase ``sigma``: u_z = -Kp e_z* - Ki I_z must equal
    u* = g (m / m_1 - 1), clamped to the integral limit."""
    v, b = scenario.vehicle, scenario.baseline
    u_star = v.gravity * (v.mass[sigma] / b.nominal_mass - 1.0)
    ki = b.ki[0]
    safe = jnp.where(ki > 0, ki, 1.0)
    i_z = jnp.where(ki > 0, -(u_star + b.kp[0] * static_error[0]) / safe, 0.0)
    i_z = jnp.clip(i_z, -b.integral_limit[0], b.integral_limit[0])
    return PIDState(jnp.zeros_like(b.kp).at[0].set(i_z))


TUNABLE = ("kp", "kd", "ki")
"""Gain leaves of the PD/PID baselines the tuner can move (all > 0, by exp; the nominal body stays)."""

PD = Controller("pd", _pd_init, _pd_step, False, _pd_static_error,
                gains_group="baseline", adaptive=False, feeds_back_accel=False, validate=validate_baseline,
                tunable=TUNABLE, tuned_by_default=("kp", "kd"))
PID = Controller("pid", _pid_init, _pid_step, False, _pid_static_error,
                 gains_group="baseline", adaptive=False, feeds_back_accel=False, validate=validate_baseline,
                 tunable=TUNABLE, tuned_by_default=("kp", "kd", "ki"), trim_state=_pid_trim_state)
