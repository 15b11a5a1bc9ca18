"""Gradient-based gain tuning through the simulator, robust over payload variants (optax).

The tuner minimises a tracking cost averaged (or CVaR-averaged) over a batch of payload variants,
by ``jax.grad`` through the whole closed-loop rollout, with respect to a chosen subset of the gain
leaves of :class:`~quadswitch_jax.core.params.GainParams`.

* **Cost** (:func:`tracking_observer`, a streaming :class:`~quadswitch_jax.core.metrics.Observer`): per
  variant, time-averaged over the horizon,
  ``(1/T) int [ e^T W e + (tau - tau_hover)^T C (tau - tau_hover) + w_g max(||xi|| - xi_thr, 0)^2 ] dt``
  plus a constant ``divergence_cost`` for a variant that diverged. tau_hover = (m_sigma g, 0, 0, 0)
  of the active payload phase. The constant has zero gradient (it only makes the reported value
  honest); the growth hinge is what pushes the tuner away from fragile gains, since it is active
  (and differentiable) while the error grows and before the core freezes the variant.
* **Constraints by construction** (:func:`to_gains`): K1, K2, Q, D and the boundary layer are
  ``exp`` of free parameters (diagonal, positive definite); alpha = varrho_sigma / 2 + floor +
  softplus(u), so (9e) alpha > varrho_sigma / 2 holds for every parameter value, also when K1, K2,
  Q move varrho. When alpha is not among the tuned leaves its *excess* over varrho/2 is frozen
  (so alpha equals the base value until K1, K2, Q move, and then follows varrho to keep (9e)).
* **ADT policy** (switching law (10)): a **penalty** keeps the given schedule ADT-feasible:
  ``adt_weight * max(vartheta*/limit - 1, 0)^2`` with ``limit = adt_margin * ADT(schedule)``
  (Definition 1 with chatter bound N0). After tuning, :func:`tune` checks the hard constraint
  vartheta* < ADT(schedule) and, if it is broken, says so and reports the slower schedule needed
  (an average dwell time above the tuned vartheta*).
* **Divergence**: the core flags a variant whose ||xi|| exceeds ``SimConfig.divergence_bound`` or
  whose state is non-finite and freezes it with ``jnp.where``. The tuner's config uses a low bound
  (:data:`TUNE_DIVERGENCE_BOUND`) so that the frozen state, and the discarded step recomputed from
  it, stay finite: a NaN/inf in the unselected branch of that ``where`` would otherwise turn the
  zero cotangent into NaN in reverse mode.
* **Variants**: :func:`sample_payload_variants` draws masses and inertias uniformly within
  +-``spread`` of nominal from a JAX PRNG key (independent per phase and per axis; the triangle
  inequality of a rigid body is not imposed, as the paper's own phases 2, 3 break it).
* **Optimiser** (:func:`tune`): optax Adam with global-norm clipping and a warm-up + cosine
  schedule; each step draws a fresh mini-batch from the training pool; a held-out test set (other
  key, never trained on) is evaluated every ``eval_every`` steps for early stopping; progress on
  stderr; the optimiser state, parameters, PRNG key and history are checkpointed as ``.npz`` +
  JSON (no pickle) and a run resumes from them.

Gradients through switch instants are pathwise (d/d switch time = 0, see ``switching``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import sys
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from quadswitch_jax.controllers import CONTROLLERS
from quadswitch_jax.core.linalg import lyapunov_bounds, safe_norm
from quadswitch_jax.core.metrics import STANDARD, Observer, Sample
from quadswitch_jax.core.params import (
    GainParams,
    PhysicalPlausibilityWarning,
    Scenario,
    SimConfig,
    VehicleParams,
)
from quadswitch_jax.core.rollout import batch_in_axes, rollout
from quadswitch_jax.core.switching import (
    DEFAULT_CHATTER_BOUND,
    Schedule,
    adt_threshold,
    finite_switch_times,
    schedule_average_dwell_time,
)
from quadswitch_jax.core.validation import (
    validate_config,
    validate_options,
    validate_scenario,
)
from quadswitch_jax.progress import Progress

TUNABLE = ("k1", "k2", "q", "d", "alpha", "boundary_layer")
"""Gain leaves the tuner can move (eps, eps_bar and kappa_fraction stay fixed)."""

DEFAULT_LEAVES = ("k1", "k2", "d", "alpha")
"""The issue's choice: K1, K2 per subsystem, D and alpha."""

