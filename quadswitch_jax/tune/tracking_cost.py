"""The earlier short-horizon tracking cost, kept as a library function (:func:`batch_loss`: a streaming tracking
observer, time-averaged e^T W e plus effort and a growth hinge), and what the mission objective shares with it: the
batch aggregate (mean or CVaR) and the ADT penalty (see :mod:`quadswitch_jax.tune`)."""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from quadswitch_jax.core.linalg import safe_norm
from quadswitch_jax.core.metrics import Observer, Sample
from quadswitch_jax.sim.params import (
    GainParams,
    Scenario,
    SimConfig,
)
from quadswitch_jax.sim.rollout import rollout_batch
from quadswitch_jax.core.switching import (
    adt_threshold,
)
from quadswitch_jax.tune.reparam import with_tuned

TUNE_DIVERGENCE_BOUND = 100.0
"""||xi|| bound of the tuner's configs: well above a healthy transient (||xi|| <~ 3 for the paper
gains and +-20 % payloads), low enough that a frozen diverging variant and the step recomputed
from it stay finite (see the module docstring)."""


# ----------------------------------------------------------------------------------------------
# The cost, as a streaming observer
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CostWeights:
    """Static weights of the tracking cost (hashable: part of the observer's identity).

    Attributes:
        error: W, per coordinate (z in 1/m^2, attitudes in 1/rad^2).
        control: C, per channel of tau - tau_hover (thrust in 1/N^2, arm forces 1/N^2, yaw 1/(N m)^2).
        growth_threshold: xi_thr, ||xi|| above which the growth hinge acts (mixed units, as ||xi|| of (8)).
        growth_weight: w_g.
        divergence_cost: constant added per diverged variant (no gradient; keeps values honest).
        cost_start: s; samples before it are left out (0: the transient counts).
    """

    error: tuple = (1.0, 1.0, 1.0, 1.0)
    control: tuple = (1e-4, 1.0, 1.0, 1.0)
    growth_threshold: float = 5.0
    growth_weight: float = 10.0
    divergence_cost: float = 100.0
    cost_start: float = 0.0


class TrackingCost(NamedTuple):
    """Observer carry of :func:`tracking_observer` (one variant).

    Attributes:
        error: ``(4,)`` int w_i e_i^2 dt.
        effort: ``()`` int (tau - tau_hover)^T C (tau - tau_hover) dt.
        growth: ``()`` int w_g max(||xi|| - xi_thr, 0)^2 dt.
        max_xi: ``()`` max ||xi|| over live samples.
        diverged: ``()`` bool.
    """

    error: jax.Array
    effort: jax.Array
    growth: jax.Array
    max_xi: jax.Array
    diverged: jax.Array


@functools.lru_cache(maxsize=None)
def tracking_observer(weights: CostWeights = CostWeights()) -> Observer:
    """The differentiable tracking-cost observer; cached, so equal weights give the same (hashable,
    jit-static) object and never recompile."""

    def init(scenario, config):
        del config
        dtype = jnp.asarray(scenario.initial.position).dtype
        z = jnp.zeros((), dtype)
        return TrackingCost(jnp.zeros(4, dtype), z, z, z, jnp.zeros((), bool))

    def update(c: TrackingCost, s: Sample, scenario, config):
        dtype = c.effort.dtype
        use = s.live & (s.t >= weights.cost_start)
        dt = jnp.asarray(config.dt, dtype)
        w_e = jnp.asarray(weights.error, dtype)
        w_u = jnp.asarray(weights.control, dtype)
        v = scenario.vehicle
        hover = jnp.zeros(4, dtype).at[0].set(v.mass[s.plant_mode] * v.gravity)
        du = s.control - hover
        xi = safe_norm(jnp.concatenate([s.error, s.error_rate]))
        excess = jnp.maximum(xi - weights.growth_threshold, 0.0)
        return TrackingCost(
            error=c.error + jnp.where(use, dt * w_e * s.error * s.error, 0.0),
            effort=c.effort + jnp.where(use, dt * jnp.sum(w_u * du * du), 0.0),
            growth=c.growth + jnp.where(use, dt * weights.growth_weight * excess * excess, 0.0),
            max_xi=jnp.where(s.live, jnp.maximum(c.max_xi, xi), c.max_xi),
            diverged=c.diverged | s.diverged_now,
        )

    return Observer(init, update)


