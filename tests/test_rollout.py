import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadswitch_jax as qs
from tests.conftest import tree_allclose


def test_paper_scenario_bounded_small_errors(paper_run):
    result, config = paper_run
    m = result.metrics
    assert not bool(m.diverged)
    leaves = jax.tree.leaves(result)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating))
    max_err = np.asarray(m.max_abs_error)
    # Measured (float64, dt = 1 ms, after 5 s, through all four switches and the yaw pulse):
    # |e_z| <= 6.61 cm (the PD gravity offset of subsystem 1 plus the z_d lag), |e_phi|, |e_theta| <= 0.0136 deg,
    # |e_psi| <= 0.573 deg (the 2e-4 N m pulse). Bounds with ~20 % margin:
    assert max_err[0] < 0.08
    assert np.degrees(max_err[1:3]).max() < 0.02
    assert np.degrees(max_err[3]) < 0.7
    # every switch: the error in the 5 s after each switch stays within the same bounds
    t, e = np.asarray(result.trajectory.t), np.asarray(result.trajectory.error)
    for ts in qs.scenarios.PAPER_SWITCH_TIMES:
        w = (t >= ts) & (t < ts + 5)
        assert np.abs(e[w, 0]).max() < 0.08 and np.degrees(np.abs(e[w, 1:])).max() < 0.7


@pytest.mark.parametrize("t_check, phase", [(7.9, 0), (29.9, 2), (44.9, 1), (59.9, 0)])
def test_steady_z_offset_is_pd_gravity_offset(paper_run, t_check, phase):
    """docs/model.md: once settled, e_z ~ -m g / (D_z K1_sigma) = -6.1, -5.2, -4.2 cm."""
    result, _ = paper_run
    t = np.asarray(result.trajectory.t)
    k = int(np.argmin(np.abs(t - t_check)))
    m, k1 = [1.5, 1.6, 1.7][phase], [120.0, 150.0, 200.0][phase]
    expected = -m * 9.81 / (2.0 * k1)
    # 1 mm: the remaining terms (sinusoidal d_z / (D K1) ~ 0.2 mm, z_d'' lag, rho ~ 0.01) are smaller
    np.testing.assert_allclose(float(result.trajectory.error[k, 0]), expected, atol=1e-3)


def test_float32_close_to_float64(paper, paper_run):
    result64, config = paper_run
    result32 = qs.simulate(qs.as_dtype(paper, jnp.float32), config)
    assert result32.trajectory.error.dtype == jnp.float32
    e32, e64 = np.asarray(result32.trajectory.error), np.asarray(result64.trajectory.error)
    # Measured max deviation over 60 s: 3.5e-6 m on z, 1e-7 rad on attitude. Tolerance ~10x that:
    np.testing.assert_allclose(e32[:, 0], e64[:, 0], atol=3e-5)
    np.testing.assert_allclose(e32[:, 1:], e64[:, 1:], atol=1e-6)
    th32, th64 = np.asarray(result32.trajectory.state.adaptive.theta_hat), np.asarray(result64.trajectory.state.adaptive.theta_hat)
    np.testing.assert_allclose(th32, th64, atol=2e-5)
    # x, y integrate the uncontrolled drift (~60 m): agree to 1e-3 relative
    p32, p64 = np.asarray(result32.final.plant.position), np.asarray(result64.final.plant.position)
    np.testing.assert_allclose(p32[:2], p64[:2], rtol=1e-3)


def test_time_is_integer_count_times_dt():
    scn = qs.as_dtype(qs.paper_scenario(), jnp.float32)
    config = qs.paper_config(t_final=60.0, save_every=6000)
    result = qs.simulate(scn, config)
    assert int(result.final.step) == 60000
    # t is k * dt in float32: exact to float32 rounding of the product, not an accumulated sum
    np.testing.assert_allclose(np.asarray(result.trajectory.t)[-1], 60.0, rtol=1e-7)