ALPHA_FLOOR = 1e-6
"""alpha - varrho/2 >= this (strict (9e) even where softplus underflows)."""

TUNE_DIVERGENCE_BOUND = 100.0
"""||xi|| bound of the tuner's configs: well above a healthy transient (||xi|| <~ 3 for the paper
gains and +-20 % payloads), low enough that a frozen diverging variant and the step recomputed
from it stay finite (see the module docstring)."""


# ----------------------------------------------------------------------------------------------
# Payload variants
# ----------------------------------------------------------------------------------------------


def sample_payload_variants(key, vehicle: VehicleParams, n: int, spread: float = 0.2) -> VehicleParams:
    """``n`` payload variants: every mass and inertia scaled by an independent U(1 - spread, 1 + spread).

    Args:
        key: JAX PRNG key (fixes the variants).
        vehicle: nominal, unbatched ``VehicleParams`` (mass ``(N,)``, inertia ``(N, 3)``).
        n: number of variants.
        spread: relative half-width, in [0, 1).

    Returns:
        ``VehicleParams`` with mass ``(n, N)`` and inertia ``(n, N, 3)``; arm and gravity shared.
    """
    if not 0.0 <= spread < 1.0:
        raise ValueError(f"spread must lie in [0, 1) (relative half-width); got {spread}")
    km, ki = jax.random.split(key)
    mass = jnp.asarray(vehicle.mass)
    inertia = jnp.asarray(vehicle.inertia)
    sm = jax.random.uniform(km, (n,) + mass.shape, mass.dtype, 1.0 - spread, 1.0 + spread)
    si = jax.random.uniform(ki, (n,) + inertia.shape, inertia.dtype, 1.0 - spread, 1.0 + spread)
    return dataclasses.replace(vehicle, mass=mass * sm, inertia=inertia * si)


def with_vehicles(base: Scenario, vehicles: VehicleParams) -> Scenario:
    """``base`` with a batch of vehicles (other leaves unbatched)."""
    return dataclasses.replace(base, vehicle=vehicles)


# ----------------------------------------------------------------------------------------------
# Unconstrained parametrisation
# ----------------------------------------------------------------------------------------------


def _softplus_inv(x):
    return x + jnp.log(-jnp.expm1(-x))


def _half_varrho(gains: GainParams):
    return 0.5 * lyapunov_bounds(gains.k1, gains.k2, gains.q).varrho_sigma[..., None]


def _check_leaves(leaves) -> tuple[str, ...]:
    leaves = tuple(leaves)
    bad = [x for x in leaves if x not in TUNABLE]
    if bad or not leaves or len(set(leaves)) != len(leaves):
        raise ValueError(f"tuned leaves must be a non-empty set of distinct names from {TUNABLE}; got {leaves}")
    return leaves


def to_unconstrained(gains: GainParams, leaves=DEFAULT_LEAVES) -> dict:
    """Free parameters ``{leaf: array}`` whose :func:`to_gains` image is ``gains``.

    Positive leaves map by ``log``; alpha by ``softplus^-1(alpha - varrho/2 - floor)``, which needs
    ``gains`` to satisfy (9e) with margin above ``ALPHA_FLOOR``.
    """
    leaves = _check_leaves(leaves)
    out = {}
    for name in leaves:
        if name == "alpha":
            excess = jnp.asarray(gains.alpha) - _half_varrho(gains) - ALPHA_FLOOR
            if not bool(jnp.all(excess > 0)):
                raise ValueError("gains.alpha violates (9e) alpha > varrho/2 (+ floor): cannot parametrise it")
            out[name] = _softplus_inv(excess)
        else:
            out[name] = jnp.log(jnp.asarray(getattr(gains, name)))
    return out


