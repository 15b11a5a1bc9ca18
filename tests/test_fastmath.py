"""The float32 polynomial sin/cos against float64 NumPy, in every quadrant, and its derivative."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadswitch_jax.core.fastmath import sincos


@pytest.mark.parametrize("half_width", [np.pi / 4, 4.0, 100.0, 1.0e4])
def test_float32_polynomial_matches_float64_numpy(half_width):
    x = np.linspace(-half_width, half_width, 400_001).astype(np.float32)
    s, c = jax.jit(sincos)(x)
    assert s.dtype == jnp.float32 and c.dtype == jnp.float32
    exact = x.astype(np.float64)
    # about 1.5 ulp near 1; the float32 argument itself is exact, so this is the routine's own error
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(exact))) < 1.2e-7
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(exact))) < 1.2e-7


def test_quadrant_boundaries_and_signs():
    k = np.arange(-8, 9)
    x = (k * np.pi / 2).astype(np.float32)
    s, c = sincos(x)
    np.testing.assert_allclose(np.asarray(s), np.sin(x.astype(np.float64)), atol=2e-7)
    np.testing.assert_allclose(np.asarray(c), np.cos(x.astype(np.float64)), atol=2e-7)
    # just either side of each boundary the pieces meet
    for eps in (1e-4, -1e-4):
        xe = (k * np.pi / 2 + eps).astype(np.float32)
        se, ce = sincos(xe)
        np.testing.assert_allclose(np.asarray(se), np.sin(xe.astype(np.float64)), atol=2e-7)
        np.testing.assert_allclose(np.asarray(ce), np.cos(xe.astype(np.float64)), atol=2e-7)


def test_pythagorean_identity_and_exact_zero():
    x = np.linspace(-30, 30, 10_001).astype(np.float32)
    s, c = sincos(x)
    assert np.max(np.abs(np.asarray(s) ** 2 + np.asarray(c) ** 2 - 1.0)) < 3e-7
    s0, c0 = sincos(jnp.float32(0.0))
    assert float(s0) == 0.0 and float(c0) == 1.0


def test_derivative_is_cos_and_minus_sin():
    x = jnp.linspace(-7.0, 7.0, 1001, dtype=jnp.float32)
    ds = jax.vmap(jax.grad(lambda v: sincos(v)[0]))(x)
    dc = jax.vmap(jax.grad(lambda v: sincos(v)[1]))(x)
    # the custom JVP returns (cos, -sin) from the same polynomials: as accurate as the values themselves
    np.testing.assert_allclose(np.asarray(ds), np.cos(np.asarray(x, np.float64)), atol=1.2e-7)
    np.testing.assert_allclose(np.asarray(dc), -np.sin(np.asarray(x, np.float64)), atol=1.2e-7)
    # and it differentiates again (the rule calls the differentiable routine): sin'' = -sin
    dds = jax.vmap(jax.grad(jax.grad(lambda v: sincos(v)[0])))(x)
    np.testing.assert_allclose(np.asarray(dds), -np.sin(np.asarray(x, np.float64)), atol=1.2e-7)


def test_float64_takes_the_exact_functions():
    x = jnp.linspace(-20.0, 20.0, 1001, dtype=jnp.float64)  # the suite runs with jax_enable_x64 (conftest)
    s, c = sincos(x)
    assert s.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(x)))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(x)))
