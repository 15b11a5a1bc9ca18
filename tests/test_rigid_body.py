"""The optional Newton-Euler plant (quadswitch_jax.plants.rigid_body) against independent references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadswitch_jax.core import integrators
from quadswitch_jax.core.state import PlantState
from quadswitch_jax.plants.base import RigidBody
from quadswitch_jax.plants.paper import plant_rhs, rotation_matrix
from quadswitch_jax.plants.rigid_body import (
    body_rates,
    euler_accelerations,
    euler_rate_matrix,
    inverse_euler_rate_matrix,
    rigid_body_acceleration,
    rigid_body_rhs,
)

PAPER_BODY = RigidBody(*map(jnp.asarray, (1.6, 0.011, 0.010, 1.27e-4, 0.2, 9.81)))
# A physically plausible, clearly asymmetric body for the tumbling tests.
TUMBLER = RigidBody(*map(jnp.asarray, (1.2, 0.011, 0.015, 0.021, 0.2, 9.81)))


def skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def random_attitudes(n, seed):
    rng = np.random.default_rng(seed)
    euler = np.column_stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.3, 1.3, n), rng.uniform(-np.pi, np.pi, n)])
    rates = rng.uniform(-3.0, 3.0, (n, 3))
    return euler, rates


def run_rk4(state, tau, body, d_fn, dt, n):
    """Fixed-step RK4 of rigid_body_rhs; returns the final state and the pitch history."""

    @jax.jit
    def go(y):
        def step(y, k):
            t = k * dt
            y = integrators.rk4(lambda x, s: rigid_body_rhs(x, tau, body, d_fn(t + s)), y, dt)
            return y, y
        return jax.lax.scan(step, y, jnp.arange(n))

    return go(state)


def make_state(position, euler, velocity, euler_rates):
    return PlantState(*(jnp.asarray(x, dtype=jnp.float64) for x in (position, euler, velocity, euler_rates)))


# 1. Kinematics convention ------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_body_rates_match_rotation_matrix_derivative(seed):
    """R maps world to body, so dR/dt = -[omega]x R: [omega]x = -(dR/dt) R^T = R (dR/dt)^T."""
    for euler, rates in zip(*random_attitudes(4, seed)):
        R, R_dot = jax.jvp(rotation_matrix, (jnp.asarray(euler),), (jnp.asarray(rates),))
        R, R_dot = np.asarray(R), np.asarray(R_dot)
        omega = np.asarray(body_rates(jnp.asarray(euler), jnp.asarray(rates)))
        np.testing.assert_allclose(skew(omega), -R_dot @ R.T, atol=1e-12)
        np.testing.assert_allclose(skew(omega), R @ R_dot.T, atol=1e-12)
        # The opposite sign (omega in the world frame, or R body-to-world) must not pass.
        assert np.max(np.abs(skew(omega) - R_dot @ R.T)) > 1e-2
        # body_rates is W eta' and W^{-1} is its closed-form inverse.
        W = np.asarray(euler_rate_matrix(jnp.asarray(euler)))
        np.testing.assert_allclose(W @ rates, omega, atol=1e-13)
        np.testing.assert_allclose(np.asarray(inverse_euler_rate_matrix(jnp.asarray(euler))) @ W, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("seed", [3, 4])
def test_euler_accelerations_solve_euler_equations(seed):
    """d/dt (W eta') along (eta', eta'') equals I^{-1}(M - omega x I omega) (W' from jax.jvp)."""
    rng = np.random.default_rng(seed)
    inertia = np.array([0.011, 0.015, 0.021])
    for euler, rates in zip(*random_attitudes(4, seed)):
        torque = rng.normal(0.0, 0.05, 3)
        eta_dd = euler_accelerations(jnp.asarray(euler), jnp.asarray(rates), jnp.asarray(torque), jnp.asarray(inertia))
        omega, omega_dot = jax.jvp(body_rates, (jnp.asarray(euler), jnp.asarray(rates)), (jnp.asarray(rates), eta_dd))
        omega = np.asarray(omega)
        expected = (torque - np.cross(omega, inertia * omega)) / inertia
        np.testing.assert_allclose(np.asarray(omega_dot), expected, rtol=1e-11, atol=1e-10)


# 2. Torque-free motion conserves angular momentum and energy -------------------------------------


def test_torque_free_conserves_momentum_and_energy():
    body = TUMBLER._replace(gravity=jnp.asarray(0.0))
    inertia = np.array([0.011, 0.015, 0.021])
    euler0 = np.array([0.25, -0.2, 0.4])
    omega0 = np.array([1.2, -0.9, 3.0])  # generic tumble: all three components, asymmetric I
    rates0 = np.asarray(inverse_euler_rate_matrix(jnp.asarray(euler0))) @ omega0
    state0 = make_state([0.0, 0.0, 0.0], euler0, [0.1, 0.0, 0.0], rates0)

    def invariants(euler, rates):
        omega = np.asarray(body_rates(jnp.asarray(euler), jnp.asarray(rates)))
        R = np.asarray(rotation_matrix(jnp.asarray(euler)))
        return R.T @ (inertia * omega), 0.5 * omega @ (inertia * omega)

    final, history = run_rk4(state0, jnp.zeros(4), body, lambda t: jnp.zeros(4), 2.5e-4, 16000)  # 4 s
    assert np.min(np.cos(np.asarray(history.euler[:, 1]))) > 0.5  # clear of gimbal lock throughout
    assert np.ptp(np.asarray(history.euler_rates[:, 0])) > 1.0  # it does tumble (phi' varies)
    L0, E0 = invariants(euler0, rates0)
    L1, E1 = invariants(np.asarray(final.euler), np.asarray(final.euler_rates))
    np.testing.assert_allclose(L1, L0, rtol=0.0, atol=1e-10 * np.linalg.norm(L0))
    np.testing.assert_allclose(E1, E0, rtol=1e-10)
    # The body-frame momentum itself is not constant (a real tumble), so the check is not vacuous.
    omega1 = np.asarray(body_rates(final.euler, final.euler_rates))
    assert np.linalg.norm(inertia * omega1 - inertia * omega0) > 1e-3 * np.linalg.norm(L0)
    # With zero thrust and gravity the translation is uniform.
    np.testing.assert_allclose(np.asarray(final.position), [0.4, 0.0, 0.0], atol=1e-12)


# 3. Torque-driven flight against SciPy on rotation-matrix kinematics -----------------------------


def np_rotation(euler):
    """World-to-body R = R_x(phi) R_y(theta) R_z(psi) of passive elemental rotations (independent of plants/paper.py)."""
    phi, theta, psi = euler
    rx = np.array([[1, 0, 0], [0, np.cos(phi), np.sin(phi)], [0, -np.sin(phi), np.cos(phi)]])
    ry = np.array([[np.cos(theta), 0, -np.sin(theta)], [0, 1, 0], [np.sin(theta), 0, np.cos(theta)]])
    rz = np.array([[np.cos(psi), np.sin(psi), 0], [-np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    return rx @ ry @ rz


def np_euler(R):
    return np.array([np.arctan2(R[1, 2], R[2, 2]), -np.arcsin(R[0, 2]), np.arctan2(R[0, 1], R[0, 0])])


def np_rhs(t, y, tau, d_fn, mass, inertia, arm, gravity):
    """y = (position, velocity, R row-major, omega body). Euler's equations and dR/dt = -[omega]x R."""
    v, R, w = y[3:6], y[6:15].reshape(3, 3), y[15:18]
    d = d_fn(t)
    torque = np.array([arm * (tau[1] - d[1]), arm * (tau[2] - d[2]), tau[3] - d[3]])
    accel = (tau[0] - d[0]) / mass * R[2] - np.array([0.0, 0.0, gravity])
    w_dot = (torque - np.cross(w, inertia * w)) / inertia
    R_dot = -skew(w) @ R
    return np.concatenate([v, accel, R_dot.ravel(), w_dot])


def test_torque_driven_matches_scipy_rotation_matrix_model():
    inertia = np.array([0.011, 0.015, 0.021])
    mass, arm, gravity = 1.2, 0.2, 9.81
    body = RigidBody(*map(jnp.asarray, (mass, *inertia, arm, gravity)))
    euler0 = np.array([0.2, -0.15, 0.3])
    omega0 = np.array([0.8, -0.5, 1.5])
    pos0, vel0 = np.array([0.1, -0.2, 1.0]), np.array([0.5, -0.3, 0.2])
    tau = np.array([12.5, 0.02, -0.015, 4e-3])
    d_np = lambda t: np.array([0.3 * np.sin(2 * t), 5e-3 * np.cos(t), -4e-3 * np.sin(1.5 * t), 1e-3 * np.sin(3 * t)])
    d_jax = lambda t: jnp.stack([0.3 * jnp.sin(2 * t), 5e-3 * jnp.cos(t), -4e-3 * jnp.sin(1.5 * t), 1e-3 * jnp.sin(3 * t)])

    y0 = np.concatenate([pos0, vel0, np_rotation(euler0).ravel(), omega0])
    T = 2.0
    sol = solve_ivp(np_rhs, (0.0, T), y0, method="DOP853", rtol=1e-12, atol=1e-12,
                    args=(tau, d_np, mass, inertia, arm, gravity))
    y1 = sol.y[:, -1]
    R1 = y1[6:15].reshape(3, 3)
    np.testing.assert_allclose(R1 @ R1.T, np.eye(3), atol=1e-9)

    rates0 = np.linalg.solve(np.asarray(euler_rate_matrix(jnp.asarray(euler0))), omega0)
    final, history = run_rk4(make_state(pos0, euler0, vel0, rates0), jnp.asarray(tau), body, d_jax, 1e-3, 2000)
    assert np.min(np.cos(np.asarray(history.euler[:, 1]))) > 0.5
    euler1 = np.asarray(final.euler)
    assert np.max(np.abs(euler1 - euler0)) > 0.5  # a large attitude change, not a near-hover check
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi
    # RK4 at 1 ms: global error ~1e-12 here (rates of ~2 rad/s).
    np.testing.assert_allclose(wrap(euler1 - np_euler(R1)), 0.0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(body_rates(final.euler, final.euler_rates)), y1[15:18], atol=1e-10)
    np.testing.assert_allclose(np.asarray(final.position), y1[0:3], atol=1e-10)
    np.testing.assert_allclose(np.asarray(final.velocity), y1[3:6], atol=1e-10)


# 4. Agreement with the paper's (A1b) at small angles, rates and torques --------------------------


@pytest.mark.parametrize("body", [PAPER_BODY, TUMBLER], ids=["paper", "tumbler"])
def test_small_angle_agreement_with_paper_plant(body):
    """Angles, rates and attitude torques all O(eps): accelerations are O(eps), the difference O(eps^2)."""
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=3), rng.normal(size=3)
    c = rng.normal(size=3) * np.array([float(body.ixx), float(body.iyy), float(body.izz)]) / np.array([0.2, 0.2, 1.0])
    e = 0.3 * rng.normal(size=3) * np.array([float(body.ixx), float(body.iyy), float(body.izz)]) / np.array([0.2, 0.2, 1.0])
    hover = float(body.mass * body.gravity)

    def both(eps):
        state = make_state([0.3, -0.1, 2.0], eps * a, [0.2, 0.1, -0.3], eps * b)
        tau = jnp.asarray([hover + 0.5, *(eps * c)])
        d = jnp.asarray([0.2, *(eps * e)])
        return rigid_body_rhs(state, tau, body, d), plant_rhs(state, tau, body, d)

    inertia = np.array([float(body.ixx), float(body.iyy), float(body.izz)])
    arm = float(body.arm)
    diffs, sizes, residuals = [], [], []
    for eps in (1e-2, 1e-3, 1e-4):
        full, paper = both(eps)
        for name in ("position", "euler", "velocity"):  # translational part and kinematics identical
            np.testing.assert_array_equal(np.asarray(getattr(full, name)), np.asarray(getattr(paper, name)))
        diff = np.asarray(full.euler_rates) - np.asarray(paper.euler_rates)
        diffs.append(np.linalg.norm(diff))
        sizes.append(np.linalg.norm(np.asarray(paper.euler_rates)))
        # Hand expansion of the O(eps^2) difference: W^{-1} ~ I + [[0,0,th],[0,0,-ph],[0,ph,0]] acting on
        # omega' ~ M/I, minus W' eta' ~ (-th' ps', ph' ps', -ph' th'); the Coriolis terms agree to O(eps^3).
        (ph, th, _), (ph_d, th_d, ps_d) = eps * a, eps * b
        w_dot = np.array([arm, arm, 1.0]) * eps * (c - e) / inertia
        predicted = np.array([th * w_dot[2] + th_d * ps_d, -ph * w_dot[2] - ph_d * ps_d, ph * w_dot[1] + ph_d * th_d])
        residuals.append(np.linalg.norm(diff - predicted))
    sizes, diffs = np.array(sizes), np.array(diffs)
    np.testing.assert_allclose(sizes[:-1] / sizes[1:], 10.0, rtol=0.05)  # first-order terms ~ eps
    np.testing.assert_allclose(diffs[:-1] / diffs[1:], 100.0, rtol=0.05)  # difference ~ eps^2
    assert diffs[1] < 1e-2 * sizes[1]  # at eps = 1e-3 rad, rad/s the difference is negligible
    assert residuals[1] < 1e-2 * diffs[1]  # the second-order difference is exactly the expected one


# 5. rigid_body_acceleration is the q'' part of rigid_body_rhs --------------------------------------


@pytest.mark.parametrize("seed", [5, 6])
def test_acceleration_matches_rhs(seed):
    rng = np.random.default_rng(seed)
    for euler, rates in zip(*random_attitudes(3, seed)):
        state = make_state(rng.normal(size=3), euler, rng.normal(size=3), rates)
        tau = jnp.asarray([15.0, *rng.normal(0.0, 0.02, 3)])
        d = jnp.asarray(rng.normal(0.0, 0.01, 4))
        rhs = rigid_body_rhs(state, tau, TUMBLER, d)
        q_dd = np.asarray(rigid_body_acceleration(state, tau, TUMBLER, d))
        np.testing.assert_allclose(q_dd[0], float(rhs.velocity[2]), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(q_dd[1:], np.asarray(rhs.euler_rates), rtol=1e-14, atol=1e-14)


# 6. jit, vmap, grad -------------------------------------------------------------------------------


def test_jit_vmap_grad():
    euler, rates = random_attitudes(5, 8)
    rng = np.random.default_rng(8)
    states = make_state(rng.normal(size=(5, 3)), euler, rng.normal(size=(5, 3)), rates)
    tau = jnp.asarray([14.0, 0.01, -0.02, 1e-3])
    d = jnp.asarray([0.1, 1e-3, 0.0, -2e-4])
    one = lambda i: jax.tree.map(lambda x: x[i], states)

    batched = jax.jit(jax.vmap(rigid_body_rhs, in_axes=(0, None, None, None)))(states, tau, TUMBLER, d)
    batched_q = jax.jit(jax.vmap(rigid_body_acceleration, in_axes=(0, None, None, None)))(states, tau, TUMBLER, d)
    for i in range(5):
        eager = rigid_body_rhs(one(i), tau, TUMBLER, d)
        for x, y in zip(jax.tree.leaves(jax.tree.map(lambda x: x[i], batched)), jax.tree.leaves(eager)):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(np.asarray(batched_q[i]), np.asarray(rigid_body_acceleration(one(i), tau, TUMBLER, d)),
                                   rtol=1e-13, atol=1e-13)

    weights = jnp.asarray([0.3, -1.0, 0.7])

    def scalar(euler, tau):
        s = one(0)
        s = PlantState(s.position, euler, s.velocity, s.euler_rates)
        out = rigid_body_rhs(s, tau, TUMBLER, d)
        return weights @ out.euler_rates + out.velocity[2]

    x0, t0 = one(0).euler, tau
    g_euler, g_tau = jax.jit(jax.grad(scalar, argnums=(0, 1)))(x0, t0)
    assert np.all(np.isfinite(np.asarray(g_euler))) and np.all(np.isfinite(np.asarray(g_tau)))
    h = 1e-6
    fd_euler = [(scalar(x0.at[k].add(h), t0) - scalar(x0.at[k].add(-h), t0)) / (2 * h) for k in range(3)]
    fd_tau = [(scalar(x0, t0.at[k].add(h)) - scalar(x0, t0.at[k].add(-h))) / (2 * h) for k in range(4)]
    np.testing.assert_allclose(np.asarray(g_euler), np.asarray(fd_euler), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(np.asarray(g_tau), np.asarray(fd_tau), rtol=1e-6, atol=1e-6)
