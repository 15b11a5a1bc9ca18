"""The tuner's default objective: the metrics a user reads of a sweep of the mission, made a loss.

Per variant the rollout runs the whole mission (the scenario's own horizon, schedule, disturbances
and transient window ``SimConfig.metrics_start``), streamed: its carry is the core's standard
:class:`~quadswitch_jax.core.metrics.Metrics` (the same running sums and maxima the sweep's observer
folds) plus the integral of a growth hinge on ||xi|| and of a rotor headroom hinge. From it :func:`mission_metrics` gives the sweep's
own columns (:data:`OBJECTIVE_METRICS`: ``rms_e_z_m``, ..., ``max_e_att_rad``, ``max_thrust_N``), so the
objective's terms *are* the sweep's metrics for the same variants and window (tested).

Each term is divided by the same metric of the same variant under the base gains (computed once per
pool), so the weights are dimensionless and a value of 1 means "as good as the base gains":

    cost_b = sum_i w_i m_bi / m0_bi + w_g int max(||xi|| - xi_thr, 0)^2 dt / T
             + w_h int_{t >= t_h} sum_j h(f_j / f_max)^2 dt / (T - t_h) + c_div [diverged_b]
    loss   = aggregate_b(cost_b) + w_guard sum_{i in guarded} max(mean_b(m_bi / m0_bi) - (1 - margin), 0)^2
             + ADT penalty

The guard hinge pushes back as soon as a guarded metric (default: RMS of each attitude angle and the
largest attitude error) comes within ``guard_margin`` of getting worse than the base gains; the hard
check is the held-out verdict (:mod:`quadswitch_jax.tune.verdict`). Maxima enter as maxima (their
gradient flows to the sample that attains them). The growth hinge gives fragile gains a gradient
before they diverge; the divergence constant has none and keeps the value honest.

The headroom hinge keeps the command inside what the vehicle's rotors can make, whatever the actuation
option (an ideal actuator in the model is still a vehicle with four rotors): f = A^{-1} tau_cmd are the
rotor thrusts the commanded wrench needs (:func:`~quadswitch_jax.realism.actuation.unmix`, the
scenario's ``actuator``), and h(u) = max(u - (1 - a), 0) + max(a - u, 0) is their distance to the band
[a, 1 - a] x f_max (a = ``headroom_fraction``; squared, so its gradient is continuous). It starts at
t_h = ``headroom_start`` so that the paper scenario's 2 m step at t = 0, which every gain answers
with a thrust spike, does not decide the gains (docs/tuning.md).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.core.linalg import safe_norm
from quadswitch_jax.core.metrics import (
    Metrics,
    Observer,
    Sample,
    init_metrics,
    update_metrics,
)
from quadswitch_jax.sim.rollout import batch_in_axes, batch_size, rollout_batch
from quadswitch_jax.core.switching import adt_threshold
from quadswitch_jax.tune.tracking_cost import adt_penalty, aggregate
from quadswitch_jax.sweep.metrics import metric_names
from quadswitch_jax.sim.params import parameter_group
from quadswitch_jax.tune.reparam import to_gains, with_tuned

OBJECTIVE_METRICS = metric_names("rms_e_z_m", "rms_e_phi_rad", "rms_e_theta_rad", "rms_e_psi_rad", "max_e_z_m",
                                 "max_e_att_rad", "max_thrust_N", "effort_T_N2s")
"""The sweep columns the objective is built from, in the order of :func:`mission_metrics`."""

DEFAULT_GUARDED = metric_names("max_e_att_rad", "rms_e_phi_rad", "rms_e_theta_rad", "rms_e_psi_rad")
"""Metrics that must not get worse than the base gains', in the objective's hinge, on validation and in
the verdict (the failure rate is guarded too, separately)."""

GUARD_FLOORS = {"rms_e_phi_rad": math.radians(1e-3), "rms_e_theta_rad": math.radians(1e-3),
                "rms_e_psi_rad": math.radians(1e-3), "max_e_att_rad": math.radians(1e-3),
                "rms_e_z_m": 1e-5, "max_e_z_m": 1e-5}
"""Absolute floor of each metric (1e-3 deg on the angles, 10 um on z): a guard allows a rise below it,
and the objective's ratios divide by at least it (a metric the base gains leave at float noise would
otherwise turn noise into huge ratios)."""
metric_names(*GUARD_FLOORS)  # every floored metric is a sweep column

METRIC_FLOORS = tuple(GUARD_FLOORS.get(name, 1e-12) for name in OBJECTIVE_METRICS)


def guard_bound(base: float, tolerance: float, name: str) -> float:
    """The largest value a guarded metric may take: base + max(tolerance |base|, its floor)."""
    return base + max(tolerance * abs(base), GUARD_FLOORS.get(name, 0.0))


@dataclasses.dataclass(frozen=True)
class MissionWeights:
    """Weights of the mission objective (static, hashable). Every term is relative to the base gains.

    Attributes:
        metrics: weight of each of :data:`OBJECTIVE_METRICS` (default: RMS of z and of each attitude
            angle and the largest attitude error 1 each; max |e_z|, peak thrust and thrust effort 0:
            reported, not optimised; give them weight for a trade-off, as ``tune --pareto`` does).
        guarded: names (of :data:`OBJECTIVE_METRICS`) the guard hinge protects.
        guard_weight: w_guard.
        guard_margin: the hinge starts at (1 - margin) x the base value.
        growth_threshold: xi_thr of the growth hinge (||xi|| of (8), mixed units).
        growth_weight: w_g.
        divergence_cost: c_div per diverged variant.
        headroom_weight: w_h of both headroom hinges, the rollout's and the noise term's (0: both off).
        headroom_fraction: a, the margin kept below f_max and above 0, as a fraction of f_max (in [0, 0.5)).
        headroom_start: t_h, s: the hinge ignores t < t_h (the take-off step).
    """

    metrics: tuple = (1.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0)
    guarded: tuple = DEFAULT_GUARDED
    guard_weight: float = 100.0
    guard_margin: float = 0.02
    growth_threshold: float = 5.0
    growth_weight: float = 10.0
    divergence_cost: float = 100.0
    headroom_weight: float = 100.0
    headroom_fraction: float = 0.1
    headroom_start: float = 2.0

    def __post_init__(self):
        object.__setattr__(self, "metrics", tuple(float(w) for w in self.metrics))  # hashable: a jit static argument
        object.__setattr__(self, "guarded", tuple(self.guarded))
        if len(self.metrics) != len(OBJECTIVE_METRICS):
            raise ValueError(f"MissionWeights.metrics needs {len(OBJECTIVE_METRICS)} weights ({', '.join(OBJECTIVE_METRICS)}); "
                             f"got {len(self.metrics)}")
        if any(not (w >= 0) for w in self.metrics):
            raise ValueError(f"MissionWeights.metrics must be >= 0; got {self.metrics}")
        unknown = [g for g in self.guarded if g not in OBJECTIVE_METRICS]
        if unknown:
            raise ValueError(f"MissionWeights.guarded names unknown metrics {unknown}; known: {list(OBJECTIVE_METRICS)}")
        if not (0 <= self.headroom_fraction < 0.5):
            raise ValueError(f"MissionWeights.headroom_fraction must lie in [0, 0.5); got {self.headroom_fraction!r}")
        for name in ("guard_weight", "guard_margin", "growth_threshold", "growth_weight", "divergence_cost",
                     "headroom_weight", "headroom_start"):
            if not (getattr(self, name) >= 0):
                raise ValueError(f"MissionWeights.{name} must be >= 0; got {getattr(self, name)!r}")

    def describe(self) -> str:
        """The weighting in words (for ``--help``, the docs and the outputs)."""
        terms = " + ".join(f"{w:g} {n}" for w, n in zip(self.metrics, OBJECTIVE_METRICS) if w)
        return (f"per variant, each metric over its value with the base gains: {terms}; plus a hinge of weight "
                f"{self.guard_weight:g} on {', '.join(self.guarded)} rising above {1 - self.guard_margin:g} x base; "
                f"a growth hinge ({self.growth_weight:g} x max(||xi|| - {self.growth_threshold:g}, 0)^2) and "
                f"{self.divergence_cost:g} per diverged variant"
                + (f"; a rotor headroom hinge ({self.headroom_weight:g} x the mean squared distance of the rotor commands "
                   f"to [{self.headroom_fraction:g}, {1 - self.headroom_fraction:g}] x rotor_thrust_max after "
                   f"t = {self.headroom_start:g} s, and the same weight on the noise headroom at hover)"
                   if self.headroom_weight else ""))


class MissionCarry(NamedTuple):
    """Observer carry of :func:`mission_observer`: the standard metrics, the growth and headroom integrals."""

    standard: Metrics
    growth: jax.Array
    headroom: jax.Array


def _init(scenario, config) -> MissionCarry:
    m = init_metrics(scenario, config)
    zero = jnp.zeros((), m.max_thrust.dtype)
    return MissionCarry(m, zero, zero)


def headroom_excess(command, actuator, fraction) -> jax.Array:
    """``(4,)`` h(f_j / f_max): each rotor command's distance (as a fraction of f_max) to the band
    [fraction, 1 - fraction] x f_max, for the rotor thrusts ``unmix(command)`` the wrench needs."""
    from quadswitch_jax.realism.actuation import unmix

    u = unmix(command, actuator) / actuator.rotor_thrust_max
    return jnp.maximum(u - (1.0 - fraction), 0.0) + jnp.maximum(fraction - u, 0.0)


def mission_observer(growth_threshold: float, headroom_fraction: float = 0.1, headroom_start: float = 2.0) -> Observer:
    """The objective's observer: the standard metrics (exactly as the sweep folds them),
    int max(||xi|| - growth_threshold, 0)^2 dt over the live samples, and the headroom integral
    int_{t >= headroom_start} sum_j h_j^2 dt (:func:`headroom_excess`)."""

    def update(c: MissionCarry, s: Sample, scenario, config) -> MissionCarry:
        xi = safe_norm(jnp.concatenate([s.error, s.error_rate]))
        excess = jnp.maximum(xi - growth_threshold, 0.0)
        growth = c.growth + jnp.where(s.live, config.dt * excess * excess, 0.0)
        h = headroom_excess(s.command, scenario.actuator, headroom_fraction)
        headroom = c.headroom + jnp.where(s.live & (s.t >= headroom_start), config.dt * jnp.sum(h * h), 0.0)
        return MissionCarry(update_metrics(c.standard, s, scenario, config), growth, headroom)

    return Observer(_init, update)


_OBSERVERS: dict = {}


def cached_observer(weights: MissionWeights) -> Observer:
    """One observer object per (growth threshold, headroom band, headroom start) (a jit-static argument:
    equal weights never recompile)."""
    key = (weights.growth_threshold, weights.headroom_fraction, weights.headroom_start)
    if key not in _OBSERVERS:
        _OBSERVERS[key] = mission_observer(*key)
    return _OBSERVERS[key]


def mission_metrics(m: Metrics, config, floors=None) -> jax.Array:
    """``(..., len(OBJECTIVE_METRICS))`` the sweep's columns of :data:`OBJECTIVE_METRICS` from the standard metrics.

    ``floors`` (the objective's :data:`METRIC_FLOORS`): each RMS no lower than its floor, with a gradient that
    is zero below it instead of sqrt's 1 / (2 sqrt(x)), which overflows as an RMS goes to 0 (in float32 an
    attitude RMS of 1e-10 rad has a sum of squares that underflows, and its derivative is inf)."""
    n = jnp.maximum(jnp.asarray(m.n_samples), 1)[..., None].astype(m.sum_sq_error.dtype)
    mean_sq = m.sum_sq_error / n
    if floors is None:
        rms = jnp.sqrt(mean_sq)
    else:
        floor = jnp.asarray(floors[:4], mean_sq.dtype)
        above = mean_sq > floor * floor
        rms = jnp.where(above, jnp.sqrt(jnp.where(above, mean_sq, 1.0)), floor)  # no inf * 0 in reverse mode
    max_att = jnp.max(m.max_abs_error[..., 1:], axis=-1)
    effort_t = m.sum_sq_control[..., 0] * config.dt
    return jnp.concatenate([rms, m.max_abs_error[..., :1], max_att[..., None], m.max_thrust[..., None],
                            effort_t[..., None]], axis=-1)


def mission_cost(carry: MissionCarry, reference, config, weights: MissionWeights):
    """(cost per variant ``(B,)``, ratios ``(B, M)``) of a batch: ``reference`` ``(B, M)`` holds each
    variant's metrics under the base gains."""
    metrics = mission_metrics(carry.standard, config, METRIC_FLOORS)
    ratios = metrics / jnp.maximum(reference, jnp.asarray(METRIC_FLOORS, metrics.dtype))
    w = jnp.asarray(weights.metrics, metrics.dtype)
    cost = jnp.sum(w * ratios, axis=-1) + weights.growth_weight * carry.growth / config.t_final
    if weights.headroom_weight:
        window = max(config.t_final - weights.headroom_start, config.dt)
        cost = cost + weights.headroom_weight * carry.headroom / window
    cost = cost + weights.divergence_cost * carry.standard.diverged.astype(cost.dtype)
    return cost, ratios


