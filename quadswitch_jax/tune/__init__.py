"""Gradient-based gain tuning through the simulator, judged on the mission the user evaluates (optax).

The tuner moves a chosen subset of a controller's gain leaves (the adaptive law's K1, K2, D, alpha by
default; a baseline's Kp, Kd, Ki) by ``jax.grad`` through the whole closed-loop rollout of the mission.

* **Objective** (:mod:`.mission`, the default and the only one :func:`tune` optimises): the metrics a
  user reads of a sweep of the mission -- RMS of each error coordinate and the largest attitude error
  after the transient window, with peak thrust and effort available as terms -- on the scenario's own
  horizon, schedule and disturbances, streamed (no stored trajectories) with a checkpoint per chunk of
  ~sqrt(n) steps (memory ~ sqrt(n)). Each term is relative to the base gains on the same variant; a
  hinge on the guarded metrics (attitude RMS and maximum by default) pushes back before they get worse.
  The weights are :class:`MissionWeights` (stated in ``quadswitch tune --help`` and docs/tuning.md).
* **Variants** come from a :class:`~quadswitch_jax.sweep.SweepSpec`, drawn by the sweep's own sampler
  (:func:`sample_pool`): training (seed), validation (seed + 1) and the held-out verdict (seed + 2).
* **Constraints by construction** (:func:`to_gains`): K1, K2, Q, D, the boundary layer (and the
  baselines' Kp, Kd, Ki) are ``exp`` of free parameters; alpha = varrho_sigma / 2 + floor + softplus(u),
  so (9e) holds for every parameter value, also when K1, K2, Q move varrho.
* **ADT policy** (switching law (10)): a penalty ``adt_weight * max(vartheta*/limit - 1, 0)^2`` with
  ``limit = adt_margin * ADT(schedule)`` (the spec's dwell time for random schedules); after tuning the
  hard constraint vartheta* < ADT is checked and reported.
* **Selection** on the validation pool: the best validation loss among the evaluations whose guards hold
  there (q50/q99 within the tolerance of the base gains'; no more divergences); early stopping.
* **Verdict** (:mod:`.verdict`): a held-out sweep (:func:`~quadswitch_jax.sweep.run_sweep`, full mission)
  of the base and the chosen gains on the same variants; ``evaluation.json``/``.md``/``.png``; the
  reported improvement is the sweep's median RMS e_z, and a failed guard is said in the last line.
* **Divergence**: the tuner's config uses a low bound (:data:`TUNE_DIVERGENCE_BOUND`) so that a frozen
  diverging variant stays finite and its zero cotangent stays zero (a NaN in the unselected branch of
  the core's ``where`` would otherwise poison the gradient).
* Checkpoint and resume (one atomic ``.npz`` with its JSON metadata, no pickle), refused when settings, spec,
  controller, config, base scenario or dtype differ.

:mod:`.tracking_cost` keeps the earlier short-horizon tracking cost (:func:`batch_loss`: time-averaged e^T W e
plus effort and a growth hinge) as a library function, used by the gradient benchmark and the gradient
tests; it is not what :func:`tune` optimises (a 5 s proxy of it made the 60 s mission worse: docs/tuning.md).

Gradients through switch instants are pathwise (d/d switch time = 0, see ``switching``).

Files: :mod:`.reparam` (the parametrisation), :mod:`.mission` (the objective), :mod:`.tracking_cost` (the
short-horizon cost, aggregate, ADT penalty), :mod:`.loop` (pools, optimiser loop, selection,
checkpoints, step re-check), :mod:`.verdict` (the held-out sweep's comparison and guards), :mod:`.pareto` (tracking vs peak thrust).
"""

from quadswitch_jax.tune.tracking_cost import (
    TUNE_DIVERGENCE_BOUND,
    CostWeights,
    LossAux,
    LossSpec,
    TrackingCost,
    adt_penalty,
    aggregate,
    batch_loss,
    loss_jit,
    tracking_observer,
    tune_config,
    value_and_grad_jit,
    variant_cost,
)
from quadswitch_jax.tune.checkpoint import CHECKPOINT_NAME, StepCheck, step_size_check
from quadswitch_jax.tune.loop import (
    TuneInputs,
    TuneResult,
    TuneSettings,
    check_tune_inputs,
    make_optimizer,
    settings_to_dict,
    tune,
)
from quadswitch_jax.tune.pools import SEED_OFFSETS, check_pools, early_config, mission_config, sample_pool
from quadswitch_jax.tune.mission import (
    DEFAULT_GUARDED,
    OBJECTIVE_METRICS,
    MissionAux,
    MissionLoss,
    MissionWeights,
    mission_loss,
    mission_loss_jit,
    mission_metrics,
    headroom_excess,
    hover_rotor_noise,
    mission_observer,
    mission_value_and_grad_jit,
    noise_headroom,
    noise_std,
    variant_metrics,
)
from quadswitch_jax.tune.pareto import non_dominated, pareto_front, thrust_weights
from quadswitch_jax.tune.reparam import (
    ALPHA_FLOOR,
    BASELINE_TUNABLE,
    DEFAULT_LEAVES,
    TUNABLE,
    default_leaves,
    to_gains,
    to_unconstrained,
    with_tuned,
)
from quadswitch_jax.tune.verdict import (
    DEFAULT_GUARDS,
    GUARD_FLOORS,
    SATURATION_LIMITS,
    Verdict,
    guard_check,
    margin_report,
    realistic_setup,
    reported_metrics,
    thrust_limits,
    validation_guards,
    verdict_from_summaries,
    write_verdict,
)
