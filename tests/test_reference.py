"""The closed loop against SciPy integrations of the independent transcription in reference_model.py."""

import dataclasses

import jax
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


def exact_pulse(t0, dt):
    """The yaw pulse over the step [t0, t0 + dt) whose ends lie on the pulse's edges or away from them."""
    return ref.disturbance(t0 + 0.5 * dt)[3]


def trapezoid_pulse(t0, dt):
    """The pulse as an explicit trapezoid (Heun, the default RK2) samples it: d(t0) and d(t0 + dt) with half
    weight each. A step that ends on an edge of [20, 25) gets half the next side's value: Heun's rule moves a
    grid-aligned edge dt/2 earlier (docs/model.md, "the yaw pulse on the step grid")."""
    return 0.5 * (ref.disturbance(t0)[3] + ref.disturbance(t0 + dt)[3])


def zoh_reference(y, th, z, g, qdd, k0, n_steps, dt, mode, record_every=None, pulse_of_step=exact_pulse):
    """The default (ZOH) algorithm written independently: the law sampled once per step, the plant by SciPy
    with tau held, the gains by the exact solution of their held linear ODE, q'' measured at the end of the
    step. Starts at step ``k0`` from (y, th, z, g, qdd); returns the final values and, every ``record_every``
    steps, (t, y) for the error history."""
    th, z, g, qdd = np.array(th, float), np.array(z, float), np.array(g, float), np.array(qdd, float)
    y = np.array(y, float)
    history = []
    for k in range(k0, k0 + n_steps):
        t0 = k * dt
        s = mode(t0)
        tau, nr, Y = ref.law(y, t0, qdd, th, z, g, s, PRM, P_ALL)
        m, inertia = PRM["m"][s], PRM["I"][s]
        pulse = pulse_of_step(t0, dt)  # the pulse edges lie on the step grid: one value per step
        sol = solve_ivp(lambda t, x: ref.plant_rhs(x, tau, m, inertia, PRM["l"], PRM["g"],
                                                   np.append(ref.disturbance(t)[:3], pulse)),
                        (t0, t0 + dt), y, method="DOP853", rtol=1e-12, atol=1e-13)
        # held linear laws x' = a - c x, solved exactly over the step
        relax = lambda x, a, c: a / c + (x - a / c) * np.exp(-c * dt)  # noqa: E731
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
        if record_every and (k + 1 - k0) % record_every == 0:
            history.append(((k + 1) * dt, y.copy()))
    return y, th, z, g, history


def _tracking_error(t, y):
    """(e_z, e_phi, e_theta, e_psi) of the paper's reference z_d = 2 + sin(0.1 t), attitude 0."""
    return np.array([y[2] - (2.0 + np.sin(0.1 * t)), y[3], y[4], y[5]])


@pytest.mark.parametrize("integrator, rtol", ZOH_TOLERANCES)
def test_default_zoh_timing_matches_stepwise_reference(integrator, rtol):
    """The default timing from t = 0 (the initial transient, switches moved to 0.25 and 0.5 s)."""
    dt, T = 1e-3, 0.75
    y, th, z, g, _ = zoh_reference(_y0(), np.tile(PRM["th0"], (3, 1)), np.ones(3), np.ones(3), np.zeros(4), 0,
                                   int(round(T / dt)), dt, _mode)
    y_jax, ad = _jax_final(qs.paper_config(t_final=T, dt=dt, save_every=250, integrator=integrator))
    # identical discrete algorithm; the integrator vs DOP853 within each held step
    np.testing.assert_allclose(y_jax, y, rtol=rtol, atol=1e-2 * rtol)
    np.testing.assert_allclose(ad.theta_hat, th, rtol=rtol, atol=1e-4 * rtol)
    np.testing.assert_allclose(ad.zeta, z, rtol=rtol)
    np.testing.assert_allclose(ad.gamma, g, rtol=rtol)


# Every event of the paper schedule (docs/model.md): the four payload switches and both edges of the yaw pulse.
PAPER_EVENTS = [(8.0, "switch 1 -> 2"), (11.0, "switch 2 -> 3"), (20.0, "yaw pulse on"), (25.0, "yaw pulse off"),
                (30.0, "switch 3 -> 2"), (45.0, "switch 2 -> 1")]


