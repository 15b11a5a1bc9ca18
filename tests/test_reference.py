"""The closed loop against SciPy integrations of the independent transcription in reference_model.py."""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import quadswitch_jax as qs
from tests import reference_model as ref

PRM = ref.unpack_paper()
P_ALL = [ref.lyapunov_P(PRM["K1"][s] * np.ones(4), PRM["K2"][s] * np.ones(4), PRM["Qd"] * np.ones(8)) for s in range(3)]
VARRHO = np.array([2.0 / np.linalg.eigvalsh(P).max() for P in P_ALL])
SWITCHES = (0.25, 0.5)  # on the step grid, so both sides switch at the same instant
MODES = (1, 2, 3)


def _scenario():
    s = qs.paper_scenario()
    sched = qs.make_schedule(SWITCHES, MODES)
    return dataclasses.replace(s, plant_schedule=sched, controller_schedule=sched)


def _mode(t):
    return int(np.searchsorted(SWITCHES, t + 1e-12, side="right"))


def _pack(y, th, z, g):
    return np.concatenate([y, th.ravel(), z, g])


def _unpack(v):
    return v[:12], v[12:24].reshape(3, 4), v[24:27], v[27:30]


def _closed_loop_rhs(t, v, s, qdd_meas):
    y, th, z, g = _unpack(v)
    tau, nr, Y = ref.law(y, t, qdd_meas, th, z, g, s, PRM, P_ALL)
    dy = ref.plant_rhs(y, tau, PRM["m"][s], PRM["I"][s], PRM["l"], PRM["g"], ref.disturbance(t))
    dth, dz, dg = ref.rates(th, z, g, s, nr, Y, PRM, VARRHO)
    return _pack(dy, dth, dz, dg)


def _y0():
    return np.array([0.1, 0.1, 0.0, 0.1, 0.1, 0.1, 0, 0, 0, 0, 0, 0], dtype=float)


def _jax_final(config):
    res = qs.simulate(_scenario(), config)
    p = res.final.plant
    y = np.concatenate([np.asarray(p.position), np.asarray(p.euler), np.asarray(p.velocity), np.asarray(p.euler_rates)])
    return y, res.final.adaptive


def test_continuous_timing_without_accel_matches_solve_ivp():
    """accel='none' makes the closed loop a plain ODE: one SciPy run per switching interval."""
    T = 0.75
    v = _pack(_y0(), np.tile(PRM["th0"], (3, 1)), np.ones(3), np.ones(3))
    t0 = 0.0
    for t1 in list(SWITCHES) + [T]:
        sol = solve_ivp(_closed_loop_rhs, (t0, t1), v, args=(_mode(t0), np.zeros(4)), method="DOP853", rtol=1e-11, atol=1e-12)
        v, t0 = sol.y[:, -1], t1
    y_ref, th_ref, z_ref, g_ref = _unpack(v)
    y, ad = _jax_final(qs.paper_config(t_final=T, dt=1e-4, timing="continuous", accel="none", save_every=500,
                                       integrator="rk4"))
    # RK4 at 0.1 ms with the law re-evaluated per stage; the boundary-layer kink limits the order locally.
    np.testing.assert_allclose(y, y_ref, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(ad.theta_hat, th_ref, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ad.zeta, z_ref, rtol=1e-6)
    np.testing.assert_allclose(ad.gamma, g_ref, rtol=1e-6)


def test_continuous_timing_with_sampled_accel_matches_solve_ivp():
    """accel='previous_step': q'' is held over each step; SciPy integrates step by step."""
    dt, T = 1e-3, 0.3
    v = _pack(_y0(), np.tile(PRM["th0"], (3, 1)), np.ones(3), np.ones(3))
    qdd = np.zeros(4)
    for k in range(int(round(T / dt))):
        t0 = k * dt
        s = _mode(t0)
        sol = solve_ivp(_closed_loop_rhs, (t0, t0 + dt), v, args=(s, qdd), method="DOP853", rtol=1e-12, atol=1e-13)
        v = sol.y[:, -1]
        y, th, z, g = _unpack(v)
        tau, _, _ = ref.law(y, t0 + dt, qdd, th, z, g, s, PRM, P_ALL)
        qdd = ref.qdd_of(y, tau, PRM["m"][s], PRM["I"][s], PRM["l"], PRM["g"], ref.disturbance(t0 + dt))
    y_ref, th_ref, _, _ = _unpack(v)
    y, ad = _jax_final(qs.paper_config(t_final=T, dt=dt, timing="continuous", save_every=100, integrator="rk4"))
    np.testing.assert_allclose(y, y_ref, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ad.theta_hat, th_ref, rtol=1e-5, atol=1e-8)


# (integrator, rtol of the plant state): RK4's error within a held step is ~1e-12; RK2's (the default)
# is O(dt^3) per step, ~1e-5 relative after 750 steps here (measured 1.1e-5 on the x, y drift).
ZOH_TOLERANCES = [("rk4", 1e-8), ("rk2", 5e-5)]


@pytest.mark.parametrize("integrator, rtol", ZOH_TOLERANCES)
def test_default_zoh_timing_matches_stepwise_reference(integrator, rtol):
    """The default: law sampled once per step, plant by SciPy with tau held, gains by the exact
    solution of their held linear ODE, q'' measured at the end of the step."""
    dt, T = 1e-3, 0.75
    y = _y0()
    th, z, g = np.tile(PRM["th0"], (3, 1)), np.ones(3), np.ones(3)
    qdd = np.zeros(4)
    for k in range(int(round(T / dt))):
        t0 = k * dt
        s = _mode(t0)
        tau, nr, Y = ref.law(y, t0, qdd, th, z, g, s, PRM, P_ALL)
        m, inertia = PRM["m"][s], PRM["I"][s]
        sol = solve_ivp(lambda t, x: ref.plant_rhs(x, tau, m, inertia, PRM["l"], PRM["g"], ref.disturbance(t)),
                        (t0, t0 + dt), y, method="DOP853", rtol=1e-12, atol=1e-13)
        # held linear laws x' = a - c x, solved exactly over the step
        relax = lambda x, a, c: a / c + (x - a / c) * np.exp(-c * dt)
        th, z, g = th.copy(), z.copy(), g.copy()
        zeta_c = 1 + th[s, 3] * Y[3] * nr
        for j in range(3):
            if j == s:
                z[j] = relax(z[j], PRM["eps_bar"], zeta_c)
                th[j] = relax(th[j], nr * Y, PRM["alpha"])
            else:
                g[j] = relax(g[j], PRM["eps"], 1 + VARRHO[j] / 2 * np.sum(th[j] ** 2))
        y = sol.y[:, -1]
        qdd = ref.qdd_of(y, tau, m, inertia, PRM["l"], PRM["g"], ref.disturbance(t0 + dt))
    y_jax, ad = _jax_final(qs.paper_config(t_final=T, dt=dt, save_every=250, integrator=integrator))
    # identical discrete algorithm; the integrator vs DOP853 within each held step
    np.testing.assert_allclose(y_jax, y, rtol=rtol, atol=1e-2 * rtol)
    np.testing.assert_allclose(ad.theta_hat, th, rtol=rtol, atol=1e-4 * rtol)
    np.testing.assert_allclose(ad.zeta, z, rtol=rtol)
    np.testing.assert_allclose(ad.gamma, g, rtol=rtol)
