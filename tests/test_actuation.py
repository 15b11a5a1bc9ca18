"""Actuator models of :mod:`quadswitch_jax.realism.actuation`: mixer, saturations, motor lag."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadswitch_jax.realism import actuation as act
from quadswitch_jax.realism.actuation import ActuatorParams

MASSES = (1.5, 1.6, 1.7)
GRAVITY = 9.81


@pytest.fixture(scope="module")
def actuator():
    return ActuatorParams()


def _with(actuator, **changes):
    return dataclasses.replace(actuator, **{k: jnp.asarray(v) for k, v in changes.items()})


def _random_feasible_f(rng, n, actuator):
    return rng.uniform(0.0, float(actuator.rotor_thrust_max), size=(n, 4))


# 1. the mixer and its closed-form inverse


def test_mixer_inverts_exactly(actuator):
    rng = np.random.default_rng(0)
    for f in _random_feasible_f(rng, 200, actuator):
        tau = np.asarray(act.mix(jnp.asarray(f), actuator))
        np.testing.assert_allclose(np.asarray(act.unmix(jnp.asarray(tau), actuator)), f, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(act.mix(act.unmix(jnp.asarray(tau), actuator), actuator)), tau,
                                   rtol=1e-12, atol=1e-12)
    # mix is the mixer matrix applied to f
    f = _random_feasible_f(rng, 1, actuator)[0]
    a = np.asarray(act.mixer_matrix(actuator.yaw_coefficient))
    np.testing.assert_allclose(np.asarray(act.mix(jnp.asarray(f), actuator)), a @ f, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("c", [0.016, 0.005, 0.1])
def test_unmix_is_the_inverse_of_the_mixer_matrix(actuator, c):
    a_jax = act.mixer_matrix(c)
    assert a_jax.shape == (4, 4)
    a = np.asarray(a_jax)
    # independent construction of A from the documented convention
    expected = np.array([[1, 1, 1, 1], [0, 1, 0, -1], [-1, 0, 1, 0], [c, -c, c, -c]], dtype=float)
    np.testing.assert_array_equal(a, expected)
    ac = _with(actuator, yaw_coefficient=c)
    # columns of unmix applied to the unit vectors = A^{-1}
    inv_closed = np.stack([np.asarray(act.unmix(jnp.asarray(e), ac)) for e in np.eye(4)], axis=1)
    np.testing.assert_allclose(inv_closed, np.linalg.inv(a), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a @ inv_closed, np.eye(4), rtol=0, atol=1e-12)


# 2. hand-derived values


@pytest.mark.parametrize("mass", MASSES)
def test_hover_gives_pure_thrust(actuator, mass):
    w = mass * GRAVITY
    tau = np.asarray(act.mix(jnp.full(4, w / 4.0), actuator))
    np.testing.assert_allclose(tau, [w, 0.0, 0.0, 0.0], rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(np.asarray(act.unmix(jnp.asarray([w, 0.0, 0.0, 0.0]), actuator)), np.full(4, w / 4.0),
                               rtol=1e-15)


def test_hand_derived_single_axis_commands(actuator):
    c = float(actuator.yaw_coefficient)
    t = 16.0
    # pure roll: rotors 2 and 4 split by +-r/2 about T/4, rotors 1 and 3 untouched
    r = 2.0
    f = np.asarray(act.unmix(jnp.asarray([t, r, 0.0, 0.0]), actuator))
    np.testing.assert_allclose(f, [4.0, 5.0, 4.0, 3.0], rtol=1e-15)
    assert f[1] - f[3] == pytest.approx(r, rel=1e-15)
    # pure pitch: tau_theta = f3 - f1
    p = -1.0
    f = np.asarray(act.unmix(jnp.asarray([t, 0.0, p, 0.0]), actuator))
    np.testing.assert_allclose(f, [4.5, 4.0, 3.5, 4.0], rtol=1e-15)
    # pure yaw: rotors 1, 3 up and 2, 4 down by tau_psi / (4 c)
    y = 0.064
    f = np.asarray(act.unmix(jnp.asarray([t, 0.0, 0.0, y]), actuator))
    d = y / (4 * c)
    np.testing.assert_allclose(f, [4.0 + d, 4.0 - d, 4.0 + d, 4.0 - d], rtol=1e-14)
    # forward: a single rotor
    np.testing.assert_allclose(np.asarray(act.mix(jnp.asarray([0.0, 3.0, 0.0, 0.0]), actuator)), [3.0, 3.0, 0.0, -3 * c],
                               rtol=1e-15)
    np.testing.assert_allclose(np.asarray(act.mix(jnp.asarray([2.0, 0.0, 0.0, 0.0]), actuator)), [2.0, 0.0, -2.0, 2 * c],
                               rtol=1e-15)


# 3. per-rotor saturation


def _absurd_commands(rng, n):
    scale = np.array([100.0, 50.0, 50.0, 5.0])
    tau = rng.normal(size=(n, 4)) * scale * rng.choice([1e-3, 1.0, 1e3], size=(n, 1))
    return tau


def test_rotor_command_stays_in_bounds(actuator):
    rng = np.random.default_rng(1)
    tau = _absurd_commands(rng, 5000)
    f = np.asarray(jax.vmap(act.rotor_command, in_axes=(0, None))(jnp.asarray(tau), actuator))
    fmax = float(actuator.rotor_thrust_max)
    assert np.all(np.isfinite(f))
    assert f.min() >= 0.0 and f.max() <= fmax
    # the samples do saturate, both ways (so the bound check is not vacuous)
    assert np.any(f == 0.0) and np.any(f == fmax)


def test_rotor_command_is_unmix_when_feasible(actuator):
    rng = np.random.default_rng(2)
    f = _random_feasible_f(rng, 500, actuator)
    tau = np.asarray(jax.vmap(act.mix, in_axes=(0, None))(jnp.asarray(f), actuator))
    got = np.asarray(jax.vmap(act.rotor_command, in_axes=(0, None))(jnp.asarray(tau), actuator))
    unmixed = np.asarray(jax.vmap(act.unmix, in_axes=(0, None))(jnp.asarray(tau), actuator))
    np.testing.assert_array_equal(got, unmixed)
    np.testing.assert_allclose(got, f, rtol=1e-12, atol=1e-12)


def test_rotor_saturation_changes_the_wrench_direction(actuator):
    # near-full thrust with a roll command: rotor 2 would need 11.5 N > rotor_thrust_max, so the
    # thrust and the roll torque shrink by different factors and a spurious yaw torque appears
    c = float(actuator.yaw_coefficient)
    tau = jnp.asarray([38.0, 4.0, 0.0, 0.0])
    f = act.rotor_command(tau, actuator)
    np.testing.assert_allclose(np.asarray(f), [9.5, 10.0, 9.5, 7.5], rtol=1e-15)
    delivered = np.asarray(act.mix(f, actuator))
    np.testing.assert_allclose(delivered, [36.5, 2.5, 0.0, 1.5 * c], rtol=1e-14, atol=1e-15)
    # whereas the "limits" box leaves this command untouched
    np.testing.assert_array_equal(np.asarray(act.clip_wrench(tau, actuator)), np.asarray(tau))


def test_saturated_flags_exactly_the_commands_the_clipping_changes(actuator):
    rng = np.random.default_rng(7)
    tau = jnp.asarray(_absurd_commands(rng, 5000))
    for actuation, clip in (("rotors", lambda u: act.rotor_command(u, actuator) != act.unmix(u, actuator)),
                            ("limits", lambda u: act.clip_wrench(u, actuator) != u)):
        flag = np.asarray(jax.vmap(lambda u: act.saturated(u, actuator, actuation))(tau))
        changed = np.asarray(jax.vmap(lambda u: jnp.any(clip(u)))(tau))
        np.testing.assert_array_equal(flag, changed)
        assert 0 < flag.sum() < len(flag)  # both kinds of command among the samples
    assert not np.any(np.asarray(jax.vmap(lambda u: act.saturated(u, actuator, "ideal"))(tau)))
    # by hand: hover of the heaviest phase is inside both; 4 rotors at 10 N give at most T = 40 N, so
    # T = 41 N saturates the rotors; the roll case above (rotor 2 asked for 11.5 N) saturates the rotors
    # but not the box of "limits"
    hover = jnp.asarray([MASSES[-1] * GRAVITY, 0.0, 0.0, 0.0])
    assert not act.saturated(hover, actuator, "rotors") and not act.saturated(hover, actuator, "limits")
    assert act.saturated(jnp.asarray([41.0, 0.0, 0.0, 0.0]), actuator, "rotors")
    roll = jnp.asarray([38.0, 4.0, 0.0, 0.0])
    assert act.saturated(roll, actuator, "rotors") and not act.saturated(roll, actuator, "limits")


# 4. wrench limits


def test_clip_wrench_bounds_and_identity_inside(actuator):
    rng = np.random.default_rng(3)
    lo = np.array([float(actuator.thrust_min), *(-np.asarray(actuator.torque_max))])
    hi = np.array([float(actuator.thrust_max), *np.asarray(actuator.torque_max)])
    clip = jax.vmap(act.clip_wrench, in_axes=(0, None))
    tau = _absurd_commands(rng, 5000)
    out = np.asarray(clip(jnp.asarray(tau), actuator))
    assert np.all(out >= lo) and np.all(out <= hi)
    np.testing.assert_array_equal(out, np.clip(tau, lo, hi))
    assert np.any(out == lo) and np.any(out == hi)
    inside = rng.uniform(lo, hi, size=(1000, 4))
    np.testing.assert_array_equal(np.asarray(clip(jnp.asarray(inside), actuator)), inside)
    # each channel is clipped independently (no rescaling of the others)
    np.testing.assert_array_equal(np.asarray(act.clip_wrench(jnp.asarray([100.0, 1.0, -2.0, 0.1]), actuator)),
                                  [hi[0], 1.0, -2.0, 0.1])


# 5. motor lag


def test_motor_response_endpoints_and_ode(actuator):
    rng = np.random.default_rng(4)
    f_now = rng.uniform(0, 10, 4)
    f_cmd = rng.uniform(0, 10, 4)
    tm = float(actuator.motor_time_constant)
    resp = lambda s: np.asarray(act.motor_response(jnp.asarray(f_now), jnp.asarray(f_cmd), actuator, s))  # noqa: E731
    np.testing.assert_array_equal(resp(0.0), f_now)
    np.testing.assert_allclose(resp(100.0 * tm), f_cmd, rtol=1e-15, atol=1e-15)
    s_eval = np.array([1e-3, 5e-3, tm, 0.05, 0.1])
    sol = solve_ivp(lambda t, f: (f_cmd - f) / tm, (0.0, s_eval[-1]), f_now, t_eval=s_eval, rtol=1e-11, atol=1e-13,
                    method="DOP853")
    for k, s in enumerate(s_eval):
        np.testing.assert_allclose(resp(float(s)), sol.y[:, k], rtol=1e-9, atol=1e-10)


def test_motor_response_without_lag_is_exact_with_finite_gradient(actuator):
    ac = _with(actuator, motor_time_constant=0.0)
    f_now = jnp.asarray([1.0, 9.0, 3.0, 7.0])
    f_cmd = jnp.asarray([4.25, 0.0, 10.0, 2.5])
    for s in (0.0, 1e-4, 1e-3):
        out = act.motor_response(f_now, f_cmd, ac, s)
        np.testing.assert_array_equal(np.asarray(out), np.asarray(f_cmd))
        d_cmd = jax.jacobian(act.motor_response, argnums=1)(f_now, f_cmd, ac, s)
        d_now = jax.jacobian(act.motor_response, argnums=0)(f_now, f_cmd, ac, s)
        np.testing.assert_array_equal(np.asarray(d_cmd), np.eye(4))
        np.testing.assert_array_equal(np.asarray(d_now), np.zeros((4, 4)))
        g_par = jax.grad(lambda a: act.motor_response(f_now, f_cmd, a, s).sum())(ac)
        g_s = jax.grad(lambda t: act.motor_response(f_now, f_cmd, ac, t).sum())(s)
        for leaf in (*jax.tree.leaves(g_par), g_s):
            assert np.all(np.isfinite(np.asarray(leaf)))
    # the lagged gradient is finite too and matches d/d f_now = exp(-s/tm)
    s = 0.01
    d_now = jax.jacobian(act.motor_response, argnums=0)(f_now, f_cmd, actuator, s)
    np.testing.assert_allclose(np.asarray(d_now), np.exp(-s / 0.02) * np.eye(4), rtol=1e-14, atol=1e-300)


def test_motor_response_is_a_convex_combination(actuator):
    rng = np.random.default_rng(5)
    n = 4000
    f_now = rng.uniform(0, 10, (n, 4))
    f_cmd = rng.uniform(0, 10, (n, 4))
    s = rng.choice([0.0, 1e-6, 1e-3, 0.02, 1.0, 1e6], size=n) * rng.uniform(0.5, 1.5, n)
    tm = rng.choice([0.0, 1e-9, 1e-3, 0.02, 1.0], size=n)
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *jnp.shape(x))), actuator)
    batch = dataclasses.replace(batch, motor_time_constant=jnp.asarray(tm))
    out = np.asarray(jax.vmap(act.motor_response)(jnp.asarray(f_now), jnp.asarray(f_cmd), batch, jnp.asarray(s)))
    assert np.all(out >= np.minimum(f_now, f_cmd)) and np.all(out <= np.maximum(f_now, f_cmd))
    assert np.all(out >= 0.0) and np.all(out <= float(actuator.rotor_thrust_max))


# 6. jit and vmap


def test_jit_and_vmap_agree_with_single_sample(actuator):
    rng = np.random.default_rng(6)
    n = 64
    tau = jnp.asarray(_absurd_commands(rng, n))
    f = jnp.asarray(_random_feasible_f(rng, n, actuator))
    f2 = jnp.asarray(_random_feasible_f(rng, n, actuator))
    s = jnp.asarray(rng.uniform(0, 0.05, n))
    cases = {
        "mix": (act.mix, (f,)),
        "unmix": (act.unmix, (tau,)),
        "clip_wrench": (act.clip_wrench, (tau,)),
        "rotor_command": (act.rotor_command, (tau,)),
    }
    for name, (fn, (x,)) in cases.items():
        single = np.stack([np.asarray(fn(x[i], actuator)) for i in range(n)])
        batched = np.asarray(jax.jit(jax.vmap(fn, in_axes=(0, None)))(x, actuator))
        jitted = np.stack([np.asarray(jax.jit(fn)(x[i], actuator)) for i in range(3)])
        np.testing.assert_allclose(batched, single, rtol=1e-14, atol=1e-14, err_msg=name)
        np.testing.assert_allclose(jitted, single[:3], rtol=1e-14, atol=1e-14, err_msg=name)
    single = np.stack([np.asarray(act.motor_response(f[i], f2[i], actuator, s[i])) for i in range(n)])
    batched = np.asarray(jax.jit(jax.vmap(act.motor_response, in_axes=(0, 0, None, 0)))(f, f2, actuator, s))
    np.testing.assert_allclose(batched, single, rtol=1e-14, atol=1e-14)
    # vmap over the actuator parameters (a batch of variants)
    cs = jnp.asarray([0.01, 0.016, 0.03])
    batch = jax.vmap(lambda c: _with(actuator, yaw_coefficient=c))(cs)
    got = np.asarray(jax.vmap(act.unmix, in_axes=(None, 0))(tau[0], batch))
    for k, c in enumerate(np.asarray(cs)):
        np.testing.assert_allclose(got[k], np.linalg.solve(act.mixer_matrix(float(c)), np.asarray(tau[0])),
                                   rtol=1e-12, atol=1e-12)
    mats = np.asarray(jax.vmap(act.mixer_matrix)(cs))
    assert mats.shape == (3, 4, 4)
    np.testing.assert_array_equal(mats[1], np.asarray(act.mixer_matrix(0.016)))
