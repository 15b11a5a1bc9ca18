"""Optional full rigid-body plant: Newton-Euler dynamics with ZYX Euler-angle kinematics.

A drop-in replacement for :func:`quadswitch_jax.plants.paper.plant_rhs` with the same state pytree
(``PlantState``: Euler angles eta = (phi, theta, psi) and their rates eta') and the same
signatures. The translational part (A1a) is unchanged. The difference is in the attitude:

* (A1b) of the paper treats the Euler-angle rates eta' as if they were the body angular
  velocity and writes Euler's equations directly in eta''.
* Here the body angular velocity is omega = W(eta) eta' (ZYX kinematics), Euler's equations
  I omega' = M - omega x I omega give omega', and eta'' = W^{-1} (omega' - W' eta').

At small angles and rates W ~ I and W' eta' is of second order, and omega x I omega has the
components ((Izz - Iyy) q r, (Ixx - Izz) r p, (Iyy - Ixx) p q), which are the (A1b) Coriolis
terms with (p, q, r) ~ (phi', theta', psi'). The two plants therefore agree to first order in
the angles, rates and torques; they differ at second order (products such as theta' psi' and
phi * tau_theta). W is singular at cos(theta) = 0 (gimbal lock), where eta'' is undefined.

Convention: ``plant.rotation_matrix`` R maps world vectors to body vectors, so
dR/dt = -[omega]x R, i.e. [omega]x = -(dR/dt) R^T = R (dR/dt)^T, with omega in the body frame.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from quadswitch_jax.core.fastmath import sincos, stack
from quadswitch_jax.core.state import PlantState
from quadswitch_jax.plants.base import Plant, RigidBody
from quadswitch_jax.plants.paper import (
    translational_acceleration,
    vertical_acceleration,
)


def euler_rate_matrix(euler) -> jax.Array:
    """W(eta) of omega = W eta' (ZYX angles, omega in the body frame)."""
    phi, theta = euler[0], euler[1]
    sf, cf = sincos(phi)
    st, ct = sincos(theta)
    one, zero = jnp.ones_like(phi), jnp.zeros_like(phi)
    return jnp.array(
        [
            [one, zero, -st],
            [zero, cf, ct * sf],
            [zero, -sf, ct * cf],
        ]
    )


def inverse_euler_rate_matrix(euler) -> jax.Array:
    """W(eta)^{-1} in closed form: eta' = W^{-1} omega. Singular at cos(theta) = 0."""
    phi, theta = euler[0], euler[1]
    sf, cf = sincos(phi)
    st, ct = sincos(theta)
    sec = 1.0 / ct
    tt = st * sec
    one, zero = jnp.ones_like(phi), jnp.zeros_like(phi)
    return jnp.array(
        [
            [one, sf * tt, cf * tt],
            [zero, cf, -sf],
            [zero, sf * sec, cf * sec],
        ]
    )


def body_rates(euler, euler_rates) -> jax.Array:
    """omega = (p, q, r) = W(eta) eta' in the body frame.

    p = phi' - psi' sin(theta), q = theta' cos(phi) + psi' cos(theta) sin(phi),
    r = -theta' sin(phi) + psi' cos(theta) cos(phi).
    """
    phi, theta = euler[0], euler[1]
    phi_d, theta_d, psi_d = euler_rates[0], euler_rates[1], euler_rates[2]
    sf, cf = sincos(phi)
    st, ct = sincos(theta)
    return stack([phi_d - psi_d * st, theta_d * cf + psi_d * ct * sf, -theta_d * sf + psi_d * ct * cf])


def _euler_rate_matrix_derivative_times_rates(euler, euler_rates) -> jax.Array:
    """W'(eta, eta') eta', the part of omega' = W eta'' + W' eta' not involving eta''."""
    phi, theta = euler[0], euler[1]
    phi_d, theta_d, psi_d = euler_rates[0], euler_rates[1], euler_rates[2]
    sf, cf = sincos(phi)
    st, ct = sincos(theta)
    return stack(
        [
            -ct * theta_d * psi_d,
            -sf * phi_d * theta_d + (cf * ct * phi_d - sf * st * theta_d) * psi_d,
            -cf * phi_d * theta_d - (sf * ct * phi_d + cf * st * theta_d) * psi_d,
        ]
    )


def euler_accelerations(euler, euler_rates, body_torque, inertia) -> jax.Array:
    """eta'' from Euler's equations: omega' = I^{-1}(M - omega x I omega), eta'' = W^{-1}(omega' - W' eta').

    Args:
        euler: ``(3,)`` (phi, theta, psi), ZYX.
        euler_rates: ``(3,)`` (phi', theta', psi').
        body_torque: ``(3,)`` M in the body frame, N m.
        inertia: ``(3,)`` principal moments (Ixx, Iyy, Izz), I = diag(inertia).

    Singular at cos(theta) = 0.
    """
    inertia = jnp.asarray(inertia)
    omega = body_rates(euler, euler_rates)
    omega_dot = (body_torque - jnp.cross(omega, inertia * omega)) / inertia
    return inverse_euler_rate_matrix(euler) @ (omega_dot - _euler_rate_matrix_derivative_times_rates(euler, euler_rates))


def body_torque(tau, body: RigidBody, d) -> jax.Array:
    """M = (l (tau_phi - d_phi), l (tau_theta - d_theta), tau_psi - d_psi) of (A1b)."""
    return stack([body.arm * (tau[1] - d[1]), body.arm * (tau[2] - d[2]), tau[3] - d[3]])


def _attitude_acceleration(state: PlantState, tau, body: RigidBody, d) -> jax.Array:
    inertia = stack([body.ixx, body.iyy, body.izz])
    return euler_accelerations(state.euler, state.euler_rates, body_torque(tau, body, d), inertia)


def rigid_body_rhs(state: PlantState, tau, body: RigidBody, d) -> PlantState:
    """Time derivative of the plant state: (A1a) unchanged, Newton-Euler attitude dynamics.

    Inputs as in :func:`quadswitch_jax.plants.paper.plant_rhs`: ``tau`` = (T, tau_phi, tau_theta, tau_psi)
    (tau_phi, tau_theta forces at the arm, tau_psi a torque), ``d`` the disturbance of (1).
    """
    return PlantState(
        position=state.velocity,
        euler=state.euler_rates,
        velocity=translational_acceleration(state.euler, tau, body, d),
        euler_rates=_attitude_acceleration(state, tau, body, d),
    )


def rigid_body_acceleration(state: PlantState, tau, body: RigidBody, d) -> jax.Array:
    """q'' = (z'', phi'', theta'', psi'') of the rigid-body plant (cf. ``plant.actuated_acceleration``)."""
    z_dd = vertical_acceleration(state.euler, tau, body, d)
    return jnp.concatenate([z_dd[None], _attitude_acceleration(state, tau, body, d)])


PLANT = Plant(rigid_body_rhs, rigid_body_acceleration)
"""The ``rigid_body`` entry of :data:`quadswitch_jax.registry.PLANTS`."""