def guard_penalty(ratios, live, weights: MissionWeights):
    """w_guard sum_g max(mean_b ratio_bg - (1 - margin), 0)^2 over the guarded metrics, the mean taken
    over the live (not diverged) variants of the batch ``live`` ``(B,)``."""
    if not weights.guarded:
        return jnp.zeros((), ratios.dtype)
    idx = jnp.asarray([OBJECTIVE_METRICS.index(g) for g in weights.guarded], jnp.int32)
    w = live.astype(ratios.dtype)[:, None]
    mean = jnp.sum(jnp.where(live[:, None], ratios[:, idx], 0.0), axis=0) / jnp.maximum(jnp.sum(w), 1.0)
    excess = jnp.maximum(mean - (1.0 - weights.guard_margin), 0.0)
    return weights.guard_weight * jnp.sum(excess * excess)


@dataclasses.dataclass(frozen=True)
class MissionLoss:
    """Static description of the mission loss (hashable; a jit static argument).

    Attributes:
        weights: the objective's weights.
        group: the parameter group the tuned leaves belong to (``Controller.gains_group``: ``"gains"``,
            ``"baseline"`` or a controller's own).
        risk, cvar_fraction: the batch aggregate (:func:`quadswitch_jax.tune.tracking_cost.aggregate`).
        adt_limit: the ADT penalty acts once vartheta* of (10) exceeds this (s; inf: no penalty, as for
            a controller that does not switch).
        adt_weight: its weight.
        noise_std: ``(16,)`` std of the sensor noise (the 12 of ``SensorParams.state_noise_std``, then the 4
            of ``accel_noise_std``) of the noise headroom term (:func:`noise_headroom`; None: off).
        noise_sigmas: k of that term: f_hover +- k sigma_f must stay inside the band.
    """

    weights: MissionWeights = MissionWeights()
    group: str = "gains"
    risk: str = "mean"
    cvar_fraction: float = 0.2
    adt_limit: float = math.inf
    adt_weight: float = 10.0
    noise_std: tuple | None = None
    noise_sigmas: float = 1.25


