"""The switched robust controller: filtered error (4), control law (5a), boundary layer (5b), gain (8)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from quadswitch_jax.core.fastmath import stack
from quadswitch_jax.core.linalg import LyapunovBlocks, safe_norm


class ControlTerms(NamedTuple):
    """Intermediate quantities of one evaluation of the law, reused by the adaptive laws (9).

    Attributes:
        tau: ``(4,)`` control input of (5a).
        r_norm: ``()`` ||r_sigma|| of (4).
        regressor: ``(4,)`` Y = (1, ||xi||, ||xi||^2, ||q''||) of (7), (8).
        rho: ``()`` rho_sigma of (8).
    """

    tau: jax.Array
    r_norm: jax.Array
    regressor: jax.Array
    rho: jax.Array


def filtered_error(e, e_dot, blocks: LyapunovBlocks, sigma):
    """r_sigma = B^T P_sigma xi (4): per coordinate p12_i e_i + p22_i e'_i (P is 2x2-block diagonal)."""
    return blocks.p12[sigma] * e + blocks.p22[sigma] * e_dot


def robust_term(rho, r, r_norm, boundary_layer):
    """Delta tau of (5b): rho r / ||r|| outside the boundary layer varpi, rho r / varpi inside.

    Both branches are one expression, rho r / max(||r||, varpi): continuous at ||r|| = varpi and
    free of 0/0 at r = 0.
    """
    return rho * r / jnp.maximum(r_norm, boundary_layer)


def control_law(e, e_dot, qdd_desired, accel_meas, gains, blocks: LyapunovBlocks, adaptive, sigma) -> ControlTerms:
    """tau_sigma of (5a) with rho_sigma of (8), for the controller's active subsystem ``sigma``.

    Args:
        e: ``(4,)`` tracking error q - q_d.
        e_dot: ``(4,)`` its rate.
        qdd_desired: ``(4,)`` q_d''.
        accel_meas: ``(4,)`` measured q'' (Assumption 1, Remark 4).
        gains: ``GainParams`` (stacked over N).
        blocks: Lyapunov blocks of P for every subsystem (computed once per rollout).
        adaptive: ``AdaptiveState`` of every subsystem.
        sigma: 0-based active subsystem.
    """
    xi_norm = safe_norm(jnp.concatenate([e, e_dot]))
    accel_norm = safe_norm(accel_meas)
    regressor = stack([jnp.ones_like(xi_norm), xi_norm, xi_norm * xi_norm, accel_norm])
    rho = regressor @ adaptive.theta_hat[sigma] + adaptive.zeta[sigma] + adaptive.gamma[sigma]
    r = filtered_error(e, e_dot, blocks, sigma)
    r_norm = safe_norm(r)
    delta_tau = robust_term(rho, r, r_norm, gains.boundary_layer)
    tau = gains.d[sigma] * (-gains.k1[sigma] * e - gains.k2[sigma] * e_dot - delta_tau + qdd_desired)
    return ControlTerms(tau, r_norm, regressor, rho)
