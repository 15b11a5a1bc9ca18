"""The tuner's pools of variants and the configs it runs them with: the training, validation, early-check
and held-out pools (the sweep's own variants of seed + offset), the differentiated mission config (the
gradient cut at the objective's window) and the early check's config."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from quadswitch_jax.sim.params import Scenario, SimConfig
from quadswitch_jax.tune.tracking_cost import TUNE_DIVERGENCE_BOUND, sqrt_chunk
from quadswitch_jax.tune.mission import MissionWeights

SEED_OFFSETS = {"train": 0, "validation": 1, "test": 2, "early": 3}
"""The pools' seeds are ``seed + offset``: training, validation (selection) and the held-out verdict never share a variant."""


def check_pools(spec, base: Scenario, config: SimConfig, settings) -> None:
    """Refuse (``ValueError``: how many, an example index, the rule) pools with a variant that breaks a rule of
    :func:`quadswitch_jax.validate`: the training, validation and held-out pools of ``settings`` drawn from the
    validated ``spec``, every variant checked at once (:func:`quadswitch_jax.sweep.check_variants`)."""
    from quadswitch_jax.sweep import check_variants

    for pool, n in (("train", settings.n_train), ("validation", settings.n_val), ("early", settings.n_early),
                    ("test", settings.n_test)):
        if n:
            check_variants(spec, base, config, n, settings.seed + SEED_OFFSETS[pool], what=f"variants of the tuner's {pool} pool")


def mission_config(config: SimConfig, weights: MissionWeights = MissionWeights()) -> SimConfig:
    """The config the tuner differentiates: the mission's own (horizon, dt, transient window, options),
    with every saved chunk of ~sqrt(n) steps rematerialised in reverse mode (memory ~ sqrt(n)), the
    low divergence bound :data:`~quadswitch_jax.tune.tracking_cost.TUNE_DIVERGENCE_BOUND` (a frozen diverging
    variant stays finite, so its zero cotangent stays zero), and no gradient through the run before the
    objective's window opens (``SimConfig.gradient_start``: the earlier of the transient window's end and
    the headroom hinge's start). Why the cut: during the paper scenario's take-off (the 2 m step at t = 0)
    gains like the tuner's make the command chatter at the control rate (tau_z alternating 920 / 423 N
    step to step), the linearised loop is unstable along that chatter, and the pathwise gradient grows
    ~10x every 20 ms: 4.4e12 against a central difference of 2.7 for the whole 60 s loss; cut at 2 s it
    is 2.741 against 2.741 (docs/tuning.md)."""
    start = min(config.metrics_start, weights.headroom_start) if weights.headroom_weight else config.metrics_start
    return dataclasses.replace(config, save_every=sqrt_chunk(config.n_steps), checkpoint=True,
                               divergence_bound=min(config.divergence_bound, TUNE_DIVERGENCE_BOUND),
                               gradient_start=min(start, config.t_final))


def early_config(config: SimConfig) -> SimConfig | None:
    """The config of the early check: the run up to ``config.gradient_start`` (a whole number of steps),
    forward only, every step counted; None when the gradient starts at 0 (nothing the gradient misses)."""
    steps = round(config.gradient_start / config.dt)
    if steps < 1:
        return None
    return dataclasses.replace(config, t_final=steps * config.dt, metrics_start=0.0, gradient_start=0.0, checkpoint=False)


def sample_pool(spec, base: Scenario, seed: int, n: int) -> Scenario:
    """Variants 0..n-1 of the (resolved) sweep ``spec`` with ``seed``: exactly the variants
    ``quadswitch sweep --seed SEED`` runs first (every leaf with a leading axis)."""
    from quadswitch_jax.sweep.sampling import sample_variants

    return sample_variants(spec, base, jax.random.key(seed), jnp.arange(n))