class MissionAux(NamedTuple):
    costs: jax.Array  # (B,) per-variant cost
    metrics: jax.Array  # (B, M) the sweep's columns of OBJECTIVE_METRICS
    diverged: jax.Array  # (B,) bool
    adt_threshold: jax.Array  # () s (inf for the baselines)
    headroom: jax.Array  # (B,) the headroom integral (s; 0: every rotor command inside the band after t_h)
    noise_headroom: jax.Array  # (B,) :func:`noise_headroom` (0 when off)


def hover_rotor_noise(scenario, config, noise_std) -> tuple[jax.Array, jax.Array]:
    """(f_hover, sigma_f), each ``(N, 4)`` N: the rotor commands at the hover trim of each payload phase and
    the std of their response to white measurement noise, linearised.

    At the trim (e = e* = (e_z*, 0, 0, 0), e' = 0, q'' = 0, the adaptive states at (9f), a PID's integral at
    its hover value) the rotor commands
    f = unmix(tau) respond to noise n on the measured q, q' and q'' (stds ``noise_std``: the 12 of
    ``SensorParams.state_noise_std`` then the 4 of ``accel_noise_std``) through the law's feedthrough
    J = df/dn (``jax.jacfwd``); sigma_f = sqrt(sum_i J_i^2 std_i^2).
    """
    from quadswitch_jax.controllers import CONTROLLERS
    from quadswitch_jax.controllers.base import Measurement
    from quadswitch_jax.sim.rollout import derive
    from quadswitch_jax.realism.actuation import unmix

    controller = CONTROLLERS[config.controller]
    derived = derive(scenario, config.dt)
    std = jnp.asarray(noise_std, jnp.asarray(scenario.vehicle.mass).dtype)
    # the measured q = (z, phi, theta, psi) and q' = (z', Euler rates) are entries 2..5 and 8..11 of the 12
    std_n = jnp.concatenate([std[2:6], std[8:12], std[12:16]])
    zero4 = jnp.zeros(4, std.dtype)
    hover, spread = [], []
    for sigma in range(jnp.shape(scenario.vehicle.mass)[-1]):
        sigma_c = sigma if controller.switched else 0
        e_star = zero4.at[0].set(controller.static_error(scenario, sigma, sigma_c))
        # the controller's states at the trim: (9f) for the adaptive laws; the PID's integral holds the hover
        state = (controller.init(scenario) if controller.trim_state is None
                 else controller.trim_state(scenario, sigma, e_star))

        def rotors(n, sigma_c=sigma_c, e_star=e_star, state=state):  # level hover: the laws read the height only through e
            seen = Measurement(e_star + n[:4], n[4:8], e_star + n[:4], n[4:8], zero4, n[8:12])
            out, _ = controller.step(state, seen, scenario, derived, jnp.asarray(sigma_c, jnp.int32), config.dt)
            return unmix(out.tau, scenario.actuator)

        zero = jnp.zeros(12, std.dtype)
        hover.append(rotors(zero))
        spread.append(jnp.sqrt(jnp.sum((jax.jacfwd(rotors)(zero) * std_n) ** 2, axis=-1)))
    return jnp.stack(hover), jnp.stack(spread)


