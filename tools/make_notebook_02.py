"""Write ``notebooks/02_monte_carlo.ipynb`` (without outputs) from the cell sources below.

Written by ``python tools/make_notebooks.py``; the test suite executes the notebook (``tests/test_notebooks.py``,
with ``QUADSWITCH_T_FINAL=15``, which also makes the sweeps small unless ``QUADSWITCH_SWEEP_N`` is set).
"""

from nbformat.v4 import new_code_cell, new_markdown_cell

CELLS = [
    new_markdown_cell(
        "# How robust is the switched adaptive controller? A Monte Carlo study\n\n"
        "The paper shows one run: the paper's payloads, disturbance and switching signal. Here we draw thousands of "
        "variants of each and ask how the tracking error and the failure rate depend on\n\n"
        "1. the payload spread (masses and inertias off the paper's values),\n"
        "2. physically possible payload bodies (the paper's phases 2 and 3 are not rigid bodies),\n"
        "3. switching signals that respect the ADT law (10) against ones that violate it,\n"
        "4. the switched design against a fixed-gain baseline (a controller that keeps the phase-1 gains).\n\n"
        "`QUADSWITCH_SWEEP_N` sets the number of variants per sweep (default 512; 32 when `QUADSWITCH_T_FINAL` is set, "
        "as in the test suite), `QUADSWITCH_T_FINAL` the horizon (default 60 s)."
    ),
    new_code_cell(
        "import os, dataclasses, warnings\n"
        "import numpy as np\n"
        "import matplotlib.pyplot as plt\n"
        "import quadswitch_jax as qs\n"
        "from quadswitch_jax import sweep\n"
        "from quadswitch_jax.sweep import plots as sweep_plots\n\n"
        "warnings.simplefilter('ignore', qs.PhysicalPlausibilityWarning)  # the paper's base phases 2, 3\n"
        "T_FINAL = float(os.environ.get('QUADSWITCH_T_FINAL', '60'))\n"
        "N = int(os.environ.get('QUADSWITCH_SWEEP_N', '32' if 'QUADSWITCH_T_FINAL' in os.environ else '512'))\n"
        "config = qs.paper_config(t_final=T_FINAL)\n"
        "base = qs.paper_scenario()\n"
        "print(f'{N} variants per sweep, {T_FINAL:g} s, transient window {config.metrics_start} s, '\n"
        "      f'divergence bound ||xi|| > {config.divergence_bound:g}')"
    ),
    new_markdown_cell(
        "## 1. Error against payload spread\n\n"
        "Three sweeps with every mass and inertia drawn uniformly within +-10, 20 and 30 % of the paper's values "
        "(independently per phase and axis). Each variant draws from `fold_in(key(seed), i)`, so sweeps with the same "
        "seed and parameter names see the same random numbers (paired comparisons, used in section 4)."
    ),
    new_code_cell(
        "def spread_spec(s):\n"
        "    u = {'dist': 'uniform', 'low': 1 - s, 'high': 1 + s, 'relative': True}\n"
        "    return {'params': {'vehicle.mass': u, 'vehicle.inertia': u}}\n\n"
        "runs = {s: sweep.run_sweep(sweep.spec_from_dict(spread_spec(s)), N, 0, config, base, progress=False) for s in (0.1, 0.2, 0.3)}\n"
        "print(f\"{'spread':>7} {'diverged':>9} {'95% CI':>14} {'max|e_z| cm: q50':>17} {'q95':>6} {'q99':>6} {'max att deg q95':>16}\")\n"
        "for s, r in runs.items():\n"
        "    S = r.summary; q = S['metrics']['max_e_z_m']; qa = S['metrics']['max_e_att_rad']\n"
        "    print(f\"{s:>7.0%} {S['n_diverged']:>5}/{S['n_variants']:<3} {S['failure_rate_ci95'][0]:>6.3f}-{S['failure_rate_ci95'][1]:<6.3f} \"\n"
        "          f\"{q['q50']*100:>17.2f} {q['q95']*100:>6.2f} {q['q99']*100:>6.2f} {np.degrees(qa['q95']):>16.4f}\")\n"
        "fig, ax = plt.subplots(figsize=(5, 3))\n"
        "ax.boxplot([r.columns['max_e_z_m'][~r.columns['diverged']] * 100 for r in runs.values()], tick_labels=[f'{s:.0%}' for s in runs])\n"
        "ax.set(xlabel='payload spread (+-)', ylabel='max |e_z| after transient (cm)'); plt.tight_layout(); plt.show()\n"
        "A = runs[0.2]; c = A.columns; spread = spread_spec(0.2)"
    ),
    new_code_cell(
        "sweep_plots.fig_histograms(A.columns)\n"
        "sweep_plots.fig_error_vs_mass(A.columns)\n"
        "plt.show()"
    ),
    new_markdown_cell(
        "## 2. Physically possible payloads\n\n"
        "The airframe is the paper's phase 1 (1.5 kg); phase 2 carries one payload, phase 3 two, each a small box or point "
        "mass hanging below the centre of mass at a random offset. The inertias follow from the parallel-axis theorem, "
        "so every phase is a rigid body (the paper's phases 2 and 3 break the triangle inequality)."
    ),
    new_code_cell(
        "payload = {'airframe_mass': {'dist': 'uniform', 'low': 1.4, 'high': 1.6},\n"
        "           'airframe_inertia': [1.69e-5, 1.69e-5, 3.38e-5],\n"
        "           'payloads': [\n"
        "               {'mass': {'dist': 'uniform', 'low': 0.05, 'high': 0.2},\n"
        "                'offset': {'dist': 'normal', 'mean': [0, 0, -0.1], 'std': 0.02}, 'size': [0.05, 0.05, 0.05], 'phases': [2, 3]},\n"
        "               {'mass': {'dist': 'uniform', 'low': 0.05, 'high': 0.2},\n"
        "                'offset': {'dist': 'normal', 'mean': [0, 0, -0.12], 'std': 0.02}, 'phases': [3]}]}\n"
        "adt = float(qs.adt_threshold(base.gains).threshold)\n"
        "respect = {'payload': payload, 'schedule': {'dwell_factor': 1.2, 'require_adt': True, 'max_switches': 8}}\n"
        "B = sweep.run_sweep(sweep.spec_from_dict(respect), N, 1, config, base, progress=False)\n"
        "cb = B.columns\n"
        "print('phase-2 inertia (kg m^2), median over variants:', [float(np.median(cb[f'inertia_{a}_2_kgm2'])) for a in ('xx', 'yy', 'zz')])\n"
        "print(f\"schedules: ADT threshold {adt:.3f} s, switches per run {np.median(cb['n_switches']):.0f} (median), all ADT-ok: {bool(cb['adt_ok'].all())}\")"
    ),
    new_markdown_cell(
        "## 3. What the ADT buys\n\n"
        "The same payload bodies (same seed), with random schedules that satisfy Definition 1 at dwell time "
        "1.2 vartheta* (ADT respected), or at 1 s (far below vartheta* = 6.76 s: the law (10) is violated)."
    ),
    new_code_cell(
        "violate = {'payload': payload, 'schedule': {'dwell_time': 1.0, 'max_switches': 16}}\n"
        "C = sweep.run_sweep(sweep.spec_from_dict(violate), N, 1, config, base, progress=False)\n"
        "cc = C.columns\n"
        "for name, r in (('ADT respected', B), ('ADT violated', C)):\n"
        "    s, col = r.summary, r.columns\n"
        "    ok = ~col['diverged']\n"
        "    print(f\"{name:>14}: switches/run {np.median(col['n_switches']):4.0f}, diverged {s['n_diverged']}/{s['n_variants']} \"\n"
        "          f\"(CI {s['failure_rate_ci95'][0]:.3f}-{s['failure_rate_ci95'][1]:.3f}), \"\n"
        "          f\"max |e_z| after a switch: median {np.nanmedian(col['switch_peak_e_z_m'][ok])*100:.2f} cm, \"\n"
        "          f\"95% {np.nanquantile(col['switch_peak_e_z_m'][ok], 0.95)*100:.2f} cm\")\n"
        "fig, ax = plt.subplots(1, 2, figsize=(9, 3))\n"
        "for r, lab in ((B, 'ADT respected'), (C, 'ADT violated')):\n"
        "    col = r.columns; ok = ~col['diverged']\n"
        "    ax[0].hist(col['switch_peak_e_z_m'][ok] * 100, bins=30, alpha=0.6, label=lab)\n"
        "    ax[1].hist(np.degrees(col['switch_peak_e_att_rad'][ok]), bins=30, alpha=0.6, label=lab)\n"
        "ax[0].set_xlabel('largest |e_z| after a switch (cm)'); ax[1].set_xlabel('largest attitude error after a switch (deg)')\n"
        "ax[0].legend(); plt.tight_layout(); plt.show()"
    ),
    new_markdown_cell(
        "The ADT condition is sufficient, not necessary: the Lyapunov argument of the paper bounds the growth of V "
        "across switches, so fast switching need not fail, but nothing guarantees it. The per-variant columns "
        "`schedule_adt_s` and `adt_ok` record what each schedule did.\n\n"
        "## 4. Switched gains against a fixed-gain baseline\n\n"
        "The baseline keeps the controller in subsystem 1 (gains K1 = 120, K2 = 100 throughout) while the plant still "
        "switches payloads: the same adaptive law, no gain switching. Same seed and spec as the 20 % sweep of section 1, so the payloads are paired."
    ),
    new_code_cell(
        "fixed = dataclasses.replace(base, controller_schedule=qs.make_schedule([], [1]))\n"
        "D = sweep.run_sweep(sweep.spec_from_dict(spread), N, 0, config, fixed, progress=False)\n"
        "cd = D.columns\n"
        "np.testing.assert_array_equal(cd['mass_2_kg'], c['mass_2_kg'])  # paired payloads\n"
        "both = ~c['diverged'] & ~cd['diverged']\n"
        "for name, col in (('switched (paper)', c), ('fixed phase-1 gains', cd)):\n"
        "    print(f\"{name:>20}: diverged {int(col['diverged'].sum())}/{N}, RMS e_z median {np.median(col['rms_e_z_m'][both])*100:.2f} cm, \"\n"
        "          f\"max attitude error 95% {np.degrees(np.quantile(col['max_e_att_rad'][both], 0.95)):.3f} deg\")\n"
        "plt.figure(figsize=(4, 4))\n"
        "plt.scatter(c['rms_e_z_m'][both] * 100, cd['rms_e_z_m'][both] * 100, s=6)\n"
        "lim = [0, max(c['rms_e_z_m'][both].max(), cd['rms_e_z_m'][both].max()) * 105]\n"
        "plt.plot(lim, lim, 'k--', lw=1); plt.xlabel('RMS e_z, switched (cm)'); plt.ylabel('RMS e_z, fixed gains (cm)')\n"
        "plt.tight_layout(); plt.show()"
    ),
    new_markdown_cell(
        "With phase-1 gains the z error of the heavier phases is the larger PD gravity offset m g / (D_z K1_1) (K1 = 120 "
        "instead of 150 and 200): most of what gain switching buys here is stiffness, not adaptation.\n\n"
        "## 5. The worst variant, re-simulated\n\n"
        "Sweeps keep no trajectories; a variant is re-run from its index with `sweep.resimulate` (the same draw)."
    ),
    new_code_cell(
        "worst = sweep.worst_variants(A.columns, 'max_e_z_m', 1)[0]\n"
        "scn, res = sweep.resimulate(sweep.spec_from_dict(spread), 0, worst, dataclasses.replace(config, save_every=20), base)\n"
        "print('variant', worst, 'masses', np.asarray(scn.vehicle.mass), 'diverged', bool(res.metrics.diverged))\n"
        "from quadswitch_jax import plotting\n"
        "plotting.fig_errors(res.trajectory); plt.show()"
    ),
]