def to_gains(params: dict, base: GainParams) -> GainParams:
    """Gains from free parameters: the tuned leaves replace those of ``base`` (see module docstring).

    Every output satisfies K1, K2, Q, D > 0 (diagonal) and (9e), whatever ``params`` is.
    """
    changes = {name: jnp.exp(u) for name, u in params.items() if name != "alpha"}
    new = dataclasses.replace(base, **changes)
    if "alpha" in params:
        u_alpha = params["alpha"]
    else:  # keep alpha's excess over varrho/2 at the base value, so (9e) survives K1, K2, Q moves
        u_alpha = jax.lax.stop_gradient(_softplus_inv(jnp.asarray(base.alpha) - _half_varrho(base) - ALPHA_FLOOR))
        if not any(k in params for k in ("k1", "k2", "q")):
            return new
    alpha = _half_varrho(new) + ALPHA_FLOOR + jax.nn.softplus(u_alpha)
    return dataclasses.replace(new, alpha=alpha)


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
    gains = to_gains(params, base.gains)
    names = set(params) | ({"alpha"} if {"k1", "k2", "q"} & set(params) else set())
    scn = dataclasses.replace(variants, gains=dataclasses.replace(variants.gains, **{n: getattr(gains, n) for n in names}))
    observer = tracking_observer(spec.weights)
    axes = batch_in_axes(scn, base)
    out = jax.vmap(lambda s: rollout(s, config, observer), in_axes=(axes,))(scn)
    costs = variant_cost(out.metrics, config, spec.weights)
    loss = aggregate(costs, spec.risk, spec.cvar_fraction) + adt_penalty(gains, spec.adt_limit, spec.adt_weight)
    aux = LossAux(costs, jnp.sum(out.metrics.diverged.astype(jnp.int32)), adt_threshold(gains).threshold, out.metrics.max_xi)
    return loss, aux


loss_jit = jax.jit(batch_loss, static_argnames=("config", "spec"))
"""``batch_loss`` compiled per (config, spec, shapes)."""

value_and_grad_jit = jax.jit(jax.value_and_grad(batch_loss, has_aux=True), static_argnames=("config", "spec"))
"""``(loss, aux), grad`` of :func:`batch_loss` with respect to the free parameters."""


def tune_config(t_final: float = 2.0, dt: float = 1e-3, save_every: int | None = None, **overrides) -> SimConfig:
    """A ``SimConfig`` for tuning: checkpointed chunks (memory ~ number of chunks) and the low
    divergence bound :data:`TUNE_DIVERGENCE_BOUND`. ``save_every`` defaults to ~sqrt(n_steps)."""
    n = int(round(t_final / dt))
    if save_every is None:  # the divisor of n nearest sqrt(n): O(sqrt(n)) memory, no remainder scan
        save_every = min((d for d in range(1, n + 1) if n % d == 0), key=lambda d: abs(d - math.sqrt(n)))
    kw = dict(dt=dt, t_final=t_final, save_every=save_every, checkpoint=True, divergence_bound=TUNE_DIVERGENCE_BOUND,
              metrics_start=0.0)
    kw.update(overrides)
    return SimConfig(**kw)


# ----------------------------------------------------------------------------------------------
# The optimiser loop
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """Settings of :func:`tune` (not traced).

    Attributes:
        leaves: gain leaves to tune (subset of :data:`TUNABLE`).
        n_train: size of the training pool of variants.
        n_test: size of the held-out test set (never trained on).
        batch_size: variants per step, drawn afresh from the pool each step (<= n_train).
        steps: optimiser steps.
        learning_rate: peak Adam step (in the free, mostly log, parameters).
        warmup_steps: linear warm-up; then cosine decay to ``final_lr_fraction`` of the peak.
        final_lr_fraction: end of the cosine schedule, relative.
        clip_norm: global-norm gradient clipping.
        spread: payload variants within +-spread of nominal.
        eval_every: evaluate the test set every this many steps (and at the end).
        patience: stop after this many evaluations without a test improvement (0: never stop early).
        adt_margin: the penalty acts once vartheta* > adt_margin * ADT(schedule).
        adt_weight: weight of that penalty.
        chatter_bound: N0 of Definition 1 for the schedule's ADT.
        risk: ``"mean"`` or ``"cvar"``; cvar_fraction: worst fraction averaged by CVaR.
        seed: PRNG seed (pools, mini-batches).
    """

    leaves: tuple = DEFAULT_LEAVES
    n_train: int = 64
    n_test: int = 32
    batch_size: int = 16
    steps: int = 100
    learning_rate: float = 0.05
    warmup_steps: int = 5
    final_lr_fraction: float = 0.1
    clip_norm: float = 1.0
    spread: float = 0.2
    eval_every: int = 5
    patience: int = 4
    adt_margin: float = 0.9
    adt_weight: float = 10.0
    chatter_bound: float = DEFAULT_CHATTER_BOUND
    risk: str = "mean"
    cvar_fraction: float = 0.2
    weights: CostWeights = CostWeights()
    seed: int = 0


