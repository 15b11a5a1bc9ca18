"""The tuning loop: variant pools from a sweep spec, optax optimiser on the mission objective,
selection on a validation pool, checkpoint and resume, the dt vs dt/2 re-check, and the held-out
verdict (see :mod:`quadswitch_jax.tune`)."""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from quadswitch_jax.sim import scenario_files
from quadswitch_jax.analysis.margin import margin_holds, phase_edges
from quadswitch_jax.controllers import CONTROLLERS
from quadswitch_jax.core.checks import SEED_LIMIT
from quadswitch_jax.sim.params import PhysicalPlausibilityWarning, Scenario, SimConfig, parameter_group, with_controller_group, with_parameter_group
from quadswitch_jax.core.switching import (
    DEFAULT_CHATTER_BOUND,
    dwell_time_suffices,
    schedule_average_dwell_time,
)
from quadswitch_jax.sim.validation import validate
from quadswitch_jax.progress import Progress
from quadswitch_jax.sim.compile_options import compile_ahead
from quadswitch_jax.tune.pools import SEED_OFFSETS, check_pools, early_config, mission_config, sample_pool
from quadswitch_jax.tune.checkpoint import (
    CHECKPOINT_NAME,
    StepCheck,
    load_checkpoint,
    save_checkpoint,
    step_size_check,
)
from quadswitch_jax.tune.mission import (
    OBJECTIVE_METRICS,
    MissionLoss,
    MissionWeights,
    mission_loss_jit,
    mission_value_and_grad_jit,
    noise_std,
    variant_metrics,
)
from quadswitch_jax.tune.reparam import (
    check_leaves,
    default_leaves,
    to_gains,
    to_unconstrained,
    tunable_leaves,
    with_tuned,
)
from quadswitch_jax.tune.verdict import (
    DEFAULT_GUARDS,
    SATURATION_LIMITS,
    Verdict,
    validation_guards,
    margin_report,
    realistic_setup,
    reported_metrics,
    thrust_limits,
    verdict_from_summaries,
    write_verdict,
)