def variant_cost(m: TrackingCost, config: SimConfig, weights: CostWeights) -> jax.Array:
    """Scalar cost of one variant (batched: any leading axes) from its observer carry."""
    span = max(config.t_final - weights.cost_start, config.dt)
    total = (jnp.sum(m.error, axis=-1) + m.effort + m.growth) / span
    return total + weights.divergence_cost * m.diverged.astype(total.dtype)


def aggregate(costs, risk: str = "mean", cvar_fraction: float = 0.2):
    """Batch cost: the mean, or CVaR (mean of the worst ``ceil(cvar_fraction * B)`` variants)."""
    if risk == "mean":
        return jnp.mean(costs)
    if risk == "cvar":
        k = max(1, int(math.ceil(cvar_fraction * costs.shape[-1])))
        return jnp.mean(jnp.sort(costs)[-k:])
    raise ValueError(f"risk must be 'mean' or 'cvar'; got {risk!r}")


# ----------------------------------------------------------------------------------------------
# ADT penalty
# ----------------------------------------------------------------------------------------------


def adt_penalty(gains: GainParams, limit: float, weight: float):
    """``weight * max(vartheta*/limit - 1, 0)^2`` (zero while the threshold (10) is below ``limit``)."""
    if not math.isfinite(limit):
        return jnp.zeros((), jnp.asarray(gains.k1).dtype)
    ratio = adt_threshold(gains).threshold / limit
    return weight * jnp.maximum(ratio - 1.0, 0.0) ** 2


# ----------------------------------------------------------------------------------------------
# Loss and its gradient
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class LossSpec:
    """Static description of the batch loss (hashable; a jit static argument)."""

    weights: CostWeights = CostWeights()
    risk: str = "mean"
    cvar_fraction: float = 0.2
    adt_limit: float = math.inf
    adt_weight: float = 10.0


class LossAux(NamedTuple):
    costs: jax.Array  # (B,) per-variant cost
    n_diverged: jax.Array  # () int
    adt_threshold: jax.Array  # () s
    max_xi: jax.Array  # (B,)


def batch_loss(params: dict, variants: Scenario, base: Scenario, config: SimConfig, spec: LossSpec = LossSpec()):
    """Loss of the free parameters on a batch of variants, and :class:`LossAux`.

    ``variants`` is a scenario whose leaves may carry a leading batch axis (found against ``base``,
    see ``batch_in_axes``); the tuned gain leaves replace its gains. Pure: jit and grad it.
    """
    scn, gains = with_tuned(params, variants, base, "gains")
    observer = tracking_observer(spec.weights)
    out = rollout_batch(scn, config, base, observer)
    costs = variant_cost(out.metrics, config, spec.weights)
    loss = aggregate(costs, spec.risk, spec.cvar_fraction) + adt_penalty(gains, spec.adt_limit, spec.adt_weight)
    aux = LossAux(costs, jnp.sum(out.metrics.diverged.astype(jnp.int32)), adt_threshold(gains).threshold, out.metrics.max_xi)
    return loss, aux


loss_jit = jax.jit(batch_loss, static_argnames=("config", "spec"))
"""``batch_loss`` compiled per (config, spec, shapes)."""

value_and_grad_jit = jax.jit(jax.value_and_grad(batch_loss, has_aux=True), static_argnames=("config", "spec"))
"""``(loss, aux), grad`` of :func:`batch_loss` with respect to the free parameters."""


def sqrt_chunk(n: int) -> int:
    """The divisor of n nearest sqrt(n): the steps of one rematerialised chunk (O(sqrt(n)) memory in
    reverse mode, no remainder scan; 240 for 60,000 steps, i.e. 250 saved carries)."""
    return min((d for d in range(1, n + 1) if n % d == 0), key=lambda d: abs(d - math.sqrt(n)))


def tune_config(t_final: float = 2.0, dt: float = 1e-3, save_every: int | None = None, **overrides) -> SimConfig:
    """A ``SimConfig`` for tuning: checkpointed chunks (memory ~ number of chunks) and the low
    divergence bound :data:`TUNE_DIVERGENCE_BOUND`. ``save_every`` defaults to ~sqrt(n_steps)."""
    if save_every is None:
        save_every = sqrt_chunk(int(round(t_final / dt)))
    kw = dict(dt=dt, t_final=t_final, save_every=save_every, checkpoint=True, divergence_bound=TUNE_DIVERGENCE_BOUND,
              metrics_start=0.0)
    kw.update(overrides)
    return SimConfig(**kw)


# ----------------------------------------------------------------------------------------------
