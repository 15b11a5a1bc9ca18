"""The interface every plant implements: what it is given (:class:`RigidBody`, the constants of the active
payload phase, from :func:`phase_body`) and the record the registry keeps of it (:class:`Plant`).

A plant is the simulated truth over :class:`~quadswitch_jax.core.state.PlantState` (position, Euler angles
and their rates). Adding one: a module with its two functions and ``PLANT = Plant(rhs, actuated_acceleration)``,
plus one line in :data:`quadswitch_jax.registry.PLANTS` (or ``PLANTS.register(name, plant)`` from user code).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax


class RigidBody(NamedTuple):
    """Constants of the active payload phase (scalars)."""

    mass: jax.Array
    ixx: jax.Array
    iyy: jax.Array
    izz: jax.Array
    arm: jax.Array
    gravity: jax.Array


def phase_body(vehicle, phase) -> RigidBody:
    """The rigid body of payload phase ``phase`` (0-based) from stacked ``VehicleParams``."""
    inertia = vehicle.inertia[phase]
    return RigidBody(vehicle.mass[phase], inertia[0], inertia[1], inertia[2], vehicle.arm, vehicle.gravity)


class Plant(NamedTuple):
    """A plant as two pure functions of the plant state, the commanded wrench and the phase's body.

    Attributes:
        rhs: ``(state, tau, body, d) -> state_dot``: the derivative of the ``PlantState`` under the
            applied tau = (T, tau_phi, tau_theta, tau_psi), the :class:`RigidBody` of the payload phase and
            the disturbance d of (1) (``(4,)``, on z and the three attitudes).
        actuated_acceleration: ``(state, tau, body, d) -> (4,)``: q'' = (z'', phi'', theta'', psi''), what
            the controller measures (Remark 4).
    """

    rhs: Callable[..., object]
    actuated_acceleration: Callable[..., jax.Array]