@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """Settings of :func:`tune` (not traced). The CLI's defaults are these.

    Attributes:
        leaves: gain leaves to tune (None: the controller's default, :func:`~quadswitch_jax.tune.reparam.default_leaves`).
        n_train: training pool (variants of the spec, seed ``seed``).
        n_val: validation pool (seed ``seed + 1``): early stopping, guards and the choice of the gains.
        n_early: the early check: each candidate the selection would choose must not diverge on more of these
            variants (seed ``seed + 3``) than the base gains in the run before the gradient's start
            (``SimConfig.gradient_start`` of :func:`mission_config`: the take-off, which the gradient does not
            see; forward only, so many variants are cheap); 0: off.
        n_test: held-out sweep of the verdict (seed ``seed + 2``), base and tuned gains on the same variants; 0: none.
        batch_size: variants per optimiser step, drawn afresh from the training pool (<= n_train).
        steps: optimiser steps.
        learning_rate: peak Adam step (in the free, mostly log, parameters).
        warmup_steps: linear warm-up; then cosine decay to ``final_lr_fraction`` of the peak.
        final_lr_fraction: end of the cosine schedule, relative.
        clip_norm: global-norm gradient clipping.
        eval_every: evaluate the validation pool every this many steps (and at the end).
        patience: stop after this many evaluations without a better passing validation loss (0: never).
        adt_margin: the ADT penalty acts once vartheta* > adt_margin * ADT(schedule) (switched controllers).
        adt_weight: weight of that penalty.
        chatter_bound: N0 of Definition 1 for the schedule's ADT.
        risk: ``"mean"`` or ``"cvar"``; cvar_fraction: worst fraction averaged by CVaR.
        weights: the mission objective's weights (:class:`~quadswitch_jax.tune.mission.MissionWeights`).
        guards: metrics (sweep columns) that must not get worse, on validation and in the verdict.
        guard_tolerance: their q50 and q99 may rise by at most this (relative) or their absolute floor.
        margin: the chosen gains' largest stable control period must be at least this many times dt in every
            payload phase the schedule visits (the analysis' edge, checked for each candidate that would be
            chosen and reported in the verdict; 0: not checked).
        noise_headroom: k of the noise headroom term (:func:`~quadswitch_jax.tune.mission.noise_headroom`):
            at each phase's hover the rotor commands +- k times their std under the sensor noise (the
            scenario's with noisy sensors, else the realistic preset the verdict uses) must stay inside the
            headroom band; 0: off.
        verdict_realism: the verdict also runs the held-out variants under realistic sensing and rotor
            actuation (:func:`~quadswitch_jax.tune.verdict.realistic_setup`), with the saturation limits.
        seed: base seed of the pools and mini-batches.
    """

    leaves: tuple | None = None
    n_train: int = 64
    n_val: int = 32
    n_early: int = 1024
    n_test: int = 1000
    batch_size: int = 16
    steps: int = 100
    learning_rate: float = 0.05
    warmup_steps: int = 5
    final_lr_fraction: float = 0.1
    clip_norm: float = 1.0
    eval_every: int = 5
    patience: int = 4
    adt_margin: float = 0.9
    adt_weight: float = 10.0
    chatter_bound: float = DEFAULT_CHATTER_BOUND
    risk: str = "mean"
    cvar_fraction: float = 0.2
    weights: MissionWeights = MissionWeights()
    guards: tuple = DEFAULT_GUARDS
    guard_tolerance: float = 0.05
    margin: float = 3.0
    noise_headroom: float = 1.25
    verdict_realism: bool = True
    seed: int = 0

    def validate(self) -> None:
        """Raise ``ValueError`` naming the setting and its rule (before any work)."""
        def integer(name, low):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"TuneSettings.{name} must be an integer >= {low}; got {v!r}")

        for name, low in (("n_train", 1), ("n_val", 1), ("n_early", 0), ("n_test", 0), ("batch_size", 1), ("steps", 0),
                          ("warmup_steps", 0), ("eval_every", 1), ("patience", 0), ("seed", 0)):
            integer(name, low)
        if self.seed + max(SEED_OFFSETS.values()) >= SEED_LIMIT:
            raise ValueError(f"TuneSettings.seed must be below 2**32 - {max(SEED_OFFSETS.values())} (the pools use seed + "
                             f"{tuple(SEED_OFFSETS.values())}, seeds are 32-bit); got {self.seed}")
        if self.batch_size > self.n_train:
            raise ValueError(f"TuneSettings.batch_size must lie in [1, n_train={self.n_train}]; got {self.batch_size}")
        for name, ok, rule in (("learning_rate", self.learning_rate > 0, "> 0"), ("clip_norm", self.clip_norm > 0, "> 0"),
                               ("final_lr_fraction", 0 <= self.final_lr_fraction <= 1, "in [0, 1]"),
                               ("adt_margin", 0 < self.adt_margin <= 1, "in (0, 1]"), ("adt_weight", self.adt_weight >= 0, ">= 0"),
                               ("chatter_bound", self.chatter_bound >= 1, ">= 1"),
                               ("cvar_fraction", 0 < self.cvar_fraction <= 1, "in (0, 1]"),
                               ("guard_tolerance", self.guard_tolerance >= 0, ">= 0"),
                               ("margin", self.margin >= 0, ">= 0"),
                               ("noise_headroom", self.noise_headroom >= 0, ">= 0")):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and ok):
                raise ValueError(f"TuneSettings.{name} must be a finite number {rule}; got {value!r}")
        if not isinstance(self.verdict_realism, bool):
            raise ValueError(f"TuneSettings.verdict_realism must be True or False; got {self.verdict_realism!r}")
        if self.risk not in ("mean", "cvar"):
            raise ValueError(f"TuneSettings.risk must be 'mean' or 'cvar'; got {self.risk!r}")
        unknown = [g for g in self.guards if g not in OBJECTIVE_METRICS]
        if unknown:  # guards are enforced on validation too, from the objective's metrics
            raise ValueError(f"TuneSettings.guards names metrics the tuner does not measure {unknown}; known: {list(OBJECTIVE_METRICS)}")


