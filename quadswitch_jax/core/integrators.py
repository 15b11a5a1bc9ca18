"""Fixed-step explicit integrators over pytrees, generic in ``deriv(y, s)`` with s in [0, dt] the
time since the start of the step."""

from __future__ import annotations

from typing import Callable

import jax


def _axpy(y, a, k):
    return jax.tree.map(lambda yi, ki: yi + a * ki, y, k)


def euler(deriv: Callable, y, dt):
    """Forward Euler, order 1."""
    return _axpy(y, dt, deriv(y, 0.0))


def rk2(deriv: Callable, y, dt):
    """Heun's method (explicit trapezoid), order 2."""
    k1 = deriv(y, 0.0)
    k2 = deriv(_axpy(y, dt, k1), dt)
    return jax.tree.map(lambda yi, a, b: yi + 0.5 * dt * (a + b), y, k1, k2)


def rk4(deriv: Callable, y, dt):
    """Classical Runge-Kutta, order 4."""
    k1 = deriv(y, 0.0)
    k2 = deriv(_axpy(y, 0.5 * dt, k1), 0.5 * dt)
    k3 = deriv(_axpy(y, 0.5 * dt, k2), 0.5 * dt)
    k4 = deriv(_axpy(y, dt, k3), dt)
    return jax.tree.map(lambda yi, a, b, c, d: yi + dt / 6.0 * (a + 2.0 * b + 2.0 * c + d), y, k1, k2, k3, k4)


from quadswitch_jax.registry import INTEGRATORS  # noqa: E402, F401  (name -> integrator; the default first)
