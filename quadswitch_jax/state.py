"""State pytrees of the closed loop (one variant; batch with ``jax.vmap``)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


def _pytree(cls):
    return jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))


@_pytree
class PlantState:
    """6-DOF plant state of (A1), world frame.

    Attributes:
        position: ``(3,)`` m, (x, y, z).
        euler: ``(3,)`` rad, (phi, theta, psi) = roll, pitch, yaw.
        velocity: ``(3,)`` m/s.
        euler_rates: ``(3,)`` rad/s, (phi', theta', psi').
    """

    position: jax.Array
    euler: jax.Array
    velocity: jax.Array
    euler_rates: jax.Array


@_pytree
class AdaptiveState:
    """Adaptive gains of (8), (9) for **every** subsystem (also used for their initial values (9f)).

    Attributes:
        theta_hat: ``(N, 4)`` theta_hat_{0..3, sigma}.
        zeta: ``(N,)`` zeta_sigma.
        gamma: ``(N,)`` gamma_sigma.
    """

    theta_hat: jax.Array
    zeta: jax.Array
    gamma: jax.Array


@_pytree
class ClosedLoopState:
    """Everything the closed loop carries from one step to the next.

    Attributes:
        plant: the plant state.
        adaptive: adaptive gains of all subsystems.
        accel_meas: ``(4,)`` measured q'' = (z'', phi'', theta'', psi'') fed to (8), (9b), (9c).
        control: ``(4,)`` tau = (T, tau_phi, tau_theta, tau_psi) held over the last step.
        step: ``()`` int32 step count k; time is ``k * dt`` (never an accumulated float sum).
        diverged: ``()`` bool; once set the variant is frozen at its last good state.
    """

    plant: PlantState
    adaptive: AdaptiveState
    accel_meas: jax.Array
    control: jax.Array
    step: jax.Array
    diverged: jax.Array


def actuated(plant: PlantState) -> tuple[jax.Array, jax.Array]:
    """q = (z, phi, theta, psi) and q' from the plant state."""
    q = jnp.concatenate([plant.position[2:], plant.euler])
    q_dot = jnp.concatenate([plant.velocity[2:], plant.euler_rates])
    return q, q_dot


def init_state(initial: PlantState, adaptive_init: AdaptiveState) -> ClosedLoopState:
    """Closed-loop state at t = 0: measured acceleration and held control start at zero."""
    dtype = jnp.asarray(initial.position).dtype
    return ClosedLoopState(
        plant=initial,
        adaptive=adaptive_init,
        accel_meas=jnp.zeros(4, dtype),
        control=jnp.zeros(4, dtype),
        step=jnp.zeros((), jnp.int32),
        diverged=jnp.zeros((), bool),
    )
