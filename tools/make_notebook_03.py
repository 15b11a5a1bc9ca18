"""Write ``notebooks/03_gain_tuning.ipynb`` (without outputs) from the cell sources below.

Written by ``python tools/make_notebooks.py``; the test suite executes the notebook. With
``QUADSWITCH_T_FINAL`` below 60 (the suite sets 15) or ``QUADSWITCH_TUNE_FAST=1`` it tunes a tiny
problem (1 s horizon, 8 variants, 6 steps) so that it runs in well under a minute.
"""

from nbformat.v4 import new_code_cell, new_markdown_cell

CELLS = [
    new_markdown_cell(
        "# Tuning the gains by gradient descent through the simulator\n\n"
        "`quadswitch_jax.tune` differentiates a tracking cost through the whole closed-loop rollout and tunes "
        "K1, K2 (per subsystem), D and alpha with optax, over payload variants (masses and inertias +-20 %).\n\n"
        "Set `QUADSWITCH_T_FINAL` (< 60) or `QUADSWITCH_TUNE_FAST=1` for a tiny, fast run (the test suite does)."
    ),
    new_code_cell(
        "import os, dataclasses, warnings\n"
        "import numpy as np\n"
        "import jax, jax.numpy as jnp\n"
        "import matplotlib.pyplot as plt\n"
        "import quadswitch_jax as qs\n"
        "from quadswitch_jax import tune\n"
        "warnings.simplefilter('ignore', qs.PhysicalPlausibilityWarning)\n\n"
        "T_FINAL = float(os.environ.get('QUADSWITCH_T_FINAL', '60'))  # horizon of the paper-scenario check\n"
        "FAST = os.environ.get('QUADSWITCH_TUNE_FAST', '1' if T_FINAL < 60 else '0') == '1'\n"
        "T_TUNE, DT, STEPS, N_TRAIN, N_TEST, BATCH = (1.0, 2e-3, 6, 8, 4, 4) if FAST else (5.0, 1e-3, 60, 64, 32, 16)\n"
        "print('fast' if FAST else 'full', 'run:', T_TUNE, 's horizon,', STEPS, 'steps')"
    ),
    new_markdown_cell(
        "## 1. Training scenario and payload variants\n\n"
        "The paper scenario with its switching signal compressed into the training horizon (so every phase is "
        "trained); the ADT constraint below is checked against the *uncompressed* paper schedule (ADT 18.5 s)."
    ),
    new_code_cell(
        "paper = qs.paper_scenario()\n"
        "sched = qs.make_schedule(np.asarray(qs.scenarios.PAPER_SWITCH_TIMES) * T_TUNE / 60, qs.scenarios.PAPER_SUBSYSTEMS)\n"
        "base = dataclasses.replace(paper, plant_schedule=sched, controller_schedule=sched)\n"
        "config = tune.tune_config(t_final=T_TUNE, dt=DT)  # checkpointed chunks, low divergence bound\n"
        "vehicles = tune.sample_payload_variants(jax.random.PRNGKey(0), base.vehicle, 4, spread=0.2)\n"
        "print('masses of 4 variants (kg):\\n', np.asarray(vehicles.mass))"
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
    new_markdown_cell("## 3. One gradient of the batch cost"),
    new_code_cell(
        "variants = tune.with_vehicles(base, vehicles)\n"
        "(loss, aux), grad = tune.value_and_grad_jit(params, variants, base, config, tune.LossSpec())\n"
        "print('loss', float(loss), 'diverged', int(aux.n_diverged), 'ADT threshold', float(aux.adt_threshold))\n"
        "for k, v in grad.items():\n"
        "    print(k, 'finite:', bool(jnp.all(jnp.isfinite(v))), 'norm', float(jnp.linalg.norm(v)))"
    ),
    new_markdown_cell(
        "## 4. Tune\n\n"
        "Adam with clipping and a warm-up + cosine schedule, a fresh mini-batch from the training pool every step, "
        "early stopping on the held-out test set, then a re-check of the tuned gains at dt against dt/2."
    ),
    new_code_cell(
        "settings = tune.TuneSettings(n_train=N_TRAIN, n_test=N_TEST, batch_size=BATCH, steps=STEPS,\n"
        "                             eval_every=2 if FAST else 5, learning_rate=0.1 if FAST else 0.05)\n"
        "result = tune.tune(base, config, settings, adt_schedule=paper.plant_schedule)\n"
        "summary = result.summary()\n"
        "print({k: summary[k] for k in ('test_cost_before', 'test_cost_after', 'adt_threshold_before_s',\n"
        "                               'adt_threshold_after_s', 'schedule_adt_s', 'adt_satisfied')})\n"
        "print('step check:', summary['step_check'])"
    ),
    new_code_cell(
        "h = result.history\n"
        "plt.plot([r['step'] for r in h if 'train_cost' in r], [r['train_cost'] for r in h if 'train_cost' in r], label='train')\n"
        "plt.plot([r['step'] for r in h if 'test_cost' in r], [r['test_cost'] for r in h if 'test_cost' in r], 'o-', label='test')\n"
        "plt.yscale('log'); plt.xlabel('step'); plt.ylabel('cost'); plt.legend(); plt.show()"
    ),
    new_markdown_cell("## 5. The paper scenario before and after"),
    new_code_cell(
        "check = qs.paper_config(t_final=T_FINAL, save_every=20)\n"
        "before = qs.simulate(paper, check)\n"
        "after = qs.simulate(dataclasses.replace(paper, gains=result.gains), check)\n"
        "for name, run in (('paper', before), ('tuned', after)):\n"
        "    rms = np.asarray(qs.rms_error(run.metrics))\n"
        "    print(f'{name}: diverged {bool(run.metrics.diverged)}, RMS e_z {rms[0]*100:.2f} cm, attitude {np.degrees(rms[1:])} deg')\n"
        "fig, ax = plt.subplots(2, 1, sharex=True)\n"
        "for name, run in (('paper', before), ('tuned', after)):\n"
        "    ax[0].plot(run.trajectory.t, np.asarray(run.trajectory.error)[:, 0], label=name)\n"
        "    ax[1].plot(run.trajectory.t, np.degrees(np.asarray(run.trajectory.error)[:, 1]), label=name)\n"
        "ax[0].set_ylabel('$e_z$ (m)'); ax[1].set_ylabel(r'$e_\\phi$ (deg)'); ax[1].set_xlabel('t (s)'); ax[0].legend(); plt.show()"
    ),
    new_code_cell(
        "plt.hist(result.test_costs_before, alpha=0.6, label='paper gains')\n"
        "plt.hist(result.test_costs_after, alpha=0.6, label='tuned gains')\n"
        "plt.xlabel('per-variant test cost'); plt.legend(); plt.show()"
    ),
]