def noise_std(base, config) -> tuple:
    """The 16 noise stds of the noise headroom term: the scenario's own sensors where the config has noisy
    sensors, else the realistic preset (:func:`~quadswitch_jax.sim.scenarios.realistic_sensors`, the verdict's)."""
    from quadswitch_jax.sim.scenarios import realistic_sensors

    sensor = base.sensor if config.sensors == "noisy" else realistic_sensors(0)
    return tuple(float(x) for x in np.concatenate([np.asarray(sensor.state_noise_std, np.float64).reshape(-1),
                                                   np.asarray(sensor.accel_noise_std, np.float64).reshape(-1)]))


def noise_headroom(scenario, config, noise_std, sigmas: float, fraction: float) -> jax.Array:
    """``()`` the noise headroom hinge of one variant: the sum over payload phases and rotors of
    [max(u + k s - (1 - a), 0) + max(a - u + k s, 0)]^2 with u = f_hover / f_max, s = sigma_f / f_max
    (:func:`hover_rotor_noise`), k = ``sigmas``, a = ``fraction``. Gains that amplify sensor noise into
    commands beyond the rotors' range pay for it although the mission rollout has ideal sensors."""
    hover, spread = hover_rotor_noise(scenario, config, noise_std)
    f_max = scenario.actuator.rotor_thrust_max
    u, s = hover / f_max, sigmas * spread / f_max
    h = jnp.maximum(u + s - (1.0 - fraction), 0.0) + jnp.maximum(fraction - u + s, 0.0)
    return jnp.sum(h * h)


