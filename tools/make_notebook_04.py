"""Cells of ``notebooks/04_baselines.ipynb`` (written by ``python tools/make_notebooks.py``).

The test suite executes it with ``QUADSWITCH_T_FINAL=15``, which also makes its sweeps small unless
``QUADSWITCH_SWEEP_N`` is set, and ``QUADSWITCH_CONTROLLERS=switched_adaptive,pd`` (two of the four controllers:
each one compiles five or six programs; the others are tested in ``tests/test_baselines.py`` and the CLI tests).
"""

from nbformat.v4 import new_code_cell, new_markdown_cell

CELLS = [
    new_markdown_cell(
        "# Beyond the paper: baselines, station-keeping, sensors, actuators, rigid-body plant\n\n"
        "The paper shows its controller alone, on the simplified plant (A1) with perfect sensing. Here the same "
        "paper scenario is flown by four controllers under one interface (`SimConfig.controller`):\n\n"
        "* `switched_adaptive`: the paper's law (4), (5), (8), (9);\n"
        "* `single_mode_adaptive`: the same law with subsystem 1's gains and adaptive state throughout (what switching buys);\n"
        "* `pd`: fixed-gain inverse dynamics with the nominal (phase-1) mass and inertia (what one does without adaptation);\n"
        "* `pid`: PID on z and attitude with gravity feed-forward.\n\n"
        "Then the realism options: the lateral outer loop (`lateral=True`), sensor noise/bias/delay (`sensors='noisy'`, "
        "`accel_delay`), actuator limits and a rotor model (`actuation='limits' | 'rotors'`), and the full rigid-body plant "
        "(`plant='rigid_body'`).\n\n"
        "`QUADSWITCH_T_FINAL` sets the horizon (default 60 s), `QUADSWITCH_SWEEP_N` the variants per sweep "
        "(default 1000; 32 when `QUADSWITCH_T_FINAL` is set, as in the test suite), `QUADSWITCH_CONTROLLERS` which "
        "controllers fly (comma-separated, default all four; the test suite flies `switched_adaptive,pd`, which the "
        "cells below always need). The 10,000-variant tables in the README come from the CLI command printed at the end."
    ),
    new_code_cell(
        "import os, dataclasses, warnings\n"
        "import numpy as np\n"
        "import matplotlib.pyplot as plt\n"
        "import quadswitch_jax as qs\n"
        "from quadswitch_jax import sweep\n"
        "from quadswitch_jax.sweep import compare, plots as sweep_plots\n"
        "from quadswitch_jax.sim.scenarios import realistic_sensors\n\n"
        "warnings.simplefilter('ignore', qs.PhysicalPlausibilityWarning)  # the paper's phases 2 and 3\n"
        "T_FINAL = float(os.environ.get('QUADSWITCH_T_FINAL', '60'))\n"
        "N = int(os.environ.get('QUADSWITCH_SWEEP_N', '32' if 'QUADSWITCH_T_FINAL' in os.environ else '1000'))\n"
        "CONTROLLERS = os.environ.get('QUADSWITCH_CONTROLLERS', ','.join(qs.CONTROLLERS)).split(',')\n"
        "base = qs.paper_scenario()\n"
        "def config(**kw):\n"
        "    return qs.paper_config(t_final=T_FINAL, save_every=20, **kw)"
    ),
    new_markdown_cell(
        "## 1. The paper scenario, four controllers, ideal everything\n\n"
        "Errors after the 5 s transient. Note what the comparison shows: the inverse-dynamics PD, which knows g and "
        "the phase-1 mass, holds height better than the paper's law, whose (5a) has no gravity term and so settles at "
        "e_z = -m g / (D_z K1) (about 5-6 cm); the adaptive law's strength is that it needs no model at all."
    ),
    new_code_cell(
        "def table(results):\n"
        "    print(f\"{'':26} {'RMS e_z cm':>10} {'max|e_z| cm':>11} {'max att deg':>11} {'max |xy| m':>10} {'diverged':>8}\")\n"
        "    for name, r in results.items():\n"
        "        rms, mx = np.asarray(qs.rms_error(r.metrics)), np.asarray(r.metrics.max_abs_error)\n"
        "        xy = np.max(np.linalg.norm(np.asarray(r.trajectory.state.plant.position)[:, :2], axis=-1))\n"
        "        print(f'{name:26} {rms[0]*100:10.2f} {mx[0]*100:11.2f} {np.degrees(mx[1:]).max():11.4f} {xy:10.1f} {bool(r.metrics.diverged)!s:>8}')\n\n"
        "ideal = {c: qs.simulate(base, config(controller=c)) for c in CONTROLLERS}\n"
        "table(ideal)\n"
        "fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)\n"
        "for c, r in ideal.items():\n"
        "    t, e = np.asarray(r.trajectory.t), np.asarray(r.trajectory.error)\n"
        "    axes[0].plot(t, e[:, 0] * 100, lw=1, label=c)\n"
        "    axes[1].plot(t, np.degrees(e[:, 1]), lw=1, label=c)\n"
        "axes[0].set(ylabel='$e_z$ (cm)', ylim=(-20, 20)); axes[1].set(ylabel=r'$e_\\phi$ (deg)', xlabel='t (s)', ylim=(-1, 1))\n"
        "axes[0].legend(fontsize=7, ncol=2); plt.tight_layout(); plt.show()"
    ),
    new_markdown_cell(
        "## 2. Lateral station-keeping\n\n"
        "The collocated design leaves x and y free: they drift by tens of metres in 60 s. The outer loop turns x, y "
        "errors into roll/pitch references (bounded tilt, 0.2 rad). Its gains (Kp = 0.02 /s^2, Kd = 0.2 /s, about "
        "0.14 rad/s) sit below the attitude loop's bandwidth with the paper's phase-3 inertia; "
        "`benchmarks/lateral_gains.py` shows the grid they were chosen from."
    ),
    new_code_cell(
        "held = {c: qs.simulate(base, config(controller=c, lateral=True)) for c in CONTROLLERS}\n"
        "table(held)\n"
        "fig, ax = plt.subplots(figsize=(8, 3))\n"
        "for c in ('switched_adaptive', 'pd'):\n"
        "    for r, style, tag in ((ideal[c], '--', 'free'), (held[c], '-', 'outer loop')):\n"
        "        p = np.asarray(r.trajectory.state.plant.position)\n"
        "        ax.plot(np.asarray(r.trajectory.t), np.linalg.norm(p[:, :2], axis=-1), style, lw=1, label=f'{c}, {tag}')\n"
        "ax.set(xlabel='t (s)', ylabel='horizontal distance from (0, 0) (m)', yscale='log'); ax.legend(fontsize=7)\n"
        "plt.tight_layout(); plt.show()"
    ),
    new_markdown_cell(
        "## 3. Sensors and actuators\n\n"
        "`realistic_sensors()`: q'' noise 0.05 (m/s^2, rad/s^2) with a bias, state noise 1 cm / 0.1 deg / 2 cm/s / 0.3 deg/s, "
        "here with q'' delayed by 2 more control steps; `actuation='rotors'`: a + mixer, per-rotor saturation at 10 N and a "
        "20 ms first-order motor lag; and a 500 Hz controller over a 1 kHz plant (`dt=2e-3, substeps=2`)."
    ),
    new_code_cell(
        "noisy_base = dataclasses.replace(base, sensor=realistic_sensors(seed=0))\n"
        "real = dict(sensors='noisy', accel_delay=2, actuation='rotors', dt=2e-3, substeps=2)\n"
        "realistic = {c: qs.simulate(noisy_base, qs.paper_config(t_final=T_FINAL, save_every=10, controller=c, **real)) for c in CONTROLLERS}\n"
        "table(realistic)\n"
        "r = realistic['switched_adaptive']\n"
        "f = np.asarray(r.trajectory.state.rotor_thrust)\n"
        "print(f'rotor thrusts stay in [{f.min():.2f}, {f.max():.2f}] N (limit {float(base.actuator.rotor_thrust_max)} N)')"
    ),
    new_markdown_cell(
        "## 4. How far is the paper's plant from a rigid body?\n\n"
        "(A1b) treats Euler-angle rates as body rates. The Newton-Euler plant (body rates, Euler-rate kinematics) differs "
        "at second order in angles and rates; in the paper scenario the difference is small."
    ),
    new_code_cell(
        "for c in ('switched_adaptive', 'pd'):\n"
        "    a, b = ideal[c], qs.simulate(base, config(controller=c, plant='rigid_body'))\n"
        "    de = np.abs(np.asarray(a.trajectory.state.plant.euler) - np.asarray(b.trajectory.state.plant.euler)).max()\n"
        "    dz = np.abs(np.asarray(a.trajectory.state.plant.position) - np.asarray(b.trajectory.state.plant.position))[:, 2].max()\n"
        "    dxy = np.abs(np.asarray(a.trajectory.state.plant.position) - np.asarray(b.trajectory.state.plant.position))[:, :2].max()\n"
        "    print(f'{c:18}: max |attitude difference| {np.degrees(de):.2e} deg, max |z difference| {dz*100:.2e} cm, '\n"
        "          f'max |x, y difference| {dxy:.2f} m')"
    ),
    new_markdown_cell(
        "## 5. Monte Carlo: failure rates and error quantiles per controller\n\n"
        "The same variants (masses and inertias +-20 %, the sweep default, same seed) for every controller, ideal and "
        "realistic (noise + rotors). Each variant gets its own noise seed."
    ),
    new_code_cell(
        "spec = sweep.spec_from_dict(sweep.DEFAULT_SPEC)\n"
        "sweeps = {}\n"
        "for setting, scn, kw in (('ideal', base, {}), ('realistic', noisy_base, dict(sensors='noisy', actuation='rotors'))):\n"
        "    for c in CONTROLLERS:\n"
        "        cfg = qs.paper_config(t_final=T_FINAL, controller=c, **kw)\n"
        "        sweeps[f'{c} ({setting})'] = sweep.run_sweep(spec, N, 0, cfg, scn, progress=False)\n"
        "print(compare.markdown_table(compare.comparison_rows({k: r.summary for k, r in sweeps.items()})))\n"
        "sweep_plots.fig_comparison({k: r.columns for k, r in sweeps.items()}); plt.show()"
    ),
    new_markdown_cell(
        "The same study from the command line (10,000 variants per controller, one setting per command; "
        "`comparison.md`, `comparison.json` and `comparison.png` in `--out`):\n\n"
        "```\n"
        "quadswitch sweep --n 10000 --controller switched_adaptive,single_mode_adaptive,pd,pid --out runs/cmp-ideal\n"
        "quadswitch sweep --n 10000 --controller switched_adaptive,single_mode_adaptive,pd,pid "
        "--sensors realistic --actuation rotors --out runs/cmp-realistic\n"
        "```"
    ),
]
