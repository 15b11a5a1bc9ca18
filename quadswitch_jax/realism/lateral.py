"""Lateral station-keeping (``SimConfig.lateral = True``): an outer loop for the x, y the paper leaves free.

The collocated design tracks (z, phi, theta, psi) only; x and y drift. The outer loop is a PD on the
horizontal position error, a = -Kp (p_xy - p_d) - Kd v_xy, expressed in the yaw frame and turned into
the tilt that gives it when the height loop holds T cos(phi) cos(theta) = m g (from the thrust
direction of (A1a)):

    a_forward = g tan(theta),   a_left = -g tan(phi) / cos(theta),

so theta_d = atan(a_forward / g), phi_d = atan(-a_left cos(theta_d) / g), each clipped to
+-``max_tilt``. The references are held over the control step (phi_d' = phi_d'' = 0, as a
cascade with a faster inner loop treats them); the paper's law then tracks them as its phi_d, theta_d.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.core.checks import (
    check_positive,
    check_shape,
    leaf,
    pytree_dataclass,
    require,
    zeros,
)
from quadswitch_jax.core.fastmath import sincos, stack
from quadswitch_jax.core.state import PlantState


@pytree_dataclass
class LateralParams:
    """Outer loop for lateral station-keeping (``SimConfig.lateral = True``): a PD on (x, y) gives a
    desired horizontal acceleration, turned into roll/pitch references (bounded tilt) for the inner loop.

    Attributes:
        position_ref: ``(2,)`` m, (x_d, y_d) to hold.
        kp: ``(2,)`` 1/s^2.
        kd: ``(2,)`` 1/s.
        max_tilt: ``()`` rad, bound on the commanded |phi_d|, |theta_d|, in (0, pi/2).
    """

    position_ref: jax.Array = dataclasses.field(default_factory=zeros(2))
    kp: jax.Array = dataclasses.field(default_factory=lambda: leaf(np.full(2, 0.02)))
    kd: jax.Array = dataclasses.field(default_factory=lambda: leaf(np.full(2, 0.2)))
    max_tilt: jax.Array = dataclasses.field(default_factory=lambda: leaf(0.2))



def validate_lateral(lat: LateralParams) -> None:
    """Positive gains and a tilt bound in (0, pi/2) (checked when ``SimConfig.lateral`` is on)."""
    check_shape("lateral.position_ref", lat.position_ref, (2,))
    check_positive("lateral.kp", check_shape("lateral.kp", lat.kp, (2,)))
    check_positive("lateral.kd", check_shape("lateral.kd", lat.kd, (2,)))
    tilt = check_shape("lateral.max_tilt", lat.max_tilt, ())
    require((tilt > 0) & (tilt < np.pi / 2), lambda: f"lateral.max_tilt must lie in (0, pi/2) rad; got {tilt}")



def tilt_reference(measured: PlantState, lateral: LateralParams, gravity) -> jax.Array:
    """``(2,)`` (phi_d, theta_d) in rad from the measured position, velocity and yaw."""
    accel = -lateral.kp * (measured.position[:2] - lateral.position_ref) - lateral.kd * measured.velocity[:2]
    psi = measured.euler[2]
    s, c = sincos(psi)
    forward = c * accel[0] + s * accel[1]
    left = -s * accel[0] + c * accel[1]
    theta_d = jnp.clip(jnp.arctan2(forward, gravity), -lateral.max_tilt, lateral.max_tilt)
    phi_d = jnp.clip(jnp.arctan2(-left * jnp.cos(theta_d), gravity), -lateral.max_tilt, lateral.max_tilt)
    return stack([phi_d, theta_d])


def with_tilt(q_d, qd_d, qdd_d, tilt):
    """The inner loop's reference with (phi_d, theta_d) from the outer loop, held (zero rate and acceleration)."""
    zeros = jnp.zeros_like(tilt)
    return q_d.at[1:3].set(tilt), qd_d.at[1:3].set(zeros), qdd_d.at[1:3].set(zeros)
