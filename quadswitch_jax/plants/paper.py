"""The 6-DOF quadrotor model (A1) with the disturbance of (1): the simulated truth."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from quadswitch_jax.core.fastmath import sincos, stack
from quadswitch_jax.core.state import PlantState
from quadswitch_jax.plants.base import Plant, RigidBody


def rotation_matrix(euler) -> jax.Array:
    """R of (A1) (world-to-body, ZYX Euler angles); R^T maps body vectors to the world frame."""
    phi, theta, psi = euler[0], euler[1], euler[2]
    sf, cf = sincos(phi)
    st, ct = sincos(theta)
    sp, cp = sincos(psi)
    return jnp.array(
        [
            [cp * ct, sp * ct, -st],
            [cp * st * sf - sp * cf, sp * st * sf + cp * cf, ct * sf],
            [cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf],
        ]
    )


def thrust_direction(euler) -> jax.Array:
    """R^T e3: the body z-axis in the world frame (third row of R)."""
    phi, theta, psi = euler[0], euler[1], euler[2]
    sf, cf = sincos(phi)
    st, ct = sincos(theta)
    sp, cp = sincos(psi)
    return stack([cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf])


def attitude_acceleration(euler_rates, tau, body: RigidBody, d) -> jax.Array:
    """(phi'', theta'', psi'') from (A1b) with the disturbance d of (1) on the left-hand side.

    (Ixx/l) phi'' + ((Izz - Iyy)/l) theta' psi' + d_phi = tau_phi, and likewise for theta, psi.
    """
    p, t, y = euler_rates[0], euler_rates[1], euler_rates[2]
    phi_dd = (body.arm * (tau[1] - d[1]) - (body.izz - body.iyy) * t * y) / body.ixx
    theta_dd = (body.arm * (tau[2] - d[2]) - (body.ixx - body.izz) * p * y) / body.iyy
    psi_dd = (tau[3] - d[3] - (body.iyy - body.ixx) * p * t) / body.izz
    return stack([phi_dd, theta_dd, psi_dd])


def translational_acceleration(euler, tau, body: RigidBody, d) -> jax.Array:
    """(x'', y'', z'') of (A1a): the thrust T - d_z along R^T e3 over the mass, minus gravity on z.

    Built with ``stack`` rather than ``.at[2].add``: the scatter moves vmap's batch axis and costs a
    transpose in every plant evaluation (~6 % of the RK4 step at batch 4096).
    """
    per_mass = (tau[0] - d[0]) / body.mass * thrust_direction(euler)
    return stack([per_mass[0], per_mass[1], per_mass[2] - body.gravity])


def plant_rhs(state: PlantState, tau, body: RigidBody, d) -> PlantState:
    """Time derivative of the plant state, (A1a) and (A1b).

    Args:
        state: plant state.
        tau: ``(4,)`` (T in N, tau_phi and tau_theta in N (forces at the arm), tau_psi in N m), (A3).
        body: constants of the active payload phase.
        d: ``(4,)`` disturbance of (1) in q-coordinates; d_z acts along the body z-axis against T.

    Returns:
        The derivative, as a ``PlantState`` (velocity, euler rates, acceleration, euler acceleration).
    """
    return PlantState(
        position=state.velocity,
        euler=state.euler_rates,
        velocity=translational_acceleration(state.euler, tau, body, d),
        euler_rates=attitude_acceleration(state.euler_rates, tau, body, d),
    )


def vertical_acceleration(euler, tau, body: RigidBody, d) -> jax.Array:
    """z'' of (A1a): the vertical part of the thrust (against d_z) over the mass, minus gravity."""
    (_, cf), (_, ct) = sincos(euler[0]), sincos(euler[1])
    return (tau[0] - d[0]) / body.mass * ct * cf - body.gravity


def actuated_acceleration(state: PlantState, tau, body: RigidBody, d) -> jax.Array:
    """q'' = (z'', phi'', theta'', psi'') of the plant, as an accelerometer/gyro pair would measure it."""
    z_dd = vertical_acceleration(state.euler, tau, body, d)
    return jnp.concatenate([z_dd[None], attitude_acceleration(state.euler_rates, tau, body, d)])


PLANT = Plant(plant_rhs, actuated_acceleration)
"""The ``paper`` entry of :data:`quadswitch_jax.registry.PLANTS`."""
