"""Adaptive laws (9a)-(9d) for all N subsystems, with the active/inactive logic as masks.

Every law is linear in its own gain, x' = source - decay * x, with

=========  ==========================  ===============================================  ===========
gain       applies to                  decay                                            source
=========  ==========================  ===============================================  ===========
theta_j    active p (9a), (9b)         alpha_j                                          ||r_p|| Y_j
zeta       active p (9c)               1 + theta_3p ||q''|| ||r_p||                     eps_bar_p
gamma      inactive p-bar (9d)         1 + (varrho_pbar / 2) sum_i theta_i,pbar^2       eps_pbar
=========  ==========================  ===============================================  ===========

and every other rate is exactly zero (inactive theta, zeta; active gamma). ``adaptive_rates`` gives
the continuous-time rates; ``adaptive_update`` advances them by one step with source and decay held
over the step (the zero-order hold of the digital controller), solved exactly:
x(t + dt) = x + (source/decay - x)(1 - exp(-decay dt)). That keeps theta_hat >= 0 and zeta, gamma
inside the bounds of (12) for any step, and tends to forward Euler as dt -> 0.
"""

from __future__ import annotations

import jax.numpy as jnp

from quadswitch_jax.core.state import AdaptiveState


def _laws(adaptive: AdaptiveState, sigma, r_norm, regressor, gains, varrho_sigma):
    """(active one-hot, theta source, zeta decay, gamma decay) for all subsystems."""
    n = adaptive.zeta.shape[0]
    active = jnp.arange(n) == sigma
    theta_source = r_norm * regressor  # (4,), the active subsystem's drive
    zeta_decay = 1.0 + adaptive.theta_hat[:, 3] * regressor[3] * r_norm  # (N,), used where active
    # sum_i theta_i^2 over the 4 regressor terms, written out: as a reduction over that short axis it
    # was one of the step's slowest kernels on CPU (13-21 % of the throughput at batch 4096)
    th = adaptive.theta_hat
    theta_sq = th[:, 0] ** 2 + th[:, 1] ** 2 + th[:, 2] ** 2 + th[:, 3] ** 2
    gamma_decay = 1.0 + 0.5 * varrho_sigma * theta_sq  # (N,), used where inactive
    return active, theta_source, zeta_decay, gamma_decay


def adaptive_rates(adaptive: AdaptiveState, sigma, r_norm, regressor, gains, varrho_sigma) -> AdaptiveState:
    """Continuous-time rates of (9a)-(9d).

    Args:
        adaptive: gains of every subsystem.
        sigma: 0-based active subsystem p.
        r_norm: ||r_p||.
        regressor: ``(4,)`` Y = (1, ||xi||, ||xi||^2, ||q''||).
        gains: ``GainParams`` (alpha ``(N, 4)``, eps, eps_bar ``(N,)``).
        varrho_sigma: ``(N,)`` lambda_min(Q_sigma) / lambda_max(P_sigma).
    """
    active, theta_source, zeta_decay, gamma_decay = _laws(adaptive, sigma, r_norm, regressor, gains, varrho_sigma)
    theta_rate = jnp.where(active[:, None], theta_source - gains.alpha * adaptive.theta_hat, 0.0)
    zeta_rate = jnp.where(active, gains.eps_bar - zeta_decay * adaptive.zeta, 0.0)
    gamma_rate = jnp.where(active, 0.0, gains.eps - gamma_decay * adaptive.gamma)
    return AdaptiveState(theta_rate, zeta_rate, gamma_rate)


def _relax(x, source, decay, blend):
    """Exact solution of x' = source - decay x after a step whose 1 - exp(-decay dt) is ``blend``."""
    return x + (source / decay - x) * blend


def adaptive_update(adaptive: AdaptiveState, sigma, r_norm, regressor, gains, varrho_sigma, dt, theta_blend=None):
    """Advance (9a)-(9d) by one zero-order-hold step of length ``dt`` (see the module docstring).

    ``theta_blend`` = 1 - exp(-alpha dt), ``(N, 4)``, depends only on alpha and dt; pass it in when
    it has been computed once per rollout.
    """
    active, theta_source, zeta_decay, gamma_decay = _laws(adaptive, sigma, r_norm, regressor, gains, varrho_sigma)
    if theta_blend is None:
        theta_blend = -jnp.expm1(-gains.alpha * dt)
    theta_new = _relax(adaptive.theta_hat, theta_source, gains.alpha, theta_blend)
    # zeta moves only where active, gamma only where inactive: one exponential per subsystem.
    decay = jnp.where(active, zeta_decay, gamma_decay)
    blend = -jnp.expm1(-decay * dt)
    zeta_new = _relax(adaptive.zeta, gains.eps_bar, decay, blend)
    gamma_new = _relax(adaptive.gamma, gains.eps, decay, blend)
    return AdaptiveState(
        theta_hat=jnp.where(active[:, None], theta_new, adaptive.theta_hat),
        zeta=jnp.where(active, zeta_new, adaptive.zeta),
        gamma=jnp.where(active, adaptive.gamma, gamma_new),
    )
