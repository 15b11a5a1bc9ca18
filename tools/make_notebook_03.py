"""Write ``notebooks/03_gain_tuning.ipynb`` (without outputs) from the cell sources below.

Written by ``python tools/make_notebooks.py``; the test suite executes the notebook. With
``QUADSWITCH_T_FINAL`` below 60 (the suite sets 15) or ``QUADSWITCH_TUNE_FAST=1`` it tunes a tiny
problem (a 3 s mission, 8 variants, 4 steps, an 8-variant verdict) so that it runs in well under a minute.
"""

from nbformat.v4 import new_code_cell, new_markdown_cell

CELLS = [
    new_markdown_cell(
        "# Tuning the gains by gradient descent on the mission, judged by a held-out sweep\n\n"
        "`quadswitch_jax.tune` differentiates the metrics a user reads of a sweep of the mission (RMS of each "
        "error coordinate and the largest attitude error after the transient, each relative to the base gains) "
        "through the whole closed-loop rollout, tunes K1, K2 (per subsystem), D and alpha with optax over variants "
        "drawn from a sweep spec, chooses the gains on a validation pool, and judges them by a held-out sweep.\n\n"
        "Set `QUADSWITCH_T_FINAL` (< 60) or `QUADSWITCH_TUNE_FAST=1` for a tiny, fast run (the test suite does)."
    ),
    new_code_cell(
        "import os, dataclasses, warnings\n"
        "import numpy as np\n"
        "import jax, jax.numpy as jnp\n"
        "import matplotlib.pyplot as plt\n"
        "import quadswitch_jax as qs\n"
        "from quadswitch_jax import sweep as sw, tune\n"
        "warnings.simplefilter('ignore', qs.PhysicalPlausibilityWarning)\n\n"
        "T_FINAL = float(os.environ.get('QUADSWITCH_T_FINAL', '60'))\n"
        "FAST = os.environ.get('QUADSWITCH_TUNE_FAST', '1' if T_FINAL < 60 else '0') == '1'\n"
        "print('fast' if FAST else 'full (the default tune: several minutes)', 'run')"
    ),
    new_markdown_cell(
        "## 1. The mission and its variants\n\n"
        "The paper scenario is the mission (60 s, its schedule and disturbances, metrics after 5 s). The fast run "
        "compresses it to 3 s (switches and the yaw pulse moved inside). Variants come from the sweep's default spec "
        "(masses and inertias +-20 %), drawn by the sweep's own sampler."
    ),
    new_code_cell(
        "base, config = qs.paper_scenario(), qs.paper_config()\n"
        "if FAST:\n"
        "    sched = qs.make_schedule([1.2, 2.2], [1, 2, 3])\n"
        "    dist = dataclasses.replace(base.disturbance, pulse_start=jnp.asarray(1.0), pulse_width=jnp.asarray(1.0))\n"
        "    base = dataclasses.replace(base, plant_schedule=sched, controller_schedule=sched, disturbance=dist)\n"
        "    config = qs.paper_config(t_final=3.0, dt=2e-3, metrics_start=0.5)\n"
        "spec = sw.validate_spec(sw.spec_from_dict(sw.DEFAULT_SPEC), base, config)\n"
        "pool = tune.sample_pool(spec, base, 0, 4)\n"
        "print('masses of 4 training variants (kg):\\n', np.asarray(pool.vehicle.mass))"
    ),
    new_markdown_cell(
        "## 2. Constraints by construction\n\n"
        "K1, K2, Q, D are `exp` of free parameters; alpha = varrho/2 + softplus(u), so (9e) holds for any u."
    ),
    new_code_cell(
        "params = tune.to_unconstrained(base.gains)\n"
        "wild = jax.tree.map(lambda u: u + 2.0, params)\n"
        "g = tune.to_gains(wild, base.gains)\n"
        "half = 0.5 * np.asarray(qs.lyapunov_bounds(g.k1, g.k2, g.q).varrho_sigma)[:, None]\n"
        "print('alpha - varrho/2 > 0:', bool(np.all(np.asarray(g.alpha) > half)))"
    ),
    new_markdown_cell(
        "## 3. The objective is the sweep's metrics\n\n"
        "Its terms are the sweep's own columns for the same variants and window, each relative to the same variant "
        "under the base gains: the base gains cost the sum of the weights (5 by default) plus the growth hinge."
    ),
    new_code_cell(
        "train_cfg = tune.mission_config(config)  # the mission, rematerialised per chunk of ~sqrt(n) steps\n"
        "ref, _ = tune.variant_metrics(pool, base, train_cfg)\n"
        "print(dict(zip(tune.OBJECTIVE_METRICS, np.round(ref[0], 6))))\n"
        "(loss, aux), grad = tune.mission_value_and_grad_jit(params, pool, jnp.asarray(ref), base, train_cfg, tune.MissionLoss())\n"
        "print('loss of the base gains', float(loss))\n"
        "for k, v in grad.items():\n"
        "    print(k, 'finite:', bool(jnp.all(jnp.isfinite(v))), 'norm', float(jnp.linalg.norm(v)))"
    ),
    new_markdown_cell(
        "## 4. Tune, choose on validation, judge on a held-out sweep\n\n"
        "Adam with clipping and a warm-up + cosine schedule, a fresh mini-batch every step; the chosen gains are the "
        "best validation loss whose guards hold; the verdict is a sweep of the base and the tuned gains on held-out variants."
    ),
    new_code_cell(
        "settings = (tune.TuneSettings(n_train=8, n_val=4, n_test=8, batch_size=4, steps=4, eval_every=2, learning_rate=0.1)\n"
        "            if FAST else tune.TuneSettings())\n"
        "result = tune.tune(base, config, settings, spec=spec)\n"
        "print(result.verdict.to_markdown())"
    ),
    new_code_cell(
        "h = result.history\n"
        "plt.plot([r['step'] for r in h if 'train_loss' in r], [r['train_loss'] for r in h if 'train_loss' in r], label='train')\n"
        "plt.plot([r['step'] for r in h if 'validation_loss' in r], [r['validation_loss'] for r in h if 'validation_loss' in r], 'o-', label='validation')\n"
        "plt.yscale('log'); plt.xlabel('step'); plt.ylabel('mission loss'); plt.legend(); plt.show()"
    ),
    new_markdown_cell("## 5. The held-out variants, base vs tuned"),
    new_code_cell(
        "b, t = result.verdict_columns\n"
        "fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))\n"
        "ax[0].hist(100 * b['rms_e_z_m'], alpha=0.6, label='base'); ax[0].hist(100 * t['rms_e_z_m'], alpha=0.6, label='tuned')\n"
        "ax[0].set_xlabel('RMS $e_z$ (cm)'); ax[0].legend()\n"
        "ax[1].hist(np.degrees(b['max_e_att_rad']), alpha=0.6, label='base'); ax[1].hist(np.degrees(t['max_e_att_rad']), alpha=0.6, label='tuned')\n"
        "ax[1].set_xlabel('max attitude error (deg)'); ax[1].legend(); plt.show()\n"
        "print(result.verdict.last_line())"
    ),
]
