"""Streaming per-variant metrics, carried through the scan instead of storing trajectories.

A metric is an :class:`Observer`, an ``(init, update)`` pair of pure functions: ``init(scenario,
config)`` gives the carry, ``update(carry, sample, scenario, config)`` folds in one :class:`Sample`
per step. The rollout takes the observer as a static argument, so sweeps and tuners define their
own (per-switch peaks, a differentiable cost, ...) without touching the step. :data:`STANDARD`
is the default.

Samples are taken at the control instants t_k = k dt (k = 0 .. n_steps - 1), from the state the
controller sees.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


class Sample(NamedTuple):
    """What one step exposes to observers (one variant; all scalars unless noted).

    Attributes:
        step: int32 k.
        t: s, k dt.
        error: ``(4,)`` e = q - q_d at t_k.
        error_rate: ``(4,)`` e'.
        position: ``(3,)`` m.
        velocity: ``(3,)`` m/s.
        control: ``(4,)`` tau applied over [t_k, t_k+1).
        command: ``(4,)`` tau_k the controller asks for, before the actuator model (equal to ``control``
            with ideal actuation and zero-order hold).
        rho: rho_sigma of (8).
        r_norm: ||r_sigma||.
        plant_mode: 0-based payload phase.
        controller_mode: 0-based controller subsystem.
        saturated: bool, the actuator cannot apply the command tau_k as asked (``realism.actuation.saturated``).
        live: False once the variant has diverged (this step included): observers should ignore it.
        diverged_now: the step that flags divergence.
    """

    step: jax.Array
    t: jax.Array
    error: jax.Array
    error_rate: jax.Array
    position: jax.Array
    velocity: jax.Array
    control: jax.Array
    command: jax.Array
    rho: jax.Array
    r_norm: jax.Array
    plant_mode: jax.Array
    controller_mode: jax.Array
    saturated: jax.Array
    live: jax.Array
    diverged_now: jax.Array


class Observer(NamedTuple):
    """A streaming metric: ``init(scenario, config) -> carry``, ``update(carry, sample, scenario, config) -> carry``."""

    init: Callable
    update: Callable


class Metrics(NamedTuple):
    """The standard running sums and maxima of one variant.

    Attributes:
        sum_sq_error: ``(4,)`` sum of e_i^2 over post-transient samples (z in m^2, angles in rad^2).
        n_samples: ``()`` number of post-transient samples.
        max_abs_error: ``(4,)`` max |e_i| after the transient.
        max_abs_lateral: ``(2,)`` max |x|, |y| (m) over the whole run (x_d = y_d = 0).
        sum_sq_control: ``(4,)`` sum of tau_i^2 over all steps (times dt: the control-effort integral).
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


def init_metrics(scenario, config) -> Metrics:
    del config
    dtype = jnp.asarray(scenario.initial.position).dtype
    z4 = jnp.zeros(4, dtype)
    return Metrics(z4, jnp.zeros((), jnp.int32), z4, jnp.zeros(2, dtype), z4, jnp.zeros((), dtype),
                   jnp.zeros((), bool), jnp.full((), -1, jnp.int32))


def update_metrics(m: Metrics, s: Sample, scenario, config) -> Metrics:
    """Fold one sample into the running metrics; a diverged variant stops updating (frozen)."""
    del scenario
    use = s.live & (s.t >= config.metrics_start)
    e = s.error
    return Metrics(
        sum_sq_error=m.sum_sq_error + jnp.where(use, e * e, 0.0),
        n_samples=m.n_samples + use.astype(jnp.int32),
        max_abs_error=jnp.where(use, jnp.maximum(m.max_abs_error, jnp.abs(e)), m.max_abs_error),
        max_abs_lateral=jnp.where(s.live, jnp.maximum(m.max_abs_lateral, jnp.abs(s.position[:2])), m.max_abs_lateral),
        sum_sq_control=m.sum_sq_control + jnp.where(s.live, s.control * s.control, 0.0),
        max_thrust=jnp.where(s.live, jnp.maximum(m.max_thrust, s.control[0]), m.max_thrust),
        diverged=m.diverged | s.diverged_now,
        diverged_step=jnp.where(s.diverged_now, s.step, m.diverged_step),
    )


STANDARD = Observer(init_metrics, update_metrics)
"""The default observer: :class:`Metrics`."""


def rms_error(m: Metrics, xp=jnp) -> jax.Array:
    """RMS of each error coordinate after the transient (NaN when no sample fell in the window);
    ``(..., 4)`` for metrics with leading batch axes. ``xp``: the array namespace (``numpy`` for metrics
    already on the host: nothing to compile)."""
    return xp.sqrt(m.sum_sq_error / xp.asarray(m.n_samples)[..., None])