def make_optimizer(settings: TuneSettings) -> optax.GradientTransformation:
    """Clip by global norm, then Adam on a warm-up + cosine-decay schedule."""
    decay = max(settings.steps, settings.warmup_steps + 1)
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=settings.learning_rate * 0.1 if settings.warmup_steps else settings.learning_rate,
        peak_value=settings.learning_rate, warmup_steps=settings.warmup_steps, decay_steps=decay,
        end_value=settings.learning_rate * settings.final_lr_fraction)
    return optax.chain(optax.clip_by_global_norm(settings.clip_norm), optax.adam(schedule))


def loss_spec(settings: TuneSettings, adt_schedule: Schedule) -> LossSpec:
    """The static loss description; the ADT limit is ``adt_margin`` times ``adt_schedule``'s ADT."""
    adt = schedule_average_dwell_time(adt_schedule, settings.chatter_bound)
    return LossSpec(settings.weights, settings.risk, settings.cvar_fraction, settings.adt_margin * adt, settings.adt_weight)


def _save_tree(path: Path, trees: dict, meta: dict) -> None:
    arrays = {}
    for name, tree in trees.items():
        for i, leaf in enumerate(jax.tree.leaves(tree)):
            arrays[f"{name}/{i}"] = np.asarray(jax.device_get(leaf))
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)
    path.with_suffix(".json").write_text(json.dumps(meta, indent=1))


def _load_tree(path: Path, templates: dict) -> tuple[dict, dict]:
    with np.load(path) as data:
        out = {}
        for name, template in templates.items():
            leaves, treedef = jax.tree.flatten(template)
            new = [jnp.asarray(data[f"{name}/{i}"], dtype=jnp.asarray(t).dtype) for i, t in enumerate(leaves)]
            out[name] = jax.tree.unflatten(treedef, new)
    return out, json.loads(path.with_suffix(".json").read_text())


CHECKPOINT_NAME = "checkpoint.npz"


class StepCheck(NamedTuple):
    """Re-check of gains at dt against dt/2 (issue item 5)."""

    stable: bool  # no variant diverged at dt nor at dt/2
    accurate: bool  # max |e(dt) - e(dt/2)| <= atol + rtol max |e|
    max_error_difference: float
    max_abs_error: float
    diverged_dt: int
    diverged_half_dt: int


def step_size_check(gains: GainParams, variants: Scenario, base: Scenario, config: SimConfig,
                    rtol: float = 1e-2, atol: float = 1e-4) -> StepCheck:
    """Run ``variants`` with ``gains`` at ``config.dt`` and at dt/2 (same save instants) and compare."""
    scn = dataclasses.replace(variants, gains=gains)
    runs = []
    for k in (1, 2):
        cfg = dataclasses.replace(config, dt=config.dt / k, save_every=config.save_every * k, checkpoint=False)
        axes = batch_in_axes(scn, base)
        fn = jax.jit(jax.vmap(lambda s, c=cfg: rollout(s, c, STANDARD), in_axes=(axes,)))
        runs.append(fn(scn))
    e1, e2 = (np.asarray(r.trajectory.error) for r in runs)
    d1, d2 = (int(np.sum(np.asarray(r.metrics.diverged))) for r in runs)
    n = min(e1.shape[1], e2.shape[1])
    diff = float(np.max(np.abs(e1[:, :n] - e2[:, :n])))
    scale = float(np.max(np.abs(e2[:, :n])))
    stable = d1 == 0 and d2 == 0 and np.all(np.isfinite(e1)) and np.all(np.isfinite(e2))
    return StepCheck(bool(stable), bool(stable and diff <= atol + rtol * scale), diff, scale, d1, d2)


