"""Actuator models: wrench limits, the rotor mixer, per-rotor saturation and the motor lag.

The control input everywhere is tau = (T, tau_phi, tau_theta, tau_psi): T in N, tau_phi and
tau_theta in N (forces at the arm, as in (A1b), where the torque is ``arm * tau_phi``), tau_psi in N m.

Mixer (+ configuration, rotor 1 on +x, 2 on +y, 3 on -x, 4 on -y; f_i the rotor thrusts in N,
c = ``ActuatorParams.yaw_coefficient`` the drag torque per newton of thrust, in m)::

    T         = f1 + f2 + f3 + f4
    tau_phi   = f2 - f4
    tau_theta = f3 - f1
    tau_psi   = c (f1 - f2 + f3 - f4)

so tau = A f with A = :func:`mixer_matrix`, inverted in closed form by :func:`unmix`.

Actuation options (``SimConfig.actuation``):

* ``"limits"`` -- :func:`clip_wrench`: T and each torque are clipped independently to their box.
* ``"rotors"`` -- :func:`rotor_command` unmixes tau to four rotor thrusts and saturates *each rotor*
  to [0, rotor_thrust_max]. A saturated command therefore changes the direction of the wrench, not
  only its size (e.g. a large roll command with full thrust loses some of both). The rotor thrusts
  then follow the command through a first-order lag, :func:`motor_response`, solved exactly over a
  control step with the command held: f(s) = f_cmd + (f(0) - f_cmd) exp(-s / tm). Each f(s) is a
  convex combination of f(0) and f_cmd, so rotor thrusts that start inside [0, rotor_thrust_max]
  stay inside it for all time, whatever the step.

All functions are pure ``jnp`` (no Python branching on values): jit, vmap and grad apply.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.core.checks import check_positive, check_shape, leaf, pytree_dataclass, require
from quadswitch_jax.core.fastmath import stack

from quadswitch_jax.registry import ACTUATIONS  # noqa: E402  (the option values, readable without JAX)


@pytree_dataclass
class ActuatorParams:
    """Actuator limits (``SimConfig.actuation = "limits"``) and the rotor model (``"rotors"``).

    Rotors in a + configuration: 1 on +x, 2 on +y, 3 on -x, 4 on -y; T = sum f_i, tau_phi = f2 - f4,
    tau_theta = f3 - f1 (forces at the arm, as in (A1b)), tau_psi = c (f1 - f2 + f3 - f4).
    The two models are separate: the box of ``"limits"`` admits wrenches four rotors cannot make (full
    thrust with full torque; |tau_psi| up to 0.5 N m where the rotors give at most c T).

    Attributes:
        thrust_min: ``()`` N, lower limit of T (``"limits"``), >= 0.
        thrust_max: ``()`` N, upper limit of T (``"limits"``), above the heaviest hover weight.
        torque_max: ``(3,)`` limits of |tau_phi|, |tau_theta| (N at the arm) and |tau_psi| (N m), > 0.
        rotor_thrust_max: ``()`` N, per-rotor thrust limit (``"rotors"``); 4 of them lift the heaviest phase.
        yaw_coefficient: ``()`` m, c: rotor drag torque per newton of thrust, > 0.
        motor_time_constant: ``()`` s, first-order lag of each rotor's thrust (0: no lag), >= 0.
    """

    thrust_min: jax.Array = dataclasses.field(default_factory=lambda: leaf(0.0))
    thrust_max: jax.Array = dataclasses.field(default_factory=lambda: leaf(40.0))
    torque_max: jax.Array = dataclasses.field(default_factory=lambda: leaf([5.0, 5.0, 0.5]))
    rotor_thrust_max: jax.Array = dataclasses.field(default_factory=lambda: leaf(10.0))
    yaw_coefficient: jax.Array = dataclasses.field(default_factory=lambda: leaf(0.016))
    motor_time_constant: jax.Array = dataclasses.field(default_factory=lambda: leaf(0.02))



def validate_actuator(a: ActuatorParams, actuation: str, weight) -> None:
    """Shapes and finiteness always; for the chosen ``actuation``, limits that can hold hover of the
    heaviest phase (``weight`` = max m g in N, a number or one per variant of a batch) and positive torque
    limits / yaw coefficient."""
    t_min = check_shape("actuator.thrust_min", a.thrust_min, ())
    t_max = check_shape("actuator.thrust_max", a.thrust_max, ())
    torque = check_shape("actuator.torque_max", a.torque_max, (3,))
    rotor = check_shape("actuator.rotor_thrust_max", a.rotor_thrust_max, ())
    c = check_shape("actuator.yaw_coefficient", a.yaw_coefficient, ())
    lag = check_shape("actuator.motor_time_constant", a.motor_time_constant, ())
    weight = np.asarray(weight, dtype=np.float64)
    w = float(np.max(weight))
    if actuation == "limits":
        require(t_min >= 0, lambda: f"actuator.thrust_min must be >= 0 (N); got {t_min}")
        require(t_max > weight, lambda: f"actuator.thrust_max must exceed the hover thrust of the heaviest phase, "
                                        f"max(m g) = {w:.4g} N; got {t_max}")
        require(t_min < weight, lambda: f"actuator.thrust_min must be below the hover thrust max(m g) = {w:.4g} N; got {t_min}")
        check_positive("actuator.torque_max (|tau_phi|, |tau_theta| in N, |tau_psi| in N m)", torque)
    if actuation == "rotors":
        require(4.0 * rotor > weight, lambda: f"actuator.rotor_thrust_max must let four rotors lift the heaviest phase: 4 x "
                                              f"rotor_thrust_max > max(m g) = {w:.4g} N; got {rotor}")
        check_positive("actuator.yaw_coefficient (m)", c)
        require(lag >= 0, lambda: f"actuator.motor_time_constant must be >= 0 (s); got {lag}")



def mixer_matrix(yaw_coefficient) -> jax.Array:
    """The ``(4, 4)`` matrix A with tau = A f (rows T, tau_phi, tau_theta, tau_psi; columns rotors 1..4)."""
    c = jnp.asarray(yaw_coefficient)
    one, zero = jnp.ones_like(c), jnp.zeros_like(c)
    return stack(
        [
            stack([one, one, one, one]),
            stack([zero, one, zero, -one]),
            stack([-one, zero, one, zero]),
            stack([c, -c, c, -c]),
        ]
    )


def mix(f, actuator) -> jax.Array:
    """The wrench tau ``(4,)`` produced by rotor thrusts f ``(4,)`` (N)."""
    c = actuator.yaw_coefficient
    f1, f2, f3, f4 = f[0], f[1], f[2], f[3]
    return stack([f1 + f2 + f3 + f4, f2 - f4, f3 - f1, c * (f1 - f2 + f3 - f4)])


def unmix(tau, actuator) -> jax.Array:
    """Rotor thrusts f = A^{-1} tau ``(4,)`` in closed form (unsaturated; may be negative)."""
    c = actuator.yaw_coefficient
    t, roll, pitch, yaw = tau[0], tau[1], tau[2], tau[3]
    base = t / 4.0
    yaw_part = yaw / (4.0 * c)
    return stack(
        [
            base - pitch / 2.0 + yaw_part,
            base + roll / 2.0 - yaw_part,
            base + pitch / 2.0 + yaw_part,
            base - roll / 2.0 - yaw_part,
        ]
    )


def clip_wrench(tau, actuator) -> jax.Array:
    """The ``"limits"`` actuation: T to [thrust_min, thrust_max], torque i to [-torque_max_i, torque_max_i]."""
    thrust = jnp.clip(tau[0], actuator.thrust_min, actuator.thrust_max)
    torque_max = actuator.torque_max
    torques = jnp.clip(tau[1:], -torque_max, torque_max)
    return jnp.concatenate([thrust[None], torques])


def rotor_command(tau, actuator) -> jax.Array:
    """Rotor thrust command ``(4,)``: :func:`unmix` of tau, each rotor clipped to [0, rotor_thrust_max]."""
    return jnp.clip(unmix(tau, actuator), 0.0, actuator.rotor_thrust_max)


def saturated(tau, actuator, actuation: str) -> jax.Array:
    """``()`` bool: the actuation cannot apply the commanded wrench tau as asked.

    ``"limits"``: :func:`clip_wrench` changes tau (some component outside its box); ``"rotors"``:
    :func:`rotor_command` clips some rotor of :func:`unmix` (tau) to [0, rotor_thrust_max]; ``"ideal"``:
    never. Defined by the clipping functions themselves, so the flag and the model cannot disagree. The
    motor lag is not saturation (it delays, it does not clip).
    """
    if actuation == "limits":
        return jnp.any(clip_wrench(tau, actuator) != tau)
    if actuation == "rotors":
        return jnp.any(rotor_command(tau, actuator) != unmix(tau, actuator))
    return jnp.zeros((), bool)


def motor_response(f_now, f_command, actuator, s) -> jax.Array:
    """Rotor thrusts at time s into an interval with the command held, from f' = (f_command - f) / tm.

    Exact: w f_now + (1 - w) f_command with w = exp(-s / tm), so s = 0 gives f_now exactly (tm > 0).
    A time constant tm = 0 (no lag) gives f_command exactly for every s >= 0 -- the command is
    applied at once, also at s = 0 -- with finite value and gradient. The result is kept inside
    [min, max] of (f_now, f_command) elementwise also under rounding (a last-ulp excursion is
    snapped back), so thrusts inside [0, rotor_thrust_max] never leave it.
    """
    tm = actuator.motor_time_constant
    lagged = tm > 0
    safe_tm = jnp.where(lagged, tm, 1.0)
    w = jnp.where(lagged, jnp.exp(-s / safe_tm), 0.0)
    f = w * f_now + (1.0 - w) * f_command
    lo, hi = jnp.minimum(f_now, f_command), jnp.maximum(f_now, f_command)
    return jnp.where(f < lo, lo, jnp.where(f > hi, hi, f))
