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
        controller: the controller's own state (:mod:`quadswitch_jax.controllers`): the
            ``AdaptiveState`` of all subsystems for the adaptive controllers, ``PIDState`` for the
            PID, ``()`` for the PD.
        accel_meas: ``(4,)`` true q'' = (z'', phi'', theta'', psi'') at the end of the last step (the
            ideal measurement fed to (8), (9b), (9c) at this step).
        control: ``(4,)`` tau = (T, tau_phi, tau_theta, tau_psi) applied at the end of the last step.
        step: ``()`` int32 step count k; time is ``k * dt`` (never an accumulated float sum).
        diverged: ``()`` bool; once set the variant is frozen at its last good state.
        accel_history: ``(accel_delay, 4)`` true q'' of the steps before (oldest first), the delay line
            of ``SimConfig.accel_delay``.
        rotor_thrust: ``(4,)`` N, rotor thrusts (``actuation = "rotors"``; hover of the first phase otherwise).
    """

    plant: PlantState
    controller: object
    accel_meas: jax.Array
    control: jax.Array
    step: jax.Array
    diverged: jax.Array
    accel_history: jax.Array
    rotor_thrust: jax.Array

    @property
    def adaptive(self) -> AdaptiveState | None:
        """The adaptive gains when the controller is adaptive, else None."""
        return self.controller if isinstance(self.controller, AdaptiveState) else None


def actuated(plant: PlantState) -> tuple[jax.Array, jax.Array]:
    """q = (z, phi, theta, psi) and q' from the plant state."""
    q = jnp.concatenate([plant.position[2:], plant.euler])
    q_dot = jnp.concatenate([plant.velocity[2:], plant.euler_rates])
    return q, q_dot


def init_state(initial: PlantState, controller_state, accel_delay: int = 0, rotor_thrust=None) -> ClosedLoopState:
    """Closed-loop state at t = 0: measured acceleration, its delay line and held control start at zero.

    Args:
        initial: plant state at t = 0.
        controller_state: the controller's initial state (``scenario.adaptive_init`` for the adaptive ones).
        accel_delay: length of the q'' delay line (``SimConfig.accel_delay``).
        rotor_thrust: ``(4,)`` initial rotor thrusts (default zeros).
    """
    dtype = jnp.asarray(initial.position).dtype
    return ClosedLoopState(
        plant=initial,
        controller=controller_state,
        accel_meas=jnp.zeros(4, dtype),
        control=jnp.zeros(4, dtype),
        step=jnp.zeros((), jnp.int32),
        diverged=jnp.zeros((), bool),
        accel_history=jnp.zeros((accel_delay, 4), dtype),
        rotor_thrust=jnp.zeros(4, dtype) if rotor_thrust is None else jnp.asarray(rotor_thrust, dtype),
    )
