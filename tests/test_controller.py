import jax.numpy as jnp
import numpy as np

import quadswitch_jax as qs
from quadswitch_jax.controllers.law import control_law, filtered_error, robust_term
from tests.reference_model import lyapunov_P


def test_filtered_error_is_BT_P_xi():
    g = qs.paper_scenario().gains
    blocks = qs.lyapunov_blocks(g.k1, g.k2, g.q)
    e, ed = jnp.array([0.3, -0.1, 0.2, 0.05]), jnp.array([-1.0, 0.4, 0.0, 2.0])
    for s in range(3):
        P = lyapunov_P(np.asarray(g.k1[s]), np.asarray(g.k2[s]), np.asarray(g.q[s]))
        expected = P[4:, :] @ np.concatenate([e, ed])
        np.testing.assert_allclose(filtered_error(e, ed, blocks, s), expected, rtol=1e-12)


def test_control_law_hand_computed():
    # Subsystem 1 of the paper, xi = e_z only: e = (-2, 0, 0, 0), e' = 0, q'' = (1, 0, 0, 0).
    # P_1 block for z: p12 = 2/(2*120) = 1/120, p22 = (2 + 2/120)/(2*100) = 0.0100833..
    # r = (p12 * -2, 0, 0, 0) -> ||r|| = 1/60 < varpi = 0.1 (inside the boundary layer)
    # ||xi|| = 2, Y = (1, 2, 4, 1), rho = 1.2 + 2.6 + 5.6 + 1.5 + 1 + 1 = 12.9
    # dtau_z = rho * r_z / varpi = 12.9 * (-1/60) / 0.1 = -2.15
    # tau_z = D_z (-K1 e - K2 e' - dtau + zdd_d) = 2 * (240 + 2.15 + 0) = 484.3
    scn = qs.paper_scenario()
    g = scn.gains
    blocks = qs.lyapunov_blocks(g.k1, g.k2, g.q)
    terms = control_law(jnp.array([-2.0, 0, 0, 0]), jnp.zeros(4), jnp.zeros(4), jnp.array([1.0, 0, 0, 0]),
                        g, blocks, scn.adaptive_init, 0)
    np.testing.assert_allclose(terms.rho, 12.9, rtol=1e-12)
    np.testing.assert_allclose(terms.r_norm, 1 / 60, rtol=1e-12)
    np.testing.assert_allclose(terms.tau, [484.3, 0, 0, 0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(terms.regressor, [1, 2, 4, 1], rtol=1e-12)


def test_robust_term_continuous_at_boundary_layer():
    varpi, rho = 0.1, 3.0
    direction = np.array([0.6, 0.0, -0.8, 0.0])
    vals = []
    for norm in (varpi * (1 - 1e-9), varpi, varpi * (1 + 1e-9)):
        r = jnp.asarray(direction * norm)
        vals.append(np.asarray(robust_term(rho, r, qs.safe_norm(r), varpi)))
    np.testing.assert_allclose(vals[0], vals[1], atol=1e-8)
    np.testing.assert_allclose(vals[2], vals[1], atol=1e-8)
    # outside: magnitude rho (unit direction); inside: proportional to ||r|| / varpi
    r = jnp.asarray(direction * 5.0)
    np.testing.assert_allclose(np.linalg.norm(robust_term(rho, r, qs.safe_norm(r), varpi)), rho, rtol=1e-12)
    r = jnp.asarray(direction * 0.02)
    np.testing.assert_allclose(np.linalg.norm(robust_term(rho, r, qs.safe_norm(r), varpi)), rho * 0.2, rtol=1e-12)
    r = jnp.zeros(4)
    assert np.all(robust_term(rho, r, qs.safe_norm(r), varpi) == 0)