def make_optimizer(settings: TuneSettings) -> optax.GradientTransformation:
    """Clip by global norm, then Adam on a warm-up + cosine-decay schedule."""
    decay = max(settings.steps, settings.warmup_steps + 1)
    schedule = optax.warmup_cosine_decay_schedule(
        init_value=settings.learning_rate * 0.1 if settings.warmup_steps else settings.learning_rate,
        peak_value=settings.learning_rate, warmup_steps=settings.warmup_steps, decay_steps=decay,
        end_value=settings.learning_rate * settings.final_lr_fraction)
    return optax.chain(optax.clip_by_global_norm(settings.clip_norm), optax.adam(schedule))


def _take(tree, idx):
    """Rows ``idx`` of every leaf, taken on the host: indexing JAX arrays would compile a gather per leaf shape
    (about 2 s of every tuning run)."""
    idx = np.asarray(idx)
    return jax.tree.map(lambda x: np.asarray(x)[idx], tree)


@dataclasses.dataclass
class TuneResult:
    """What :func:`tune` returns (plain Python / NumPy, JSON-ready through :meth:`summary`).

    ``gains`` are the chosen gains of ``group``: the best validation loss among the evaluations that
    pass the guards on the validation pool (the base gains when none does, ``chose_base``). The
    improvement to report is the verdict's, a held-out sweep of the mission, not the loss."""

    controller: str
    group: str
    leaves: tuple
    gains: object
    base_gains: object
    params: dict
    history: list
    val_loss_before: float
    val_loss_after: float
    best_step: int
    chose_base: bool
    adt_threshold_before: float
    adt_threshold_after: float
    schedule_adt: float
    adt_satisfied: bool
    step_check: StepCheck | None
    stopped_early: bool
    steps_done: int
    verdict: Verdict | None
    verdict_columns: tuple | None  # (base columns, tuned columns) of the held-out sweeps
    objective: str

    def summary(self) -> dict:
        need = None if self.adt_satisfied else f"a schedule with average dwell time > {self.adt_threshold_after:.4g} s"
        finite = lambda x: float(x) if math.isfinite(x) else None  # noqa: E731
        return {
            "controller": self.controller, "gains_group": self.group, "leaves": list(self.leaves),
            "objective": self.objective,
            "validation_loss_before": self.val_loss_before, "validation_loss_after": self.val_loss_after,
            "best_step": self.best_step, "chose_base_gains": self.chose_base,
            "adt_policy": "penalty (keeps the schedule's ADT feasible), hard-checked after tuning",
            "adt_threshold_before_s": finite(self.adt_threshold_before),
            "adt_threshold_after_s": finite(self.adt_threshold_after),
            "schedule_adt_s": finite(self.schedule_adt), "adt_satisfied": self.adt_satisfied,
            "slower_schedule_needed": need,
            "step_check": None if self.step_check is None else self.step_check._asdict(),
            "stopped_early": self.stopped_early, "steps_done": self.steps_done,
            "verdict": None if self.verdict is None else self.verdict.to_dict(),
        }


def _schedule_adt(base: Scenario, spec, config: SimConfig, chatter_bound: float) -> float:
    """The ADT the tuned gains must respect: the spec's dwell time for random schedules, else the base
    plant schedule's (switches before t_final)."""
    if spec is not None and spec.schedule is not None:
        return float(spec.schedule.dwell_time)
    return schedule_average_dwell_time(base.plant_schedule, chatter_bound, config.t_final)


class TuneInputs(NamedTuple):
    """What :func:`check_tune_inputs` found valid: the base scenario (holding the controller's own group), the
    resolved spec, the tuned leaves and the realistic verdict's (scenario, config) (None: off)."""

    base: Scenario
    spec: object
    leaves: tuple
    realistic: tuple | None


