"""Matplotlib figures of a Monte Carlo sweep: metric histograms, error vs payload mass, worst cases.

Not imported by the core, nor by ``import quadswitch_jax.sweep`` (loaded on first use of
``sweep.plots``; importing it selects the Agg backend). Worst-case trajectories are re-simulated with
:func:`quadswitch_jax.sweep.files.resimulate` (i.e. :func:`quadswitch_jax.sim.rollout`) and drawn with
:mod:`quadswitch_jax.plotting`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

from quadswitch_jax import plotting  # noqa: E402
from quadswitch_jax.sweep.metrics import metric_names  # noqa: E402

# (column, label, scale): angles are shown in degrees
HIST_METRICS = (
    ("rms_e_z_m", "RMS $e_z$ after transient (cm)", 100.0),
    ("max_e_z_m", "max $|e_z|$ after transient (cm)", 100.0),
    ("max_e_att_rad", "max attitude error after transient (deg)", np.degrees(1.0)),
    ("switch_peak_e_z_m", "largest $|e_z|$ after a switch (cm)", 100.0),
    ("switch_peak_e_att_rad", "largest attitude error after a switch (deg)", np.degrees(1.0)),
    ("settle_time_max_s", "longest re-settle time after a switch (s)", 1.0),
    ("max_lateral_m", "largest lateral drift (m)", 1.0),
    ("max_thrust_N", "peak thrust (N)", 1.0),
)
metric_names(*(column for column, _, _ in HIST_METRICS))


def _ok(columns):
    return ~np.asarray(columns["diverged"], bool)


def fig_histograms(columns, bins: int = 30):
    """Histograms of the error metrics over the non-diverged variants (non-finite values left out)."""
    present = [m for m in HIST_METRICS if m[0] in columns]
    ncol = 4
    nrow = -(-len(present) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.2 * ncol, 2.6 * nrow), squeeze=False)
    ok = _ok(columns)
    for ax, (name, label, scale) in zip(axes.ravel(), present):
        x = np.asarray(columns[name], float)[ok] * scale
        x = x[np.isfinite(x)]
        if x.size:
            ax.hist(x, bins=bins, color="C0")
        ax.set_xlabel(label, fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(present):]:
        ax.axis("off")
    n, k = ok.size, int((~ok).sum())
    fig.suptitle(f"{n} variants, {k} diverged (left out)")
    fig.tight_layout()
    return fig


def fig_error_vs_mass(columns, metric: str = "max_e_z_m", scale: float = 100.0, label: str = "max $|e_z|$ (cm)"):
    """``metric`` against each phase's mass; diverged variants as red crosses on the top edge."""
    phases = sorted(int(k.split("_")[1]) for k in columns if k.startswith("mass_") and k.endswith("_kg"))
    fig, axes = plt.subplots(1, len(phases), figsize=(3.6 * len(phases), 3.0), squeeze=False, sharey=True)
    ok = _ok(columns)
    y = np.asarray(columns[metric], float) * scale
    top = np.nanmax(np.where(np.isfinite(y) & ok, y, np.nan)) if np.any(ok & np.isfinite(y)) else 1.0
    for ax, p in zip(axes[0], phases):
        m = np.asarray(columns[f"mass_{p}_kg"], float)
        ax.scatter(m[ok], y[ok], s=8, alpha=0.6)
        if (~ok).any():
            ax.scatter(m[~ok], np.full((~ok).sum(), top * 1.05), marker="x", color="C3", label="diverged")
            ax.legend(fontsize=7)
        ax.set_xlabel(f"mass of phase {p} (kg)")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel(label)
    fig.tight_layout()
    return fig


def save_sweep_figures(columns, out_dir) -> list[Path]:
    """Write ``hist_metrics.png`` and ``error_vs_mass.png`` (variants flagged ``invalid``, dropped, left out)."""
    out = Path(out_dir)
    if "invalid" in columns:
        keep = ~np.asarray(columns["invalid"], bool)
        columns = {k: np.asarray(v)[keep] for k, v in columns.items() if k != "invalid"}
    paths = []
    for name, fig in (("hist_metrics.png", fig_histograms(columns)), ("error_vs_mass.png", fig_error_vs_mass(columns))):
        fig.savefig(out / name, dpi=100)
        plt.close(fig)
        paths.append(out / name)
    return paths