@dataclasses.dataclass
class TuneResult:
    """What :func:`tune` returns (plain Python / NumPy, JSON-ready through :meth:`summary`)."""

    gains: GainParams  # best gains on the test set
    base_gains: GainParams
    params: dict
    history: list
    test_cost_before: float
    test_cost_after: float
    test_costs_before: np.ndarray
    test_costs_after: np.ndarray
    adt_threshold_before: float
    adt_threshold_after: float
    schedule_adt: float
    adt_satisfied: bool
    step_check: StepCheck | None
    stopped_early: bool
    steps_done: int
    n_diverged_test_before: int
    n_diverged_test_after: int

    def summary(self) -> dict:
        need = None if self.adt_satisfied else f"a schedule with average dwell time > {self.adt_threshold_after:.4g} s"
        return {
            "test_cost_before": self.test_cost_before,
            "test_cost_after": self.test_cost_after,
            "relative_improvement": 1.0 - self.test_cost_after / self.test_cost_before,
            "adt_policy": "penalty (keeps the given schedule feasible), hard-checked after tuning",
            "adt_threshold_before_s": self.adt_threshold_before,
            "adt_threshold_after_s": self.adt_threshold_after,
            "schedule_adt_s": float(self.schedule_adt) if math.isfinite(self.schedule_adt) else None,
            "adt_satisfied": self.adt_satisfied,
            "slower_schedule_needed": need,
            "step_check": None if self.step_check is None else self.step_check._asdict(),
            "stopped_early": self.stopped_early,
            "steps_done": self.steps_done,
            "n_diverged_test_before": self.n_diverged_test_before,
            "n_diverged_test_after": self.n_diverged_test_after,
        }


