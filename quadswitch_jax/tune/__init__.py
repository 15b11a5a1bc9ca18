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

Files: :mod:`.reparam` (the parametrisation), :mod:`.cost` (observer, aggregate, ADT penalty, loss),
:mod:`.loop` (variants, optimiser loop, checkpoints, step re-check, result).
"""

from quadswitch_jax.tune.cost import (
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
from quadswitch_jax.tune.loop import (
    CHECKPOINT_NAME,
    StepCheck,
    TuneResult,
    TuneSettings,
    loss_spec,
    make_optimizer,
    sample_payload_variants,
    settings_to_dict,
    step_size_check,
    tune,
    with_vehicles,
)
from quadswitch_jax.tune.reparam import (
    ALPHA_FLOOR,
    DEFAULT_LEAVES,
    TUNABLE,
    to_gains,
    to_unconstrained,
)

__all__ = ["ALPHA_FLOOR", "CHECKPOINT_NAME", "DEFAULT_LEAVES", "TUNABLE", "TUNE_DIVERGENCE_BOUND", "CostWeights",
           "LossAux", "LossSpec", "StepCheck", "TrackingCost", "TuneResult", "TuneSettings", "adt_penalty", "aggregate",
           "batch_loss", "loss_jit", "loss_spec", "make_optimizer", "sample_payload_variants", "settings_to_dict", "step_size_check", "to_gains",
           "to_unconstrained", "tracking_observer", "tune", "tune_config", "value_and_grad_jit", "variant_cost", "with_vehicles"]
