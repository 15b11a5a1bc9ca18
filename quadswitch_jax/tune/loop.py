"""The tuning loop: variants, optax optimiser, held-out evaluation, early stopping, checkpoint and resume,
the dt vs dt/2 re-check, and the result record (see :mod:`quadswitch_jax.tune`)."""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from quadswitch_jax.controllers import CONTROLLERS
from quadswitch_jax.core.metrics import STANDARD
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
    schedule_average_dwell_time,
)
from quadswitch_jax.core.validation import (
    validate_config,
    validate_options,
    validate_scenario,
)
from quadswitch_jax.progress import Progress
from quadswitch_jax.tune.cost import (
    CostWeights,
    LossSpec,
    loss_jit,
    value_and_grad_jit,
)
from quadswitch_jax.tune.reparam import (
    DEFAULT_LEAVES,
    _check_leaves,
    to_gains,
    to_unconstrained,
)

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
        if meta.get("settings") != settings_to_dict(s):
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
                    "adt_threshold_before": adt_before, "settings": settings_to_dict(s)})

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


def settings_to_dict(s: TuneSettings) -> dict:
    d = dataclasses.asdict(s)
    d["leaves"] = list(d["leaves"])
    d["weights"] = {k: list(v) if isinstance(v, tuple) else v for k, v in d["weights"].items()}
    return json.loads(json.dumps(d))

