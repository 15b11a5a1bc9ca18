"""Streaming per-variant metrics, carried through the scan instead of storing trajectories.

Errors are sampled at the control instants t_k = k dt (k = 0 .. n_steps - 1), from the state the
controller sees. Only samples with t_k >= ``metrics_start`` enter the error metrics.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Metrics(NamedTuple):
    """Running sums and maxima of one variant.

    Attributes:
        sum_sq_error: ``(4,)`` sum of e_i^2 over post-transient samples (z in m^2, angles in rad^2).
        n_samples: ``()`` number of post-transient samples.
        max_abs_error: ``(4,)`` max |e_i| after the transient.
        max_abs_lateral: ``(2,)`` max |x|, |y| (m) over the whole run (x_d = y_d = 0).
        sum_sq_control: ``(4,)`` sum of tau_i^2 over all steps (control effort, times dt gives the integral).
        max_thrust: ``()`` max T over all steps (N).
        diverged: ``()`` bool, the state became non-finite or ||xi|| exceeded the divergence bound.
        diverged_step: ``()`` int32 first step flagged as diverged (-1 if none).
    """

    sum_sq_error: jax.Array
    n_samples: jax.Array
    max_abs_error: jax.Array
    max_abs_lateral: jax.Array
    sum_sq_control: jax.Array
    max_thrust: jax.Array
    diverged: jax.Array
    diverged_step: jax.Array


def init_metrics(dtype) -> Metrics:
    z4 = jnp.zeros(4, dtype)
    return Metrics(z4, jnp.zeros((), jnp.int32), z4, jnp.zeros(2, dtype), z4, jnp.zeros((), dtype),
                   jnp.zeros((), bool), jnp.full((), -1, jnp.int32))


def update_metrics(m: Metrics, e, position, tau, in_window, diverged_now, step) -> Metrics:
    """Fold one sample into the running metrics; a diverged variant stops updating (frozen)."""
    live = ~m.diverged & ~diverged_now
    use = live & in_window
    sq = jnp.where(use, e * e, 0.0)
    newly = ~m.diverged & diverged_now
    return Metrics(
        sum_sq_error=m.sum_sq_error + sq,
        n_samples=m.n_samples + use.astype(jnp.int32),
        max_abs_error=jnp.where(use, jnp.maximum(m.max_abs_error, jnp.abs(e)), m.max_abs_error),
        max_abs_lateral=jnp.where(live, jnp.maximum(m.max_abs_lateral, jnp.abs(position[:2])), m.max_abs_lateral),
        sum_sq_control=m.sum_sq_control + jnp.where(live, tau * tau, 0.0),
        max_thrust=jnp.where(live, jnp.maximum(m.max_thrust, tau[0]), m.max_thrust),
        diverged=m.diverged | diverged_now,
        diverged_step=jnp.where(newly, step, m.diverged_step),
    )


def rms_error(m: Metrics) -> jax.Array:
    """RMS of each error coordinate after the transient (NaN when no sample fell in the window)."""
    return jnp.sqrt(m.sum_sq_error / m.n_samples)
