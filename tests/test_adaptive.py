import jax.numpy as jnp
import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax.controllers.adaptive import adaptive_rates, adaptive_update
from tests import reference_model as ref


def _inputs():
    scn = qs.paper_scenario()
    g = scn.gains
    varrho = qs.lyapunov_bounds(g.k1, g.k2, g.q).varrho_sigma
    a = qs.AdaptiveState(jnp.array([[1.2, 1.3, 1.4, 1.5], [0.2, 0.1, 0.3, 0.4], [2.0, 0.5, 0.1, 0.9]]),
                         jnp.array([1.0, 0.3, 0.7]), jnp.array([0.9, 0.2, 0.05]))
    return g, varrho, a


@pytest.mark.parametrize("sigma", [0, 1, 2])
def test_rates_match_independent_transcription(sigma):
    g, varrho, a = _inputs()
    nr, Y = 0.37, jnp.array([1.0, 0.8, 0.64, 2.5])
    rates = adaptive_rates(a, sigma, nr, Y, g, varrho)
    prm = ref.unpack_paper()
    dth, dz, dg = ref.rates(np.asarray(a.theta_hat), np.asarray(a.zeta), np.asarray(a.gamma), sigma, nr,
                            np.asarray(Y), prm, np.asarray(varrho))
    np.testing.assert_allclose(rates.theta_hat, dth, rtol=1e-12)
    np.testing.assert_allclose(rates.zeta, dz, rtol=1e-12)
    np.testing.assert_allclose(rates.gamma, dg, rtol=1e-12)


def test_zoh_update_is_exact_solution_and_tends_to_euler():
    g, varrho, a = _inputs()
    nr, Y = 0.37, jnp.array([1.0, 0.8, 0.64, 2.5])
    # exact: theta_0 of the active subsystem with source nr*1 and decay alpha = 0.6 over dt = 0.5
    dt = 0.5
    new = adaptive_update(a, 1, nr, Y, g, varrho, dt)
    x0, src, c = 0.2, 0.37, 0.6
    np.testing.assert_allclose(new.theta_hat[1, 0], src / c + (x0 - src / c) * np.exp(-c * dt), rtol=1e-12)
    # zeta_p: decay 1 + theta_3p |q''| ||r||
    c = 1 + 0.4 * 2.5 * 0.37
    np.testing.assert_allclose(new.zeta[1], 0.005 / c + (0.3 - 0.005 / c) * np.exp(-c * dt), rtol=1e-12)
    # small step: (update - x) / dt -> rate
    dt = 1e-7
    new = adaptive_update(a, 2, nr, Y, g, varrho, dt)
    rates = adaptive_rates(a, 2, nr, Y, g, varrho)
    for got, x, r in [(new.theta_hat, a.theta_hat, rates.theta_hat), (new.zeta, a.zeta, rates.zeta),
                      (new.gamma, a.gamma, rates.gamma)]:
        np.testing.assert_allclose((np.asarray(got) - np.asarray(x)) / dt, r, rtol=1e-5, atol=1e-9)


def test_masks_exact_in_update():
    g, varrho, a = _inputs()
    new = adaptive_update(a, 0, 5.0, jnp.array([1.0, 3.0, 9.0, 40.0]), g, varrho, 1e-3)
    assert np.array_equal(new.theta_hat[1:], a.theta_hat[1:])  # inactive theta frozen, bit for bit
    assert np.array_equal(new.zeta[1:], a.zeta[1:])
    assert new.gamma[0] == a.gamma[0]  # active gamma constant
    assert np.all(new.gamma[1:] != a.gamma[1:]) and np.all(new.theta_hat[0] != a.theta_hat[0])


def test_masks_and_bounds_through_switching_run(paper_run):
    result, config = paper_run
    traj = result.trajectory
    ad = traj.state.adaptive
    th, z, gm = np.asarray(ad.theta_hat), np.asarray(ad.zeta), np.asarray(ad.gamma)
    mode = np.asarray(traj.controller_mode)
    # Between consecutive saves in which one subsystem stayed active, the others' theta/zeta and its
    # gamma must not move at all (exactly equal floats).
    same = mode[1:] == mode[:-1]
    checked = 0
    for k in np.nonzero(same)[0]:
        p = mode[k]
        for s in range(3):
            if s == p:
                assert gm[k + 1, s] == gm[k, s]
            else:
                assert np.array_equal(th[k + 1, s], th[k, s]) and z[k + 1, s] == z[k, s]
        checked += 1
    assert checked > 500
    # (12): theta_hat >= 0; 0 < zeta <= zeta(0); 0 < gamma <= gamma(0)
    assert np.all(th >= 0)
    assert np.all(z > 0) and np.all(z <= 1.0 + 1e-12)
    assert np.all(gm > 0) and np.all(gm <= 1.0 + 1e-12)
    # Sec. 5 facts: after settling, leakage drives zeta to ~eps_bar and gamma to ~eps (docs/model.md)
    final = result.final.adaptive
    assert abs(float(final.zeta[0]) - 0.005) < 1e-3  # subsystem 1 active at the end
    assert np.all(np.asarray(final.gamma[1:]) < 0.01)