def _variant_terms(params: dict, variants, reference, base, config, spec: MissionLoss):
    """Each variant's part of :func:`mission_loss`: ``(costs, ratios, diverged, metrics, headroom, noise)``, every
    one with the leading variant axis (no term mixes variants, so a block of variants is computed alone)."""
    scn, _ = with_tuned(params, variants, base, spec.group)
    out = rollout_batch(scn, config, base, cached_observer(spec.weights))
    costs, ratios = mission_cost(out.metrics, reference, config, spec.weights)
    noise = jnp.zeros_like(costs)
    if spec.noise_std is not None and spec.weights.headroom_weight:
        batched = jax.tree.map(lambda x, b: 0 if jnp.ndim(x) == jnp.ndim(b) + 1 else None, scn, base)  # tuned: shared
        noise = jax.vmap(lambda v: noise_headroom(v, config, spec.noise_std, spec.noise_sigmas,
                                                  spec.weights.headroom_fraction), in_axes=(batched,))(scn)
        costs = costs + spec.weights.headroom_weight * noise
    standard = out.metrics.standard
    return costs, ratios, standard.diverged, mission_metrics(standard, config), out.metrics.headroom, noise


def over_devices(fn, devices):
    """``fn(params, base, variants, *rows)`` with the variants (the leaves with a leading axis more than
    ``base``'s; a tuned, shared leaf has none) and the ``(B, ...)`` rows split into one equal block per device of
    ``devices`` (a ``shard_map``; each block computed alone, its outputs joined along the variant axis), or ``fn``
    itself for one device or a batch the devices do not divide. Only the tuner's per-variant terms go through
    it (:func:`mission_loss`, :func:`variant_metrics`): their sums over variants stay outside, so the gradient is
    the one-device gradient up to float rounding (tested)."""
    if devices is None or len(devices) < 2:
        return fn

    def split(params, base, variants, *rows):
        from jax.sharding import Mesh, PartitionSpec

        if batch_size(variants, base) % len(devices):
            return fn(params, base, variants, *rows)
        shared, blocks = PartitionSpec(), PartitionSpec("variants")
        axes = jax.tree.map(lambda axis: shared if axis is None else blocks, batch_in_axes(variants, base))
        mesh = Mesh(np.array(devices, dtype=object), ("variants",))
        return jax.shard_map(fn, mesh=mesh, in_specs=(shared, shared, axes) + (blocks,) * len(rows), out_specs=blocks,
                             check_vma=False)(params, base, variants, *rows)

    return split


