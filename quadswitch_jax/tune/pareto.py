"""Trade-offs a designer asks for: tracking against peak thrust (and the dwell time the gains demand).

:func:`pareto_front` tunes the same controller on the same mission, variants and budget K times, with
an increasing weight on the peak thrust term of the objective (``max_thrust_N`` in
:data:`~quadswitch_jax.tune.mission.OBJECTIVE_METRICS`; 0 for the first point, then geometric), and
judges every point by its own held-out sweep. Each point is a loadable gains file; the front is the
non-dominated set in (median RMS e_z, median peak thrust) of the held-out sweeps, and every point
also reports vartheta* of (10), the average dwell time its gains demand of the switching schedule.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from quadswitch_jax import outdir
from quadswitch_jax.tune.mission import OBJECTIVE_METRICS

THRUST = OBJECTIVE_METRICS.index("max_thrust_N")


def thrust_weights(k: int, low: float = 0.01, high: float = 1.0) -> tuple[float, ...]:
    """``k`` peak-thrust weights: 0, then ``k - 1`` geometric from ``low`` to ``high``."""
    if not (isinstance(k, int) and k >= 2):
        raise ValueError(f"--pareto needs at least 2 points; got {k!r}")
    return (0.0,) + tuple(float(w) for w in np.geomspace(low, high, k - 1))


def non_dominated(points: list[dict], keys=("rms_e_z_m_q50", "max_thrust_N_q50")) -> list[int]:
    """Indices of the points no other point beats on every key (lower is better) and ties on none."""
    front = []
    for i, p in enumerate(points):
        dominated = any(all(q[k] <= p[k] for k in keys) and any(q[k] < p[k] for k in keys)
                        for j, q in enumerate(points) if j != i)
        if not dominated:
            front.append(i)
    return front


def pareto_front(base, config, settings, *, spec=None, out_dir, points: int = 5, progress: bool = True,
                 plots: bool = True, devices=None) -> list[dict]:
    """Tune ``points`` times with the peak-thrust weights of :func:`thrust_weights`; write
    ``out_dir/point_<k>/`` (each with ``tuned_gains.json`` and its verdict), ``pareto.json`` and ``pareto.png``."""
    from quadswitch_jax.sim import scenario_files
    from quadswitch_jax.tune.loop import tune

    out_dir = Path(out_dir)
    weights = thrust_weights(points)  # refuses K < 2 before any work
    if settings.n_test < 1:
        raise ValueError(f"--pareto needs a held-out verdict per point: --n-test (TuneSettings.n_test) must be >= 1; "
                         f"got {settings.n_test}")
    rows = []
    for k, w in enumerate(weights):
        metrics = list(settings.weights.metrics)
        metrics[THRUST] = w
        s = dataclasses.replace(settings, weights=dataclasses.replace(settings.weights, metrics=tuple(metrics)))
        where = out_dir / f"point_{k}"
        result = tune(base, config, s, spec=spec, out_dir=where, progress=progress, plots=plots, devices=devices)
        scenario_files.save_gains(where / "tuned_gains.json", result.gains, group=result.group, controller=result.controller,
                      tune=result.summary())
        v = result.verdict
        if v is None:
            raise ValueError("--pareto needs a held-out verdict per point: --n-test must be >= 1")
        by = {r["metric"]: r for r in v.rows}
        rows.append({"point": k, "thrust_weight": w, "gains_file": str(where / "tuned_gains.json"),
                     "rms_e_z_m_q50": by["rms_e_z_m"]["tuned_q50"], "max_thrust_N_q50": by["max_thrust_N"]["tuned_q50"],
                     "max_e_att_rad_q50": by["max_e_att_rad"]["tuned_q50"],
                     "adt_threshold_s": result.adt_threshold_after, "guards_pass": v.passed,
                     "base_rms_e_z_m_q50": by["rms_e_z_m"]["base_q50"], "base_max_thrust_N_q50": by["max_thrust_N"]["base_q50"]})
        if v.realistic is not None:  # what the point does on a vehicle with noisy sensors and rotors
            real = {r["metric"]: r for r in v.realistic.rows}
            rows[-1].update(realistic_rms_e_z_m_q50=real["rms_e_z_m"]["tuned_q50"],
                            realistic_saturation_fraction_q50=real["saturation_fraction"]["tuned_q50"],
                            realistic_saturation_fraction_q99=real["saturation_fraction"]["tuned_q99"])
    front = non_dominated(rows)
    for i, r in enumerate(rows):
        r["on_front"] = i in front
    outdir.write_json(out_dir / "pareto.json", rows)
    if plots:
        _figure(rows, out_dir / "pareto.png")
    return rows


def _figure(rows: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    x = [r["max_thrust_N_q50"] for r in rows]
    y = [100 * r["rms_e_z_m_q50"] for r in rows]
    c = [r["adt_threshold_s"] for r in rows]
    sc = ax.scatter(x, y, c=c, cmap="viridis", s=60, zorder=3)
    front = sorted((r for r in rows if r["on_front"]), key=lambda r: r["max_thrust_N_q50"])
    ax.plot([r["max_thrust_N_q50"] for r in front], [100 * r["rms_e_z_m_q50"] for r in front], "k--", lw=1, zorder=2)
    ax.scatter([rows[0]["base_max_thrust_N_q50"]], [100 * rows[0]["base_rms_e_z_m_q50"]], marker="x", color="r", s=80,
               label="base gains", zorder=4)
    for r in rows:
        ax.annotate(f"w={r['thrust_weight']:.2g}", (r["max_thrust_N_q50"], 100 * r["rms_e_z_m_q50"]), fontsize=7,
                    textcoords="offset points", xytext=(4, 4))
    fig.colorbar(sc, label="vartheta* of (10) (s)")
    ax.set(xlabel="peak thrust, median over the held-out sweep (N)", ylabel="RMS $e_z$, median (cm)",
           xscale="log", title="Tracking vs peak thrust (each point tuned and judged on its own held-out sweep)")
    ax.title.set_fontsize(8)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