def _paper_mode(t):
    return [0, 1, 2, 1, 0][int(np.searchsorted(qs.sim.scenarios.PAPER_SWITCH_TIMES, t + 1e-12, side="right"))]


@pytest.mark.parametrize("event, what", PAPER_EVENTS, ids=[w for _, w in PAPER_EVENTS])
def test_paper_scenario_matches_the_reference_across_every_switch_and_the_yaw_pulse(paper_run, event, what):
    """The 60 s paper run (float64, RK2, dt = 1 ms, the default) against the independent ZOH reference over
    0.5 s around each event: the reference starts from the run's saved state 0.2 s before the event (plant,
    every subsystem's adaptive gains, the held q'') and follows the paper schedule, the paper's pulse and
    z_d on its own. States and the tracking errors at every saved point (0.1 s apart) must agree.

    The pulse is taken as the default RK2 samples a grid-aligned edge (``trapezoid_pulse``): against the exact
    pulse (``exact_pulse``) the yaw state differs by 7e-4 to 1.4e-3 relative 0.3 s after an edge (measured), the
    effect of moving the edge by dt / 2: checked below to be far above RK2's own error, so the trapezoid is what
    the match rests on."""
    result, config = paper_run
    dt, every = config.dt, config.save_every
    assert qs.sim.scenarios.PAPER_SWITCH_TIMES == (8.0, 11.0, 30.0, 45.0) and PRM["m"][_paper_mode(46.0)] == 1.5
    t = np.asarray(result.trajectory.t)
    i0 = int(np.argmin(np.abs(t - (event - 0.2))))
    st = jax.tree.map(np.asarray, result.trajectory.state)
    p = st.plant
    y0 = np.concatenate([p.position[i0], p.euler[i0], p.velocity[i0], p.euler_rates[i0]])
    ad = st.controller
    k0 = int(round(t[i0] / dt))
    n = 5 * every
    y, th, z, g, history = zoh_reference(y0, ad.theta_hat[i0], ad.zeta[i0], ad.gamma[i0], st.accel_meas[i0], k0, n, dt,
                                         _paper_mode, record_every=every, pulse_of_step=trapezoid_pulse)
    i1 = i0 + 5
    y_jax = np.concatenate([p.position[i1], p.euler[i1], p.velocity[i1], p.euler_rates[i1]])
    rtol = dict(ZOH_TOLERANCES)["rk2"]  # RK2 within each held step vs DOP853 (the test above, 750 steps)
    np.testing.assert_allclose(y_jax, y, rtol=rtol, atol=1e-2 * rtol)
    np.testing.assert_allclose(ad.theta_hat[i1], th, rtol=rtol, atol=1e-4 * rtol)
    np.testing.assert_allclose(ad.zeta[i1], z, rtol=rtol)
    np.testing.assert_allclose(ad.gamma[i1], g, rtol=rtol)
    e_jax = np.asarray(result.trajectory.error)[i0 + 1:i1 + 1]
    e_ref = np.array([_tracking_error(tk, yk) for tk, yk in history])
    np.testing.assert_allclose(t[i0 + 1:i1 + 1], [tk for tk, _ in history], rtol=1e-12)
    scale = np.abs(e_ref).max(axis=0)  # each error component against its own size in the window
    # 1e-4: twice the state tolerance (e_psi right after a pulse edge measured 6.7e-5 of its window's size)
    assert np.all(np.abs(e_jax - e_ref) <= 2 * rtol * scale + 1e-12), (what, np.abs(e_jax - e_ref).max(axis=0), scale)
    if "pulse" in what:  # the exact pulse: the half-step edge moves psi' by far more than RK2's error
        y_exact = zoh_reference(y0, ad.theta_hat[i0], ad.zeta[i0], ad.gamma[i0], st.accel_meas[i0], k0, n, dt,
                                _paper_mode, pulse_of_step=exact_pulse)[0]
        psi_rate = 11
        assert abs(y_jax[psi_rate] - y_exact[psi_rate]) > 20 * abs(y_jax[psi_rate] - y[psi_rate])

