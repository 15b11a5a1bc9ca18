"""A toy controller, added the way docs/architecture.md says a new one is: this one module (its gains group,
its state, its ``(init, step)`` pair and its record) plus one registry line
(``CONTROLLERS.register("toy", TOY)``, in tests/test_extension.py).

The law: PD on q = (z, phi, theta, psi) with gravity feed-forward on the body of the controller's subsystem
sigma and an integral of e_z, u = q_d'' - Kp e - Kd e' - (Ki int e_z, 0, 0, 0), T = m_sigma (g + u_z),
tau_phi = Ixx_sigma u_phi / l, tau_theta = Iyy_sigma u_theta / l, tau_psi = Izz_sigma u_psi. The integral
removes the height error of a payload the controller does not know of, so e_z* = 0."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from quadswitch_jax.controllers import Controller, ControlOutput, Measurement, xi_norm
from quadswitch_jax.core.checks import check_positive, check_shape, pytree_dataclass
from quadswitch_jax.sim.params import parameter_group


@pytree_dataclass
class ToyGains:
    """The toy's own parameter group (``Scenario.custom["toy"]``): ``kp``, ``kd`` ``(4,)``, ``ki`` ``()``."""

    kp: jax.Array = dataclasses.field(default_factory=lambda: jnp.full(4, 100.0))
    kd: jax.Array = dataclasses.field(default_factory=lambda: jnp.full(4, 40.0))
    ki: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(20.0))


class ToyState(NamedTuple):
    """The toy's own state: the running integral of e_z (m s)."""

    integral_z: jax.Array


def _init(scenario):
    return ToyState(jnp.zeros((), jnp.asarray(scenario.vehicle.mass).dtype))


def _step(state: ToyState, m: Measurement, scenario, derived, sigma, dt):
    del derived
    g, v = parameter_group(scenario, "toy"), scenario.vehicle
    u = m.qdd_desired - g.kp * m.error - g.kd * m.error_rate
    u = u.at[0].add(-g.ki * state.integral_z)
    mass, inertia = v.mass[sigma], v.inertia[sigma]
    tau = jnp.stack([mass * (v.gravity + u[0]), inertia[0] * u[1] / v.arm, inertia[1] * u[2] / v.arm, inertia[2] * u[3]])
    zero = jnp.zeros((), tau.dtype)
    return ControlOutput(tau, zero, zero, xi_norm(m.error, m.error_rate)), ToyState(state.integral_z + m.error[0] * dt)


def _rates(state: ToyState, m: Measurement, scenario, derived, sigma):
    """The law at this instant and d/dt of its state (the integral's rate is e_z): the continuous timing."""
    out, _ = _step(state, m, scenario, derived, sigma, 0.0)
    return out, ToyState(m.error[0])


def _static_error(scenario, plant_mode, controller_mode):
    del plant_mode, controller_mode
    return jnp.zeros((), jnp.asarray(scenario.vehicle.mass).dtype)


def _validate(scenario, config):
    del config
    g = parameter_group(scenario, "toy")
    check_positive("toy.kp", check_shape("toy.kp", g.kp, (4,)))
    check_positive("toy.kd", check_shape("toy.kd", g.kd, (4,)))
    check_positive("toy.ki", check_shape("toy.ki", g.ki, ()))


TOY = Controller("toy", _init, _step, True, _static_error, gains_group="toy", adaptive=False, feeds_back_accel=False,
                 validate=_validate, tunable=("kp", "kd", "ki"), tuned_by_default=("kp", "kd"), gains_type=ToyGains,
                 rates=_rates)