def check_tune_inputs(base: Scenario, config: SimConfig, settings: TuneSettings, spec=None) -> TuneInputs:
    """Every check of a tuning run, before any work (``ValueError`` naming the setting or parameter): the
    settings, the mission, the spec, the tuned leaves (the controller's ``tunable``; not sampled by the spec),
    every variant of every pool and of the realistic verdict. ``quadswitch tune`` runs it before it claims
    ``--out``, then passes the result to :func:`tune` (``checked=``)."""
    from quadswitch_jax.sweep import DEFAULT_SPEC, check_variants, spec_from_dict, validate_spec

    s = settings
    s.validate()
    validate(base, config, notes=[])  # non-physical inertias (e.g. the paper's phases 2 and 3) are accepted here
    base = with_controller_group(base, config.controller)  # a controller's own group: in the tree the tuner replaces
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PhysicalPlausibilityWarning)
        spec = validate_spec(spec_from_dict(DEFAULT_SPEC) if spec is None else spec, base, config, probe=0)  # check_pools
    controller = CONTROLLERS[config.controller]
    group = controller.gains_group
    leaves = check_leaves(default_leaves(controller.name) if s.leaves is None else s.leaves, tunable_leaves(controller.name))
    moved = set(leaves) | ({"alpha"} if group == "gains" and {"k1", "k2", "q"} & set(leaves) else set())  # alpha follows varrho
    sampled = sorted(path for path, _ in spec.params if path.split("[")[0] in {f"{group}.{leaf}" for leaf in moved})
    if sampled:
        raise ValueError(f"the spec samples {sampled}, which the tuner sets (tuned, or alpha following varrho/2 when "
                         "K1, K2 or Q are tuned); leave them out of the spec or of the tuned leaves")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PhysicalPlausibilityWarning)
        check_pools(spec, base, config, s)  # every variant of every pool, before any work
    # the realistic verdict's (scenario, config); None: off, or tuned under realistic sensing and rotors already
    realistic = realistic_setup(base, config) if s.verdict_realism and s.n_test > 0 else None
    if realistic is not None:
        try:
            validate(*realistic, notes=[])
            check_variants(spec, realistic[0], realistic[1], s.n_test, s.seed + SEED_OFFSETS["test"],
                           what="variants of the realistic verdict (sensors realistic, actuation rotors)")
        except ValueError as err:
            raise ValueError(f"{err} (TuneSettings.verdict_realism / --verdict-realism off skips that verdict)") from None
    return TuneInputs(base, spec, leaves, realistic)


