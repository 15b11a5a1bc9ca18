"""Baseline controllers under the common (init, step) interface: hover, hand-derived static errors,
exact model inversion, and the single-mode adaptive law equal to the switched one on a plant that
never switches."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax.controllers import CONTROLLERS, inverse_dynamics
from quadswitch_jax.sim.rollout import derive
from quadswitch_jax.core.switching import make_schedule
from quadswitch_jax.plants.base import phase_body
from quadswitch_jax.plants.paper import actuated_acceleration


def constant_phase(phase: int, z: float = 2.0):
    """Paper vehicle held in one payload phase (1-based), hovering at z with zero attitude and no disturbance."""
    s = qs.paper_scenario()
    sched = make_schedule([], [phase])
    zero4 = jnp.zeros(4)
    return dataclasses.replace(
        s,
        plant_schedule=sched,
        controller_schedule=sched,
        disturbance=dataclasses.replace(s.disturbance, sine_amplitude=zero4, pulse_height=zero4),
        reference=qs.ReferenceParams(offset=jnp.asarray([z, 0.0, 0.0, 0.0]), amplitude=zero4, frequency=zero4),
        initial=qs.PlantState(jnp.asarray([0.0, 0.0, z]), jnp.zeros(3), jnp.zeros(3), jnp.zeros(3)),
    )


def final_error(scn, controller, t_final=20.0):
    cfg = qs.paper_config(t_final=t_final, save_every=500, controller=controller, metrics_start=t_final / 2)
    res = qs.simulate(scn, cfg)
    assert not bool(res.final.diverged)
    return np.asarray(res.trajectory.error[-1]), res


def test_inverse_dynamics_is_exact_on_the_nominal_body(paper):
    rng = np.random.default_rng(0)
    body = phase_body(paper.vehicle, 0)
    for _ in range(5):
        euler = jnp.asarray(rng.uniform(-0.3, 0.3, 3))
        rates = jnp.asarray(rng.uniform(-1.0, 1.0, 3))
        state = qs.PlantState(jnp.zeros(3), euler, jnp.zeros(3), rates)
        v = jnp.asarray(rng.normal(size=4))
        q = jnp.concatenate([jnp.zeros(1), euler])
        q_dot = jnp.concatenate([jnp.zeros(1), rates])
        tau = inverse_dynamics(v, q, q_dot, paper)
        np.testing.assert_allclose(actuated_acceleration(state, tau, body, jnp.zeros(4)), v, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("controller", ["pd", "pid", "switched_adaptive", "single_mode_adaptive"])
def test_every_controller_holds_hover_with_the_nominal_mass(controller):
    e, res = final_error(constant_phase(1), controller)
    m, g = 1.5, 9.81
    if controller in ("pd", "pid"):
        expected_z = 0.0  # the nominal model is exact: no static error
    else:
        expected_z = -m * g / (2.0 * 120.0)  # (5a) has no gravity term: e_z* = -m g / (D_z K1_z)
    assert abs(e[0] - expected_z) < 2e-3, (controller, e)
    assert np.max(np.abs(e[1:])) < 1e-6
    assert np.max(np.abs(np.asarray(res.final.plant.velocity))) < 1e-3


def test_pd_static_error_with_a_heavier_payload_is_hand_derived():
    # inverse dynamics with m_1 on a body of mass m: 0 = (m_1/m)(g - Kp e) - g  =>  e = g (1 - m/m_1) / Kp
    e, _ = final_error(constant_phase(3), "pd")
    expected = 9.81 * (1.0 - 1.7 / 1.5) / 120.0
    np.testing.assert_allclose(e[0], expected, rtol=2e-3)


def test_pid_removes_the_static_error_of_a_heavier_payload():
    e_pd, _ = final_error(constant_phase(3), "pd")
    e_pid, _ = final_error(constant_phase(3), "pid", t_final=40.0)
    assert abs(e_pd[0]) > 0.01
    assert abs(e_pid[0]) < 1e-3 * abs(e_pd[0]) * 10


def test_single_mode_equals_switched_on_a_plant_that_never_switches():
    s = qs.paper_scenario()
    sched = make_schedule([], [1])
    scn = dataclasses.replace(s, plant_schedule=sched, controller_schedule=sched)
    cfg = qs.paper_config(t_final=10.0, save_every=50)
    a = qs.simulate(scn, cfg)
    b = qs.simulate(scn, dataclasses.replace(cfg, controller="single_mode_adaptive"))
    for x, y in zip(np.asarray(a.trajectory.state.plant.position), np.asarray(b.trajectory.state.plant.position)):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.trajectory.error, b.trajectory.error)
    np.testing.assert_array_equal(a.final.adaptive.theta_hat, b.final.adaptive.theta_hat)
    np.testing.assert_array_equal(a.metrics.max_abs_error, b.metrics.max_abs_error)


def test_single_mode_ignores_the_switching_signal(paper):
    cfg = qs.paper_config(t_final=15.0, save_every=100, controller="single_mode_adaptive")
    res = qs.simulate(paper, cfg)
    assert np.all(np.asarray(res.trajectory.controller_mode) == 0)
    assert np.max(np.asarray(res.trajectory.plant_mode)) == 2  # the plant did switch
    # only subsystem 1's theta_hat and zeta ever moved
    np.testing.assert_array_equal(res.final.adaptive.theta_hat[1:], paper.adaptive_init.theta_hat[1:])
    np.testing.assert_array_equal(res.final.adaptive.zeta[1:], paper.adaptive_init.zeta[1:])
    assert res.final.adaptive.zeta[0] != paper.adaptive_init.zeta[0]
    assert not np.allclose(res.final.adaptive.theta_hat[0], paper.adaptive_init.theta_hat[0])


def test_controllers_share_one_interface(paper):
    derived = derive(paper, 1e-3)
    m = qs.Measurement(*(jnp.zeros(4) for _ in range(6)))
    for name, c in CONTROLLERS.items():
        assert c.name == name
        state = c.init(paper)
        out, new = c.step(state, m, paper, derived, 0, 1e-3)
        assert out.tau.shape == (4,) and np.all(np.isfinite(out.tau))
        assert type(new) is type(state)


def test_pd_yaw_offset_under_a_constant_torque_is_hand_derived():
    # tau_psi = Izz_1 (-Kp e) must balance d on the left of (A1b) at rest: e_psi = -d / (Izz_1 Kp),
    # whatever the plant's own inertia (phase 3 here)
    d = 2e-4
    scn = constant_phase(3)
    scn = dataclasses.replace(scn, disturbance=dataclasses.replace(
        scn.disturbance, pulse_height=jnp.asarray([0.0, 0.0, 0.0, d]), pulse_start=jnp.asarray(0.0),
        pulse_width=jnp.asarray(1e9)))
    e, _ = final_error(scn, "pd")
    np.testing.assert_allclose(e[3], -d / (3.38e-5 * 120.0), rtol=2e-3)


def test_baselines_keep_their_nominal_model_when_the_vehicle_changes():
    # a variant whose phase-1 mass is 1.8 kg: the PD still assumes m_1 = 1.5 (its design), so e = g (1 - 1.8/1.5) / Kp
    scn = constant_phase(1)
    scn = dataclasses.replace(scn, vehicle=dataclasses.replace(scn.vehicle, mass=jnp.asarray([1.8, 1.6, 1.7])))
    e, _ = final_error(scn, "pd")
    np.testing.assert_allclose(e[0], 9.81 * (1.0 - 1.8 / 1.5) / 120.0, rtol=2e-3)


def test_pid_beyond_its_integral_authority_keeps_the_clamped_remainder():
    # u* = g (m/m_1 - 1) = 9.81 (2.4/1.5 - 1) = 5.886 m/s^2 > Ki L = 50 * 0.1 = 5: e_z = -(u* - Ki L) / Kp
    from quadswitch_jax.sweep import settle_reference

    scn = constant_phase(3)
    scn = dataclasses.replace(scn, vehicle=dataclasses.replace(scn.vehicle, mass=jnp.asarray([1.5, 1.6, 2.4])))
    e, _ = final_error(scn, "pid", t_final=40.0)
    expected = -(9.81 * (2.4 / 1.5 - 1.0) - 50.0 * 0.1) / 120.0
    np.testing.assert_allclose(e[0], expected, rtol=5e-3)
    np.testing.assert_allclose(settle_reference(scn, 2, 0, "pid")[0], expected, rtol=1e-12)
    inside = dataclasses.replace(scn, vehicle=dataclasses.replace(scn.vehicle, mass=jnp.asarray([1.5, 1.6, 1.9])))
    assert float(settle_reference(inside, 2, 0, "pid")[0]) == 0.0


def test_pd_thrust_stays_finite_and_positive_at_extreme_tilt(paper):
    from quadswitch_jax.controllers import TILT_FLOOR

    v = jnp.asarray([0.0, 0.0, 0.0, 0.0])
    for phi in (1.5, np.pi / 2, 2.0):
        tau = inverse_dynamics(v, jnp.asarray([0.0, phi, 0.0, 0.0]), jnp.zeros(4), paper)
        np.testing.assert_allclose(tau[0], 1.5 * 9.81 / TILT_FLOOR, rtol=1e-12)
