import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadswitch_jax as qs
from tests.reference_model import lyapunov_P


@pytest.mark.parametrize("seed", range(4))
def test_lyapunov_matches_scipy_full_8x8(seed):
    rng = np.random.default_rng(seed)
    k1, k2, q = rng.uniform(0.5, 300, 4), rng.uniform(0.5, 200, 4), rng.uniform(0.1, 5, 8)
    P = np.asarray(qs.lyapunov_matrix(k1, k2, q))
    np.testing.assert_allclose(P, lyapunov_P(k1, k2, q), rtol=1e-10, atol=1e-14)
    A = np.block([[np.zeros((4, 4)), np.eye(4)], [-np.diag(k1), -np.diag(k2)]])
    residual = A.T @ P + P @ A + np.diag(q)
    assert np.abs(residual).max() < 1e-9 * np.abs(P).max()  # solves the equation to round-off
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_bounds_match_numpy_eigenvalues():
    rng = np.random.default_rng(7)
    k1, k2, q = rng.uniform(1, 200, (3, 4)), rng.uniform(1, 200, (3, 4)), rng.uniform(0.5, 3, (3, 8))
    b = qs.lyapunov_bounds(k1, k2, q)
    for s in range(3):
        ev = np.linalg.eigvalsh(lyapunov_P(k1[s], k2[s], q[s]))
        np.testing.assert_allclose(b.lam_min_p[s], ev.min(), rtol=1e-9)
        np.testing.assert_allclose(b.lam_max_p[s], ev.max(), rtol=1e-9)
        np.testing.assert_allclose(b.varrho_sigma[s], q[s].min() / ev.max(), rtol=1e-9)


def test_lyapunov_gradient_matches_finite_differences():
    def f(k1, k2, q):
        b = qs.lyapunov_bounds(k1, k2, q)
        return jnp.log(b.lam_max_p[0] / b.lam_min_p[0]) + jnp.sum(qs.lyapunov_matrix(k1, k2, q)[0] ** 2)

    k1 = jnp.array([[120.0, 130, 140, 150]])
    k2 = jnp.array([[100.0, 90, 80, 110]])
    q = jnp.full((1, 8), 2.0)
    grads = jax.grad(f, argnums=(0, 1, 2))(k1, k2, q)
    for arg, g in enumerate(grads):
        args = [np.asarray(k1), np.asarray(k2), np.asarray(q)]
        for idx in [(0, 0), (0, 3)]:
            h = 1e-6 * max(1.0, abs(args[arg][idx]))
            plus = [a.copy() for a in args]
            minus = [a.copy() for a in args]
            plus[arg][idx] += h
            minus[arg][idx] -= h
            fd = (f(*plus) - f(*minus)) / (2 * h)
            np.testing.assert_allclose(g[idx], fd, rtol=1e-6)


def test_safe_norm_value_and_zero_gradient():
    x = jnp.array([3.0, 4.0])
    assert qs.safe_norm(x) == 5.0
    g0 = jax.grad(qs.safe_norm)(jnp.zeros(3))
    assert np.all(np.isfinite(g0)) and np.all(g0 == 0)
    np.testing.assert_allclose(jax.grad(qs.safe_norm)(x), x / 5.0)