def mission_loss(params: dict, variants, reference, base, config, spec: MissionLoss = MissionLoss(), devices=None):
    """Loss of the free parameters on a batch of variants (leading axis; ``reference`` ``(B, M)`` their
    metrics under the base gains) and :class:`MissionAux`. Pure: jit and grad it. ``devices``: the variants
    split over these devices (:func:`over_devices`; None: computed where they are)."""
    terms = over_devices(lambda p, b, v, r: _variant_terms(p, v, r, b, config, spec), devices)
    costs, ratios, diverged, metrics, headroom, noise = terms(params, base, variants, reference)
    loss = aggregate(costs, spec.risk, spec.cvar_fraction) + guard_penalty(ratios, ~diverged, spec.weights)
    if spec.group == "gains":
        tuned = to_gains(params, parameter_group(base, spec.group))
        loss = loss + adt_penalty(tuned, spec.adt_limit, spec.adt_weight)  # zero for an infinite limit
        threshold = adt_threshold(tuned).threshold
    else:
        threshold = jnp.full((), jnp.inf, costs.dtype)
    return loss, MissionAux(costs, metrics, diverged, threshold, headroom, noise)


mission_loss_jit = jax.jit(mission_loss, static_argnames=("config", "spec", "devices"))
"""``mission_loss`` compiled per (config, spec, shapes)."""

mission_value_and_grad_jit = jax.jit(jax.value_and_grad(mission_loss, has_aux=True),
                                     static_argnames=("config", "spec", "devices"))
"""``(loss, aux), grad`` of :func:`mission_loss` with respect to the free parameters. With ``devices`` its outputs
come back placed on the devices' mesh, and JAX counts an argument's placement in its type: an optimiser loop that
feeds updated parameters back should keep them on the host from the first call on (``params =
jax.device_get(params)`` before it and after each update, as :func:`~quadswitch_jax.tune.tune` does), else the
second call traces and compiles the gradient again (measured: two compiles in three steps, one with the host copies)."""


def variant_metrics(variants, base, config, growth_threshold: float = 5.0, devices=None):
    """``(B, M)`` metrics and ``(B,)`` diverged of a batch under its own gains (NumPy; jitted inside; ``devices``:
    split over them, :func:`over_devices`)."""
    out = _forward(variants, base, config, growth_threshold, devices)
    return np.array(out[0]), np.array(out[1])  # writable copies


@functools.partial(jax.jit, static_argnames=("config", "growth_threshold", "devices"))
def _forward(variants, base, config, growth_threshold, devices):
    observer = cached_observer(MissionWeights(growth_threshold=growth_threshold))

    def one_block(_, b, v):
        out = rollout_batch(v, config, b, observer)
        return mission_metrics(out.metrics.standard, config), out.metrics.standard.diverged

    return over_devices(one_block, devices)(None, base, variants)
