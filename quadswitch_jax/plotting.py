"""Matplotlib figures of a rollout, in the layout of the paper's Figs. 3-8. Not imported by the core."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quadswitch_jax.core.disturbance import disturbance, reference  # noqa: E402
from quadswitch_jax.realism.actuation import unmix  # noqa: E402

_ERR_LABELS = ("$e_z$ (m)", r"$e_\phi$ (deg)", r"$e_\theta$ (deg)", r"$e_\psi$ (deg)")
_GAIN_LABELS = (r"$\hat\theta_0$", r"$\hat\theta_1$", r"$\hat\theta_2$", r"$\hat\theta_3$", r"$\zeta$", r"$\gamma$")


def _np(x):
    return np.asarray(x)


def fig_switching(traj):
    """Fig. 3: sigma(t), 1-based, for the plant and (if different) the controller."""
    fig, ax = plt.subplots(figsize=(7, 2.4))
    t = _np(traj.t)
    ax.step(t, _np(traj.plant_mode) + 1, where="post", label="plant phase")
    if not np.array_equal(_np(traj.plant_mode), _np(traj.controller_mode)):
        ax.step(t, _np(traj.controller_mode) + 1, where="post", ls="--", label="controller")
        ax.legend()
    ax.set(xlabel="t (s)", ylabel=r"$\sigma(t)$", title="Switching signal")
    ax.set_yticks(sorted(set((_np(traj.plant_mode) + 1).tolist()) | set((_np(traj.controller_mode) + 1).tolist())))
    fig.tight_layout()
    return fig


def fig_disturbance(traj, disturbance_params):
    """Fig. 4: the pulse disturbance d_p on yaw (and the sinusoid on z)."""
    t = _np(traj.t)
    d = np.stack([_np(disturbance(disturbance_params, ti)) for ti in t])
    fig, axes = plt.subplots(2, 1, figsize=(7, 3.6), sharex=True)
    axes[0].plot(t, d[:, 0])
    axes[0].set(ylabel="$d_z$ (N)", title="External disturbance")
    axes[1].plot(t, d[:, 3])
    axes[1].set(xlabel="t (s)", ylabel=r"$d_p$ on $\psi$ (N m)")
    fig.tight_layout()
    return fig


def fig_errors(traj, transient: float = 5.0, title: str | None = None):
    """Fig. 5: tracking errors, z in m, attitudes in degrees; the right column zooms on t >= transient;
    ``title`` above both (laid out once)."""
    t, e = _np(traj.t), _np(traj.error).copy()
    e[:, 1:] = np.degrees(e[:, 1:])
    late = t >= transient
    fig, axes = plt.subplots(4, 2, figsize=(10, 7), sharex="col", gridspec_kw={"width_ratios": [1, 2]})
    for i in range(4):
        axes[i, 0].plot(t, e[:, i], lw=1)
        axes[i, 0].set_ylabel(_ERR_LABELS[i])
        axes[i, 1].plot(t[late], e[late, i], lw=1)
        for ax in axes[i]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_title("Tracking errors")
    axes[0, 1].set_title(f"after the transient (t >= {transient:g} s)")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    if title is not None:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def fig_gains(traj, subsystem: int):
    """Figs. 6-8: theta_hat_0..3, zeta, gamma of one subsystem (1-based), with its active intervals shaded."""
    t = _np(traj.t)
    ad = traj.state.adaptive
    k = subsystem - 1
    series = [_np(ad.theta_hat)[:, k, j] for j in range(4)] + [_np(ad.zeta)[:, k], _np(ad.gamma)[:, k]]
    active = _np(traj.controller_mode) == k
    fig, axes = plt.subplots(3, 2, figsize=(8, 6), sharex=True)
    for ax, y, lab in zip(axes.T.ravel(), series, _GAIN_LABELS):
        ax.plot(t, y, lw=1)
        ax.fill_between(t, 0, 1, where=active, transform=ax.get_xaxis_transform(), color="C2", alpha=0.12, lw=0)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.suptitle(f"Gains of subsystem {subsystem} (shaded: active)")
    fig.tight_layout()
    return fig


def fig_lateral(traj):
    """Lateral drift of the unactuated x, y (the collocated design leaves them free)."""
    t, pos = _np(traj.t), _np(traj.state.plant.position)
    fig, ax = plt.subplots(figsize=(7, 2.6))
    ax.plot(t, pos[:, 0], label="x")
    ax.plot(t, pos[:, 1], label="y")
    ax.set(xlabel="t (s)", ylabel="m", title="Lateral position x, y (not controlled unless the outer loop is on)")
    ax.legend()
    fig.tight_layout()
    return fig


def fig_overview(traj):
    """One-page summary used in the README: sigma(t), z and z_d, attitude errors."""
    t, e = _np(traj.t), _np(traj.error)
    z = _np(traj.state.plant.position)[:, 2]
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 6), sharex=True, gridspec_kw={"height_ratios": [1, 2, 2]})
    axes[0].step(t, _np(traj.plant_mode) + 1, where="post", color="k")
    axes[0].set(ylabel=r"$\sigma$", yticks=[1, 2, 3])
    axes[1].plot(t, z, label="z")
    axes[1].plot(t, z - e[:, 0], "--", label="$z_d$")
    axes[1].set_ylabel("z (m)")
    axes[1].legend(loc="lower right")
    for i, name in enumerate([r"$\phi$", r"$\theta$", r"$\psi$"], start=1):
        axes[2].plot(t, np.degrees(e[:, i]), lw=1, label=name)
    axes[2].set(xlabel="t (s)", ylabel="attitude error (deg)", ylim=(-1.0, 1.0))
    axes[2].legend(loc="upper right", ncol=3)
    axes[0].set_title("Paper scenario: switched adaptive control through payload switches")
    fig.tight_layout()
    return fig


def _shade_phases(ax, t, phase, label: bool):
    """Shade the intervals of each 1-based payload phase in its own colour."""
    for k in sorted(set(phase.tolist())):
        ax.fill_between(t, 0, 1, where=phase == k, transform=ax.get_xaxis_transform(), color=f"C{k + 1}",
                        alpha=0.13, lw=0, step="post", label=f"phase {k}" if label else None)


def fig_mission(traj, scenario, actuation: str = "rotors"):
    """A mission at a glance, the payload phases shaded in every panel: z_d(t) (with its knots) and z;
    the four rotor thrusts against the rotor limits [0, rotor_thrust_max]; the total thrust T against
    4 x rotor_thrust_max and the weight m_sigma g of the phase.

    With ``actuation="rotors"`` the rotor thrusts are the simulated ones (after the motor lag); with
    another actuation, the thrusts the applied wrench needs (the unsaturated mixer inverse), to show
    how far a mission is from what four rotors can give.
    """
    t = _np(traj.t)
    phase = _np(traj.plant_mode) + 1
    z = _np(traj.state.plant.position)[:, 2]
    fine = np.linspace(t[0], t[-1], max(2000, t.size))
    z_of = jax.vmap(lambda ti: reference(scenario.reference, ti)[0][0])
    z_d = _np(z_of(jnp.asarray(fine)))
    act = scenario.actuator
    if actuation == "rotors":
        f = _np(traj.state.rotor_thrust)
    else:
        f = _np(jax.vmap(unmix, in_axes=(0, None))(traj.state.control, act))
    f_max = float(act.rotor_thrust_max)
    weight = _np(scenario.vehicle.mass)[phase - 1] * float(scenario.vehicle.gravity)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True, gridspec_kw={"height_ratios": [2, 1.5, 1.5]})
    axes[0].plot(fine, z_d, "--", color="k", lw=1, label="$z_d$")
    axes[0].plot(t, z, color="C0", label="z")
    knots = _np(scenario.reference.knot_time)
    if knots.size:
        axes[0].plot(knots, _np(z_of(jnp.asarray(knots))), "o", ms=3, color="k", label="knots")
    axes[0].set(ylabel="z (m)", title="Mission profile (shaded: payload phase)")
    for i in range(4):
        axes[1].plot(t, f[:, i], lw=1, label=f"$f_{i + 1}$")
    for y in (0.0, f_max):
        axes[1].axhline(y, color="r", ls=":", lw=1)
    axes[1].set(ylabel="rotor thrust (N)", ylim=(-0.05 * f_max, 1.08 * f_max))
    axes[2].plot(t, f.sum(axis=1), color="C0", lw=1, label="T")
    axes[2].plot(t, weight, color="k", ls="--", lw=1, label=r"$m_\sigma g$")
    axes[2].axhline(4 * f_max, color="r", ls=":", lw=1, label=r"4 $\times$ rotor max")
    axes[2].set(xlabel="t (s)", ylabel="thrust T (N)", ylim=(0, 4.3 * f_max))
    for ax in axes:
        _shade_phases(ax, t, phase, label=ax is axes[0])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=3, fontsize=8)
    axes[1].legend(loc="upper right", ncol=4, fontsize=8)
    axes[2].legend(loc="upper right", ncol=3, fontsize=8)
    fig.tight_layout()
    return fig


def save_paper_figures(traj, disturbance_params, out_dir, transient: float = 5.0) -> list[Path]:
    """Write Figs. 3-8 (and the lateral drift and overview) as PNG into ``out_dir``."""
    out = Path(out_dir)
    n = int(np.max(_np(traj.plant_mode))) + 1
    adaptive = traj.state.adaptive is not None  # the baselines have no adaptive gains to plot
    n = max(n, int(np.max(_np(traj.controller_mode))) + 1, _np(traj.state.adaptive.zeta).shape[-1] if adaptive else 0)
    figs = {
        "fig3_switching.png": fig_switching(traj),
        "fig4_disturbance.png": fig_disturbance(traj, disturbance_params),
        "fig5_tracking_errors.png": fig_errors(traj, transient),
        "lateral_drift.png": fig_lateral(traj),
        "overview.png": fig_overview(traj),
    }
    for k in range(1, n + 1 if adaptive else 1):
        figs[f"fig{5 + k}_gains_subsystem{k}.png"] = fig_gains(traj, k)
    paths = []
    for name, fig in figs.items():
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