def tune(base: Scenario, config: SimConfig, settings: TuneSettings = TuneSettings(), *, out_dir=None,
         resume: bool = False, progress: bool = True, step_check: bool = True,
         stop_after: int | None = None, adt_schedule: Schedule | None = None) -> TuneResult:
    """Tune ``settings.leaves`` of ``base.gains`` over payload variants (see the module docstring).

    Args:
        base: nominal scenario (its gains are the starting point; its plant schedule sets the ADT limit).
        config: rollout config of the cost (use :func:`tune_config`).
        settings: optimiser and cost settings.
        out_dir: where ``checkpoint.npz``/``.json`` are written after every evaluation (None: nowhere).
        resume: continue from ``out_dir``'s checkpoint if there is one.
        progress: progress bar and evaluation lines on stderr.
        step_check: re-check the tuned gains at dt vs dt/2 on the test set.
        stop_after: take at most this many optimiser steps in this call, checkpoint and return
            (a time-boxed job; ``resume=True`` continues it exactly).
        adt_schedule: the schedule the tuned gains must keep ADT-feasible (default ``base``'s plant
            schedule; pass the deployment schedule when ``base`` uses a compressed training one).
    """
    s = settings
    leaves = _check_leaves(s.leaves)
    validate_config(config)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PhysicalPlausibilityWarning)  # e.g. the paper's phases 2 and 3
        validate_scenario(base)
    validate_options(base, config)
    if not CONTROLLERS[config.controller].adaptive:
        raise ValueError(f"SimConfig.controller={config.controller!r}: tune optimises the adaptive law's gains "
                         f"({', '.join(leaves)}), which the {config.controller} baseline does not use; tune the "
                         "'switched_adaptive' or 'single_mode_adaptive' controller (every other model option is accepted)")
    if not 1 <= s.batch_size <= s.n_train:
        raise ValueError(f"batch_size must lie in [1, n_train={s.n_train}]; got {s.batch_size}")
    if s.n_test < 1 or s.steps < 0:
        raise ValueError(f"n_test must be >= 1 and steps >= 0; got n_test={s.n_test}, steps={s.steps}")
    adt_schedule = base.plant_schedule if adt_schedule is None else adt_schedule
    spec = loss_spec(s, adt_schedule)
    key = jax.random.PRNGKey(s.seed)
    k_train, k_test, k_batches = jax.random.split(key, 3)
    train = with_vehicles(base, sample_payload_variants(k_train, base.vehicle, s.n_train, s.spread))
    test = with_vehicles(base, sample_payload_variants(k_test, base.vehicle, s.n_test, s.spread))
    optimizer = make_optimizer(s)
    params = to_unconstrained(base.gains, leaves)
    opt_state = optimizer.init(params)

    def evaluate(p):
        loss, aux = loss_jit(p, test, base, config, spec)
        return float(loss), np.asarray(aux.costs), float(aux.adt_threshold), int(aux.n_diverged)

    test_before, costs_before, adt_before, div_before = evaluate(params)
    best = {"params": params, "test": test_before, "step": 0}
    history: list = [{"step": 0, "test_cost": test_before, "adt_threshold_s": adt_before}]
    start, bad_evals, stopped = 0, 0, False

    ckpt = None if out_dir is None else Path(out_dir) / CHECKPOINT_NAME
    if resume and ckpt is not None and ckpt.exists():
        trees, meta = _load_tree(ckpt, {"params": params, "opt_state": opt_state, "best": params})
        if meta.get("settings") != _settings_json(s):
            raise ValueError(f"{ckpt} was written with other settings; resume needs the same ones")
        params, opt_state = trees["params"], trees["opt_state"]
        best = {"params": trees["best"], "test": meta["best_test"], "step": meta["best_step"]}
        history, start, bad_evals = meta["history"], meta["step"], meta["bad_evals"]
        test_before, adt_before = meta["test_cost_before"], meta["adt_threshold_before"]
        stopped = meta.get("stopped", False)

    def save():
        if ckpt is None:
            return
        ckpt.parent.mkdir(parents=True, exist_ok=True)
        _save_tree(ckpt, {"params": params, "opt_state": opt_state, "best": best["params"]},
                   {"step": k + 1, "history": history, "best_test": best["test"], "best_step": best["step"],
                    "bad_evals": bad_evals, "stopped": stopped, "test_cost_before": test_before,
                    "adt_threshold_before": adt_before, "settings": _settings_json(s)})

    bar = Progress(s.steps, "steps", done=start, enabled=progress)
    end = s.steps if stop_after is None else min(s.steps, start + stop_after)
    for k in range(start, end):
        if stopped:
            break
        idx = jax.random.choice(jax.random.fold_in(k_batches, k), s.n_train, (s.batch_size,), replace=False)
        v = train.vehicle
        batch = with_vehicles(base, dataclasses.replace(v, mass=v.mass[idx], inertia=v.inertia[idx]))
        (loss, aux), grad = value_and_grad_jit(params, batch, base, config, spec)
        gnorm = float(optax.tree.norm(grad))
        finite = math.isfinite(float(loss)) and math.isfinite(gnorm)
        if finite:  # never let a non-finite gradient into Adam's moments
            updates, opt_state = optimizer.update(grad, opt_state, params)
            params = optax.apply_updates(params, updates)
        rec = {"step": k + 1, "train_cost": float(loss), "grad_norm": gnorm, "n_diverged_train": int(aux.n_diverged),
               "adt_threshold_s": float(aux.adt_threshold), "skipped_nonfinite": not finite}
        text = f"train {float(loss):.5g} |g| {gnorm:.3g} div {int(aux.n_diverged)}"
        last = k + 1 == s.steps
        if (k + 1) % s.eval_every == 0 or last:
            test_cost, _, adt_now, _ = evaluate(params)
            rec["test_cost"] = test_cost
            rec["adt_threshold_s"] = adt_now
            if test_cost < best["test"]:
                best, bad_evals = {"params": params, "test": test_cost, "step": k + 1}, 0
            else:
                bad_evals += 1
            stopped = s.patience > 0 and bad_evals >= s.patience
            text += f" test {test_cost:.5g} (best {best['test']:.5g} @ {best['step']})"
            history.append(rec)
            bar.update(k + 1, text, force=True)
            save()
        else:
            history.append(rec)
            bar.update(k + 1, text)
            if k + 1 == end:
                save()
    steps_done = history[-1]["step"] if history else 0

    gains = to_gains(best["params"], base.gains)
    test_after, costs_after, adt_after, div_after = evaluate(best["params"])
    sched = schedule_average_dwell_time(adt_schedule, s.chatter_bound)
    adt_ok = bool(adt_after < sched)
    check = step_size_check(gains, test, base, dataclasses.replace(config, save_every=max(1, config.save_every)))\
        if step_check else None
    if progress:
        print(f"tune: test cost {test_before:.5g} -> {test_after:.5g}; vartheta* {adt_before:.4g} -> {adt_after:.4g} s "
              f"(schedule ADT {sched:.4g} s: {'feasible' if adt_ok else 'needs a slower schedule'})"
              + ("" if check is None else f"; dt vs dt/2: stable {check.stable}, accurate {check.accurate} "
                 f"(max diff {check.max_error_difference:.2e})"), file=sys.stderr)
    return TuneResult(gains, base.gains, best["params"], history, test_before, test_after, costs_before, costs_after,
                      adt_before, adt_after, sched, adt_ok, check, stopped, steps_done, div_before, div_after)


def _settings_json(s: TuneSettings) -> dict:
    d = dataclasses.asdict(s)
    d["leaves"] = list(d["leaves"])
    d["weights"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["weights"].items()}
    return json.loads(json.dumps(d))