def test_vmap_identical_variants_equals_single():
    scn = qs.as_dtype(qs.paper_scenario(), jnp.float32)
    config = qs.paper_config(t_final=10.0, save_every=100)
    single = qs.simulate(scn, config)
    batch = jax.tree.map(lambda x: jnp.stack([x] * 4), scn)
    batched = jax.jit(jax.vmap(qs.rollout, in_axes=(0, None)), static_argnums=1)(batch, config)
    for i in range(4):
        # float32: batched XLA kernels may round differently; rtol 1e-5 (the float32 tolerance of docs/model.md)
        tree_allclose(jax.tree.map(lambda x: x[i], batched.final), single.final, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(batched.metrics.max_abs_error[i], single.metrics.max_abs_error, rtol=1e-5)


def test_rollout_batch_over_some_leaves_equals_loop():
    base = qs.paper_scenario()
    config = qs.paper_config(t_final=3.0, save_every=50)
    masses = jnp.array([[1.5, 1.6, 1.7], [1.3, 1.8, 1.6], [1.6, 1.5, 2.0]])
    batch = dataclasses.replace(base, vehicle=dataclasses.replace(base.vehicle, mass=masses))
    batched = jax.jit(qs.rollout_batch, static_argnames="config")(batch, config, base)
    for i in range(3):
        one = qs.simulate(dataclasses.replace(base, vehicle=dataclasses.replace(base.vehicle, mass=masses[i])), config)
        tree_allclose(jax.tree.map(lambda x: x[i], batched.final), one.final, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("save_every", [1, 7, 250])
def test_decimation_does_not_change_the_run(save_every):
    scn = qs.paper_scenario()
    whole = qs.simulate(scn, qs.paper_config(t_final=2.0, save_every=2000))
    chunked = qs.simulate(scn, qs.paper_config(t_final=2.0, save_every=save_every))
    tree_allclose(chunked.final, whole.final, rtol=1e-12, atol=1e-14)
    tree_allclose(chunked.metrics, whole.metrics, rtol=1e-12, atol=1e-14)
    n_saves = 2000 // save_every + 1 + (2000 % save_every > 0)
    assert chunked.trajectory.t.shape == (n_saves,)
    np.testing.assert_allclose(np.asarray(chunked.trajectory.t)[-1], 2.0)


def test_checkpoint_option_same_result_and_gradient():
    scn = qs.paper_scenario()
    cfg = qs.paper_config(t_final=0.5, save_every=50)

    def loss(k1, config):
        s = dataclasses.replace(scn, gains=dataclasses.replace(scn.gains, k1=k1))
        return jnp.sum(qs.rollout(s, config).metrics.sum_sq_control)

    g1 = jax.grad(loss)(scn.gains.k1, cfg)
    g2 = jax.grad(loss)(scn.gains.k1, dataclasses.replace(cfg, checkpoint=True))
    np.testing.assert_allclose(g1, g2, rtol=1e-10)
    assert np.all(np.isfinite(g1)) and np.any(g1 != 0)


def test_no_recompilation_when_only_values_change():
    scn = qs.paper_scenario()
    config = qs.paper_config(t_final=0.2, save_every=20)
    qs.simulate(scn, config)
    before = qs.rollout_jit._cache_size()
    for scale in (1.1, 0.9):
        other = dataclasses.replace(scn, vehicle=dataclasses.replace(scn.vehicle, mass=scn.vehicle.mass * scale),
                                    gains=dataclasses.replace(scn.gains, boundary_layer=scn.gains.boundary_layer * scale))
        qs.simulate(other, config)
    assert qs.rollout_jit._cache_size() == before


def test_diverging_variant_is_flagged_frozen_and_isolated():
    # varpi = 0.01 at dt = 2 ms diverges in the first second (step study); varpi = 0.1 does not.
    good, bad = qs.paper_scenario(0.1), qs.paper_scenario(0.01)
    config = qs.paper_config(t_final=3.0, dt=2e-3, save_every=50)
    batch = jax.tree.map(lambda a, b: jnp.stack([a, b, a]), good, bad)
    out = jax.jit(jax.vmap(qs.rollout, in_axes=(0, None)), static_argnums=1)(batch, config)
    assert np.asarray(out.metrics.diverged).tolist() == [False, True, False]
    assert int(out.metrics.diverged_step[1]) > 0
    for leaf in jax.tree.leaves(out.final):
        assert np.all(np.isfinite(np.asarray(leaf)))  # frozen at its last good state, no NaN
    alone = qs.simulate(good, config)
    tree_allclose(jax.tree.map(lambda x: x[0], out.metrics), alone.metrics, rtol=1e-12)


def test_controller_schedule_separate_from_plant():
    scn = qs.paper_scenario()
    delayed = qs.make_schedule(np.array(qs.scenarios.PAPER_SWITCH_TIMES) + 0.3, qs.scenarios.PAPER_SUBSYSTEMS)
    never = qs.make_schedule([], [1])
    config = qs.paper_config(t_final=15.0, save_every=10)
    nominal = qs.simulate(scn, config)
    late = qs.simulate(dataclasses.replace(scn, controller_schedule=delayed), config)
    fixed = qs.simulate(dataclasses.replace(scn, controller_schedule=never), config)
    t = np.asarray(late.trajectory.t)
    w = (t >= 8.0) & (t < 8.3)
    assert np.all(np.asarray(late.trajectory.plant_mode)[w] == 1) and np.all(np.asarray(late.trajectory.controller_mode)[w] == 0)
    assert np.all(np.asarray(fixed.trajectory.controller_mode) == 0)
    # a controller that never switches keeps the other subsystems' theta/zeta at their initial values
    np.testing.assert_array_equal(fixed.final.adaptive.theta_hat[1:], scn.adaptive_init.theta_hat[1:])
    # the delay changes the run (slightly: K1 120 vs 150 for 0.3 s) but not its stability
    assert np.abs(np.asarray(late.trajectory.error) - np.asarray(nominal.trajectory.error)).max() > 1e-5
    assert not bool(late.metrics.diverged) and not bool(fixed.metrics.diverged)
