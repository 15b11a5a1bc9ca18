
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadswitch_jax.core import integrators
from quadswitch_jax.core.state import PlantState
from quadswitch_jax.plants.paper import (
    RigidBody,
    actuated_acceleration,
    plant_rhs,
    rotation_matrix,
    thrust_direction,
)
from tests import reference_model as ref

BODY = RigidBody(*map(jnp.asarray, (1.6, 0.011, 0.010, 1.27e-4, 0.2, 9.81)))


def flat(s: PlantState):
    return np.concatenate([np.asarray(s.position), np.asarray(s.euler), np.asarray(s.velocity), np.asarray(s.euler_rates)])


def from_flat(y):
    y = jnp.asarray(y)
    return PlantState(y[0:3], y[3:6], y[6:9], y[9:12])


def run_held(y0, tau, d_fn, dt, n, integrator="rk4"):
    step = integrators.INTEGRATORS[integrator]

    @jax.jit
    def go(y):
        def body(y, k):
            t = k * dt
            return step(lambda x, s: plant_rhs(x, tau, BODY, d_fn(t + s)), y, dt), None
        return jax.lax.scan(body, y, jnp.arange(n))[0]

    return go(from_flat(y0))


@pytest.mark.parametrize("psi", [0.0, 0.7, -2.0])
def test_hover_stays_put(psi):
    y0 = np.zeros(12)
    y0[:3] = [1.0, -2.0, 3.0]
    y0[5] = psi
    tau = jnp.array([1.6 * 9.81, 0.0, 0.0, 0.0])
    final = run_held(y0, tau, lambda t: jnp.zeros(4), 1e-3, 5000)
    np.testing.assert_allclose(flat(final), y0, atol=1e-12)  # exact equilibrium: no drift in float64


def test_free_fall_is_exact_parabola():
    # With T = 0 the motion is z(t) = z0 + v0 t - g t^2 / 2: RK4 integrates a quadratic exactly.
    y0 = np.zeros(12)
    y0[2], y0[8] = 10.0, 1.5
    y0[3:6] = [0.3, -0.2, 1.0]
    final = run_held(y0, jnp.zeros(4), lambda t: jnp.zeros(4), 1e-3, 2000)
    t = 2.0
    np.testing.assert_allclose(float(final.position[2]), 10.0 + 1.5 * t - 0.5 * 9.81 * t * t, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(final.position[:2]), 0.0, atol=1e-12)


@pytest.mark.parametrize("angles", [(0.1, 0.2, 0.3), (-1.2, 0.9, 2.5), (0.0, 0.0, 0.0)])
def test_rotation_matrix_orthonormal(angles):
    R = np.asarray(rotation_matrix(jnp.asarray(angles)))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    np.testing.assert_allclose(R[2], np.asarray(thrust_direction(jnp.asarray(angles))), atol=1e-15)


def test_plant_matches_scipy_solve_ivp():
    """Tumbling flight with a time-varying disturbance against SciPy's DOP853 on separately written (A1)."""
    y0 = np.array([0.1, -0.2, 1.0, 0.2, -0.15, 0.3, 0.5, -0.3, 0.2, 1.5, -2.0, 3.0])
    tau = np.array([17.0, 2e-3, -1e-3, 5e-5])
    d_fn_np = lambda t: np.array([0.3 * np.sin(2 * t), 1e-3 * np.cos(t), 0.0, 2e-5 * np.sin(3 * t)])
    d_fn = lambda t: jnp.stack([0.3 * jnp.sin(2 * t), 1e-3 * jnp.cos(t), 0.0 * t, 2e-5 * jnp.sin(3 * t)])
    T = 2.0
    sol = solve_ivp(lambda t, y: ref.plant_rhs(y, tau, 1.6, (0.011, 0.010, 1.27e-4), 0.2, 9.81, d_fn_np(t)),
                    (0, T), y0, method="DOP853", rtol=1e-12, atol=1e-12)
    final = flat(run_held(y0, jnp.asarray(tau), d_fn, 1e-3, 2000))
    # RK4 at 1 ms: global error O(dt^4); angular rates of a few rad/s make it ~1e-9 here.
    np.testing.assert_allclose(final, sol.y[:, -1], rtol=1e-7, atol=1e-8)


def test_integrator_orders():
    y0 = np.array([0.0, 0.0, 1.0, 0.3, -0.2, 0.1, 0.0, 0.0, 0.0, 1.0, -1.0, 2.0])
    tau = jnp.array([16.0, 1e-3, -1e-3, 2e-5])
    zero = lambda t: jnp.zeros(4)
    fine = flat(run_held(y0, tau, zero, 1e-4, 10000, "rk4"))
    for name, order in [("euler", 1), ("rk2", 2), ("rk4", 4)]:
        errs = [np.abs(flat(run_held(y0, tau, zero, h, int(round(1.0 / h)), name)) - fine).max() for h in (0.02, 0.01)]
        observed = np.log2(errs[0] / errs[1])
        assert abs(observed - order) < 0.3, (name, observed)


def test_actuated_acceleration_is_rhs_projection():
    s = PlantState(jnp.array([0.0, 0.0, 1.0]), jnp.array([0.2, -0.1, 0.4]), jnp.zeros(3), jnp.array([1.0, 2.0, -1.0]))
    tau, d = jnp.array([15.0, 1e-3, 2e-3, 1e-5]), jnp.array([0.1, 0.0, 0.0, 1e-5])
    full = plant_rhs(s, tau, BODY, d)
    qdd = actuated_acceleration(s, tau, BODY, d)
    np.testing.assert_allclose(qdd, np.concatenate([full.velocity[2:], full.euler_rates]), rtol=1e-14)