def replay_worst_cases(spec, seed, indices, config, base, first: int = 0):
    """The saved trajectories of the rows ``indices`` (variant ``first + i``), re-simulated: a list of
    ``Trajectory`` pytrees, one per row in order, each dispatched and not waited for
    (:func:`~quadswitch_jax.sweep.files.dispatch_many`); None for no rows."""
    from quadswitch_jax.core.metrics import STANDARD
    from quadswitch_jax.sweep.files import dispatch_many

    if not len(indices):
        return None
    # the figures read the trajectories only: the rollout's own metrics, not the sweep's (a smaller program)
    _, runs = dispatch_many(spec, seed, [first + int(i) for i in indices], config, base, observer=STANDARD)
    return [run.trajectory for run in runs]


def save_worst_cases(spec, seed, indices, config, base, out_dir, columns=None, first: int = 0,
                     trajectories=None) -> list[Path]:
    """Re-simulate the rows ``indices`` of ``columns`` (variant ``first + i``: a shard's rows start at its
    first variant) with a saved trajectory and write their error and switching figures
    (``worst_<rank>_variant<v>_errors.png``, ``..._switching.png``); ``trajectories``: the list of
    :func:`replay_worst_cases`, one per index, already dispatched (each figure waits for its own run only)."""
    out = Path(out_dir)
    paths = []
    if not len(indices):
        return paths
    if trajectories is None:
        trajectories = replay_worst_cases(spec, seed, indices, config, base, first)
    for rank, (i, trajectory) in enumerate(zip(indices, trajectories, strict=True), start=1):
        v = first + int(i)
        traj = jax.device_get(trajectory)
        tag = f"worst_{rank}_variant{v}"
        title = f"variant {v}"
        if columns is not None and bool(np.asarray(columns["diverged"])[i]):
            title += f": diverged at t = {float(np.asarray(columns['diverged_time_s'])[i]):.3f} s"
        fig = plotting.fig_errors(traj, title=title)
        for name, f in ((f"{tag}_errors.png", fig), (f"{tag}_switching.png", plotting.fig_switching(traj))):
            f.savefig(out / name, dpi=100)
            plt.close(f)
            paths.append(out / name)
    return paths


def fig_comparison(columns_by_controller: dict):
    """Box plots of the error metrics per controller (non-diverged variants) and the failure rates."""
    from quadswitch_jax.sweep.compare import COLUMNS

    names = list(columns_by_controller)
    present = [c for c in COLUMNS if all(c[0] in cols for cols in columns_by_controller.values())]
    n = len(present) + 1
    ncol = 4
    nrow = -(-n // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol, 2.9 * nrow), squeeze=False)
    axes = axes.ravel()
    for ax, (col, head, scale, unit) in zip(axes, present):
        data = []
        for name in names:
            cols = columns_by_controller[name]
            x = np.asarray(cols[col], float)[_ok(cols)] * scale
            data.append(x[np.isfinite(x)])
        ax.boxplot(data, whis=(1, 99), showfliers=False)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=25, fontsize=7)
        ax.set_title(f"{head} ({unit})", fontsize=9)
        ax.set_yscale("log" if all(d.size and d.min() > 0 for d in data) else "linear")
        ax.grid(alpha=0.3)
    ax = axes[len(present)]
    rates = [100.0 * np.mean(np.asarray(columns_by_controller[k]["diverged"], bool)) for k in names]
    ax.bar(range(len(names)), rates, color="C3")
    ax.set_xticks(range(len(names)), names, rotation=25, fontsize=7)
    ax.set_title("diverged (%)", fontsize=9)
    ax.set_ylim(0.0, max(1.0, 1.1 * max(rates)))
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.suptitle("Controllers compared on the same variants (boxes: quartiles, whiskers 1-99 %)")
    fig.tight_layout()
    return fig


def save_comparison_figure(columns_by_controller: dict, path) -> Path:
    fig = fig_comparison(columns_by_controller)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)