def tune(base: Scenario, config: SimConfig, settings: TuneSettings = TuneSettings(), *, spec=None, out_dir=None,
         resume: bool = False, progress: bool = True, step_check: bool = True, stop_after: int | None = None,
         plots: bool = True, devices=None, checked: TuneInputs | None = None) -> TuneResult:
    """Tune the gains of ``config.controller`` on the mission ``(base, config)`` over the variants of ``spec``.

    Args:
        base: the mission's scenario (its gains are the starting point and the verdict's baseline).
        config: the mission's config as a user runs it (``quadswitch simulate`` / ``sweep``): horizon,
            dt, transient window, model options. The tuner differentiates :func:`mission_config` of it.
        settings: pools, optimiser, objective, guards.
        spec: a :class:`~quadswitch_jax.sweep.SweepSpec` (default the sweep's: masses and inertias +-20 %).
        out_dir: checkpoint (``checkpoint.npz``/``.json``) after every evaluation, the verdict's files.
        resume: continue from ``out_dir``'s checkpoint (same settings and spec).
        progress: progress bar on stderr.
        step_check: re-check the chosen gains at dt vs dt/2 on validation variants.
        stop_after: take at most this many optimiser steps in this call, checkpoint and return without a
            verdict (a time-boxed job; ``resume=True`` continues it exactly).
        plots: the verdict's figure.
        devices: devices of the held-out sweeps and of the training's and validation's variant blocks (default all;
            the mini-batch, pools and early check split in one block per device when the device count divides them).
            The tuned gains depend on the device count by float rounding only; a resume needs the same count.
        checked: the :func:`check_tune_inputs` of these same arguments, already run (None: run here).
    """
    from quadswitch_jax.sweep import run_sweep, spec_to_dict
    from quadswitch_jax.sweep.blocks import device_tuple

    s = settings
    base, spec, leaves, realistic = checked if checked is not None else check_tune_inputs(base, config, s, spec)
    controller = CONTROLLERS[config.controller]
    group = controller.gains_group
    train_cfg = mission_config(config, s.weights)
    schedule_adt = _schedule_adt(base, spec, config, s.chatter_bound)
    switched = controller.switched and group == "gains"
    loss_spec = MissionLoss(s.weights, group, s.risk, s.cvar_fraction,
                            s.adt_margin * schedule_adt if switched else math.inf, s.adt_weight,
                            noise_std(base, config) if s.noise_headroom > 0 else None, float(s.noise_headroom))

    # the pools' and mini-batches' variants split over the devices (one block each, mission.over_devices): on CPU
    # each host device is a core, and a vmapped rollout of 8 variants costs about what one of 16 does
    split = device_tuple(devices)
    train = sample_pool(spec, base, s.seed + SEED_OFFSETS["train"], s.n_train)
    val = sample_pool(spec, base, s.seed + SEED_OFFSETS["validation"], s.n_val)
    early_cfg = early_config(train_cfg)
    early = sample_pool(spec, base, s.seed + SEED_OFFSETS["early"], s.n_early) if s.n_early and early_cfg else None
    base_group = parameter_group(base, group)
    # The parameters and the optimiser's state live on the host (NumPy) between steps: an update from a gradient split
    # over devices comes back placed on their mesh, part of an argument's type, so the second step would compile the
    # gradient again (the first validation after it the validation loss): ~20 s on two host devices (docs/benchmarks.md).
    params = jax.device_get(to_unconstrained(base_group, leaves))
    dtype = jnp.asarray(base.vehicle.mass).dtype
    # the gradient compiles in a thread beside the reference metrics and the first validation (in line on resume)
    gradient_compiled = (compile_ahead(mission_value_and_grad_jit, params, _take(train, np.arange(s.batch_size)),
                                       np.zeros((s.batch_size, len(OBJECTIVE_METRICS)), dtype),
                                       base, train_cfg, loss_spec, devices=split)
                         if not resume and s.steps > 0 and stop_after != 0 else None)
    early_base_diverged = None if early is None else int(variant_metrics(early, base, early_cfg, devices=split)[1].sum())
    ref_train, ref_train_div = variant_metrics(train, base, train_cfg, s.weights.growth_threshold, split)
    ref_val, ref_val_div = variant_metrics(val, base, train_cfg, s.weights.growth_threshold, split)
    for ref, div in ((ref_train, ref_train_div), (ref_val, ref_val_div)):  # a base variant that diverged has no reference
        if div.any():
            ref[div] = np.median(ref[~div], axis=0) if (~div).any() else 1.0
    ref_train_j = jnp.asarray(ref_train, dtype)
    ref_val_j = jnp.asarray(ref_val, dtype)

    def with_gains(p) -> Scenario:
        return with_parameter_group(base, group, to_gains(p, base_group))

    def margin_ok(p) -> bool:
        """The stability margin of a candidate the selection would choose (TuneSettings.margin)."""
        return not s.margin or margin_holds(with_gains(p), config, s.margin)[0]

    def early_ok(p) -> bool:
        """The early check of a candidate the selection would choose (TuneSettings.n_early)."""
        if early is None:
            return True
        diverged = variant_metrics(with_tuned(p, early, base, group)[0], base, early_cfg, devices=split)[1]
        return int(diverged.sum()) <= early_base_diverged

    optimizer = make_optimizer(s)
    opt_state = jax.device_get(optimizer.init(params))

    def evaluate(p):
        loss, aux = mission_loss_jit(p, val, ref_val_j, base, train_cfg, loss_spec, devices=split)
        metrics, diverged = np.asarray(aux.metrics), np.asarray(aux.diverged)
        failed = validation_guards(metrics, diverged, ref_val, ref_val_div, s.guards, s.guard_tolerance)
        return float(loss), float(aux.adt_threshold), failed, metrics

    val_before, adt_before, _, _ = evaluate(params)
    best = {"params": params, "val": val_before, "step": 0}
    history: list = [{"step": 0, "validation_loss": val_before, "adt_threshold_s": adt_before, "guards_failed": []}]
    start, bad_evals, stopped = 0, 0, False
    identity = json.loads(json.dumps({  # JSON-canonical: what a checkpoint records reads back equal
        "settings": settings_to_dict(s), "spec": spec_to_dict(spec), "controller": controller.name, "leaves": list(leaves),
        "config": dataclasses.asdict(config), "base_scenario": scenario_files.scenario_to_dict(base),
        "dtype": str(dtype), "devices": len(split)}))

    ckpt = None if out_dir is None else Path(out_dir) / CHECKPOINT_NAME
    if resume and (ckpt is None or not ckpt.exists()):
        raise ValueError(f"resume: no checkpoint {CHECKPOINT_NAME} in {out_dir} to continue (leave --resume out to start)")
    if resume:
        trees, meta = load_checkpoint(ckpt, {"params": params, "opt_state": opt_state, "best": params})
        if meta.get("identity") != identity:
            differs = sorted(k for k in identity if meta.get("identity", {}).get(k) != identity[k])
            raise ValueError(f"{ckpt} was written by another tuning run ({', '.join(differs)} differ); "
                             "resume needs the same settings, spec, controller, config, base scenario, dtype and device count "
                             "(--host-devices)")
        params, opt_state = trees["params"], trees["opt_state"]
        best = {"params": trees["best"], "val": meta["best_val"], "step": meta["best_step"]}
        history, start, bad_evals, stopped = meta["history"], meta["step"], meta["bad_evals"], meta["stopped"]

    def save(step):
        if ckpt is None:
            return
        ckpt.parent.mkdir(parents=True, exist_ok=True)
        save_checkpoint(ckpt, {"params": params, "opt_state": opt_state, "best": best["params"]},
                   {"step": step, "history": history, "best_val": best["val"], "best_step": best["step"],
                    "bad_evals": bad_evals, "stopped": stopped, "identity": identity})

    if gradient_compiled is not None:
        gradient_compiled.result()  # compiled (or its error raised here); the loop's calls find it in JAX's caches
    key = jax.random.key(s.seed)
    bar = Progress(s.steps, "steps", done=start, enabled=progress)
    end = s.steps if stop_after is None else min(s.steps, start + stop_after)
    for k in range(start, end):
        if stopped:
            break
        idx = jax.random.choice(jax.random.fold_in(key, k), s.n_train, (s.batch_size,), replace=False)
        (loss, aux), grad = mission_value_and_grad_jit(params, _take(train, idx), _take(ref_train_j, idx), base, train_cfg,
                                                       loss_spec, devices=split)
        gnorm = float(optax.tree.norm(grad))
        finite = math.isfinite(float(loss)) and math.isfinite(gnorm)
        if finite:  # never let a non-finite gradient into Adam's moments
            updates, opt_state = optimizer.update(grad, opt_state, params)
            params, opt_state = jax.device_get((optax.apply_updates(params, updates), opt_state))
        rec = {"step": k + 1, "train_loss": float(loss), "grad_norm": gnorm,
               "n_diverged_train": int(np.sum(np.asarray(aux.diverged))), "adt_threshold_s": float(aux.adt_threshold),
               "skipped_nonfinite": not finite}
        text = f"train {float(loss):.4g} |g| {gnorm:.3g}"
        if (k + 1) % s.eval_every == 0 or k + 1 == s.steps:
            val_loss, adt_now, failed, _ = evaluate(params)
            if not failed and val_loss < best["val"] and not margin_ok(params):
                failed = [*failed, "stability_margin"]
            if not failed and val_loss < best["val"] and not early_ok(params):
                failed = [*failed, "early_divergence"]
            rec.update(validation_loss=val_loss, adt_threshold_s=adt_now, guards_failed=failed)
            if not failed and val_loss < best["val"]:
                best, bad_evals = {"params": params, "val": val_loss, "step": k + 1}, 0
            else:
                bad_evals += 1
            stopped = s.patience > 0 and bad_evals >= s.patience
            text += f" val {val_loss:.4g}{' guard ' + ','.join(failed) if failed else ''} (best {best['val']:.4g} @ {best['step']})"
            history.append(rec)
            bar.update(k + 1, text, force=True)
            save(k + 1)
        else:
            history.append(rec)
            bar.update(k + 1, text)
            if k + 1 == end:
                save(k + 1)
    bar.close()
    steps_done = history[-1]["step"]
    finished = stopped or steps_done >= s.steps

    gains = to_gains(best["params"], base_group)
    # the best's validation loss and ADT threshold as its evaluation recorded them (also in a resumed history)
    chosen = next(r for r in history if r["step"] == best["step"] and "validation_loss" in r)
    val_after, adt_after = best["val"], chosen["adt_threshold_s"]
    adt_ok = bool(dwell_time_suffices(schedule_adt, adt_after)) if switched else True
    check = None
    if step_check and finished:
        few = _take(val, np.arange(min(4, s.n_val)))
        tuned_val, _ = with_tuned(best["params"], few, base, group)
        check = step_size_check(tuned_val, base, train_cfg)
    verdict = columns = None
    if finished and s.n_test > 0:
        seed = s.seed + SEED_OFFSETS["test"]
        tuned_base = with_parameter_group(base, group, gains)
        adt = {"base_s": adt_before, "tuned_s": adt_after, "schedule_s": schedule_adt, "respected": adt_ok} if switched else {}

        def judged(scenario, cfg, adt):
            scenarios = (scenario, with_parameter_group(scenario, group, gains))
            runs = [run_sweep(spec, s.n_test, seed, cfg, scn, progress=progress, devices=devices) for scn in scenarios]
            # with rotors the actuator bounds the thrust and the saturation fraction is the measure; elsewhere the
            # command itself must stay within four rotors' thrust
            limits = (dict(SATURATION_LIMITS) if cfg.actuation == "rotors"
                      else thrust_limits(float(np.max(np.asarray(base.actuator.rotor_thrust_max)))))
            v = verdict_from_summaries(runs[0].summary, runs[1].summary, seed=seed, guards=s.guards,
                                       tolerance=s.guard_tolerance, adt=adt, metrics=reported_metrics(cfg.actuation),
                                       limits=limits, options={"sensors": cfg.sensors, "actuation": cfg.actuation})
            return v, (runs[0].columns, runs[1].columns)

        verdict, columns = judged(base, config, adt)
        if realistic is not None:
            verdict.realistic = judged(*realistic, {})[0]
        if s.margin:
            edges = [phase_edges(scn, config, s.margin) for scn in (base, tuned_base)]
            verdict.margin = margin_report(*edges, config.dt, s.margin)
        if out_dir is not None:
            write_verdict(verdict, *columns, Path(out_dir), plots=plots)
    return TuneResult(controller.name, group, leaves, gains, base_group, best["params"], history, val_before, val_after,
                      best["step"], best["step"] == 0, adt_before, adt_after, schedule_adt, adt_ok, check,
                      stopped, steps_done, verdict, columns, s.weights.describe())


def settings_to_dict(s: TuneSettings) -> dict:
    d = dataclasses.asdict(s)
    return json.loads(json.dumps(d, default=list))
