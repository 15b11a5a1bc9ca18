"""Regenerate the committed notebooks (without outputs): 01 from the cell sources below, 02, 03 and 04
from ``make_notebook_02.py``, ``make_notebook_03.py`` and ``make_notebook_04.py``.

Run ``python tools/make_notebooks.py``; the test suite executes the notebooks.
"""

from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent.parent / "notebooks"

PAPER = [
    new_markdown_cell(
        "# Reproducing Section 5 of Sankaranarayanan & Roy\n\n"
        "The paper's three-phase lifting scenario, step by step, with `quadswitch_jax`'s public API. "
        "Every value the paper leaves open is listed where it is used; docs/model.md explains each choice.\n\n"
        "Set `QUADSWITCH_T_FINAL` to shorten the horizon (the test suite does)."
    ),
    new_code_cell(
        "import os, dataclasses, warnings\n"
        "import numpy as np\n"
        "import matplotlib.pyplot as plt\n"
        "import quadswitch_jax as qs\n"
        "from quadswitch_jax import plotting\n\n"
        "T_FINAL = float(os.environ.get('QUADSWITCH_T_FINAL', '60'))"
    ),
    new_markdown_cell(
        "## 1. The scenario\n\n"
        "Masses and inertias of the three payload phases, gains, disturbance and initial state are the paper's. "
        "Our choices for the open values: arm length l = 0.2 m, g = 9.81, boundary layer varpi = 0.1, "
        "the switching signal 1 -> 2 -> 3 -> 2 -> 1 at 8, 11, 30, 45 s (Fig. 3's shape), the yaw pulse "
        "2e-4 N m on [20, 25) s (Fig. 4), RK2 (Heun) at dt = 1 ms with a zero-order-hold controller, "
        "and q'' measured at the end of the previous step."
    ),
    new_code_cell(
        "scenario = qs.paper_scenario()\n"
        "config = qs.paper_config(t_final=T_FINAL, save_every=20)\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    qs.validate_scenario(scenario)\n"
        "for w in caught:\n"
        "    print('warning:', w.message)  # the paper's phases 2 and 3 are not physical rigid bodies\n"
        "print('masses', scenario.vehicle.mass, '\\ninertias\\n', scenario.vehicle.inertia)"
    ),
    new_markdown_cell(
        "## 2. The switching law (10)\n\n"
        "The formula as printed gives vartheta* = 6.7597 s for these gains; the paper prints 6.57 s. "
        "Our schedule's average dwell time with chatter bound N0 = 2 is 18.5 s."
    ),
    new_code_cell(
        "adt = qs.adt_threshold(scenario.gains)\n"
        "print(f'mu = {float(adt.mu):.1f}, varrho = {float(adt.varrho):.5f}, kappa = {float(adt.kappa):.5f}')\n"
        "print(f'vartheta* = {float(adt.threshold):.4f} s (paper: 6.57 s)')\n"
        "times = qs.finite_switch_times(scenario.plant_schedule)\n"
        "for n0 in (1, 2):\n"
        "    print(f'N0 = {n0}: schedule ADT = {qs.schedule_average_dwell_time(times, n0):.2f} s')"
    ),
    new_markdown_cell("## 3. Run the closed loop"),
    new_code_cell(
        "result = qs.simulate(scenario, config)\n"
        "m = result.metrics\n"
        "print('diverged:', bool(m.diverged))\n"
        "rms = np.asarray(qs.rms_error(m))\n"
        "print(f'after {config.metrics_start} s: RMS e_z = {rms[0]*100:.2f} cm, RMS attitude = {np.degrees(rms[1:])} deg')\n"
        "print(f'max |x|, |y| (uncontrolled): {np.asarray(m.max_abs_lateral)} m')"
    ),
    new_markdown_cell("## 4. The paper's figures (Figs. 3-8)"),
    new_code_cell(
        "traj = result.trajectory\n"
        "plotting.fig_switching(traj); plotting.fig_disturbance(traj, scenario.disturbance)\n"
        "plotting.fig_errors(traj)\n"
        "for k in (1, 2, 3):\n"
        "    plotting.fig_gains(traj, k)\n"
        "plt.show()"
    ),
    new_markdown_cell(
        "## 5. The steady z error is the PD gravity offset\n\n"
        "Once settled, leakage drives the adaptive gains to about ||r|| Y / alpha, zeta to eps_bar and gamma to "
        "eps, so rho ~ 0.01 and e_z ~ -m g / (D_z K1_sigma) of the active phase."
    ),
    new_code_cell(
        "t = np.asarray(traj.t); e = np.asarray(traj.error)\n"
        "for t_check, phase in [(7.9, 1), (29.9, 3), (44.9, 2), (59.9, 1)]:\n"
        "    if t_check < T_FINAL:\n"
        "        k = np.argmin(abs(t - t_check)); m_, k1 = [1.5, 1.6, 1.7][phase-1], [120, 150, 200][phase-1]\n"
        "        print(f't = {t_check:5.1f} s, phase {phase}: e_z = {e[k,0]*100:6.2f} cm, -m g/(D K1) = {-m_*9.81/(2*k1)*100:6.2f} cm')"
    ),
    new_markdown_cell(
        "## 6. The lateral drift\n\nThe collocated design tracks (z, phi, theta, psi) only; x and y drift."
    ),
    new_code_cell("plotting.fig_lateral(traj); plt.show()"),
]


def write(name, cells):
    nb = new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}})
    nbformat.write(nb, HERE / name)


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import make_notebook_02
    import make_notebook_03
    import make_notebook_04

    write("01_paper_reproduction.ipynb", PAPER)
    write("02_monte_carlo.ipynb", make_notebook_02.CELLS)
    write("03_gain_tuning.ipynb", make_notebook_03.CELLS)
    write("04_baselines.ipynb", make_notebook_04.CELLS)
