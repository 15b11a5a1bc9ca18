"""Gain tuning (``quadswitch_jax.tune``, ``quadswitch tune``): gradients, safety, constraints, a real decrease.

Float64 throughout (conftest). To keep compilation down, the short-horizon gradient tests (and the
float64 side of the float32 one) share one config and one batch shape (two variants, boundary layer
batched); everything on the short mission shares the tuner's programs: the mission config
``MISSION_CONFIG``, the default leaves, pools of 8 and 4 variants (every leaf batched), batches of 4,
and the sweep's one block executable. One ``quadswitch tune`` run (the module fixture ``tuned``) is
shared by the tests that read its outputs.
"""

import dataclasses
import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax import tune
from quadswitch_jax.sim import scenario_files
from quadswitch_jax import sweep as sw
from quadswitch_jax.cli import main as cli_main
from quadswitch_jax.sim.scenarios import realistic_sensors

# 0.6 s at 2 ms: 300 steps, switches 1 -> 2 -> 3 inside the horizon (every subsystem's gains matter).
GRAD_CONFIG = tune.tune_config(t_final=0.6, dt=2e-3)
GRAD_LEAVES = ("k1", "k2", "q", "d", "alpha")  # k1, k2, q pass through the Lyapunov solve
SPEC = tune.LossSpec()


def switching_base(**initial):
    sched = qs.make_schedule([0.2, 0.4], [1, 2, 3], pad_to=4)
    base = qs.paper_scenario()
    base = dataclasses.replace(base, plant_schedule=sched, controller_schedule=sched)
    if initial:
        base = dataclasses.replace(base, initial=dataclasses.replace(base.initial, **initial))
    return base


def scaled_vehicles(vehicle, scales):
    """A batch of vehicles: every mass and inertia of variant b times ``scales[b]`` (no PRNG, so float32
    and float64 runs see the same bodies)."""
    scale = jnp.asarray(scales, jnp.asarray(vehicle.mass).dtype)
    return dataclasses.replace(vehicle, mass=vehicle.mass * scale[:, None], inertia=vehicle.inertia * scale[:, None, None])


def pair(base, boundary_layers):
    """Two payload variants (-15 %, +12 %) of ``base`` with a per-variant boundary layer (batched leaf)."""
    dtype = jnp.asarray(base.vehicle.mass).dtype
    gains = dataclasses.replace(base.gains, boundary_layer=jnp.asarray(boundary_layers, dtype))
    return dataclasses.replace(base, vehicle=scaled_vehicles(base.vehicle, [0.85, 1.12]), gains=gains)


def grad_of(base, variants, params):
    (loss, aux), g = tune.value_and_grad_jit(params, variants, base, GRAD_CONFIG, SPEC)
    return float(loss), aux, g


def all_finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree))


def test_pools_are_exactly_the_sweeps_variants():
    """``tune --spec`` draws its pools with the sweep's sampler: the training pool of seed s is the first
    n variants ``quadswitch sweep --seed s`` runs (compared through the sweep's own output columns). On the
    short mission with a pool of 8: the tuner's training pool shape and the sweep executable of the other tests."""
    base = short_mission()
    spec = sw.validate_spec(sw.spec_from_dict(sw.DEFAULT_SPEC), base, MISSION_CONFIG)
    pool = tune.sample_pool(spec, base, 7, 8)
    swept = sw.run_sweep(spec, 8, 7, MISSION_CONFIG, base, progress=False)
    for k in range(3):
        np.testing.assert_array_equal(np.asarray(pool.vehicle.mass[:, k]), swept.columns[f"mass_{k + 1}_kg"])
    assert np.ptp(np.asarray(pool.vehicle.mass[:, 0])) > 0.01  # really drawn, not the nominal body


def test_parametrisation_round_trip_and_constraints_by_construction():
    gains = qs.paper_scenario().gains
    params = tune.to_unconstrained(gains, tune.TUNABLE)
    back = tune.to_gains(params, gains)
    for name in tune.TUNABLE:
        np.testing.assert_allclose(np.asarray(getattr(back, name)), np.asarray(getattr(gains, name)), rtol=1e-12)
    key = jax.random.PRNGKey(1)
    for i in range(5):  # wild free parameters still give valid gains: K1, K2, Q, D > 0 and (9e)
        keys = jax.random.split(jax.random.fold_in(key, i), len(params))
        wild = {n: u + 3.0 * jax.random.normal(k, u.shape) for (n, u), k in zip(params.items(), keys)}
        g = tune.to_gains(wild, gains)
        half = 0.5 * np.asarray(qs.lyapunov_bounds(g.k1, g.k2, g.q).varrho_sigma)[:, None]
        assert np.all(np.asarray(g.alpha) > half)
        for name in ("k1", "k2", "q", "d"):
            assert np.all(np.asarray(getattr(g, name)) > 0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
            qs.validate_scenario(dataclasses.replace(qs.paper_scenario(), gains=g))
    # alpha not tuned but K1 tuned: alpha follows varrho/2 so (9e) keeps holding
    g = tune.to_gains({"k1": params["k1"] - 3.0}, gains)
    half = 0.5 * np.asarray(qs.lyapunov_bounds(g.k1, g.k2, g.q).varrho_sigma)[:, None]
    assert np.all(np.asarray(g.alpha) > half)
    with pytest.raises(ValueError, match="leaves"):
        tune.to_unconstrained(gains, ("k1", "eps"))


def generic_gains(gains, seed=0):
    """Gains off the ties of the paper's (K, Q proportional to I): varrho = min(q) / max eig(P) is a
    min/max over equal entries there, hence only directionally differentiable (FD would see a kink)."""
    rng = np.random.default_rng(seed)
    scale = lambda x: jnp.asarray(np.asarray(x) * rng.uniform(0.9, 1.1, np.shape(x)))  # noqa: E731
    return dataclasses.replace(gains, k1=scale(gains.k1), k2=scale(gains.k2), q=scale(gains.q), d=scale(gains.d))


def test_gradient_matches_central_finite_differences():
    base = switching_base()
    base = dataclasses.replace(base, gains=generic_gains(base.gains))
    variants = pair(base, [0.1, 0.1])
    params = tune.to_unconstrained(base.gains, GRAD_LEAVES)
    loss, aux, grad = grad_of(base, variants, params)
    assert int(aux.n_diverged) == 0
    h = 1e-5  # in the free (log / softplus^-1) parameters: relative 1e-5 steps; float64 round-off ~1e-11
    rng = np.random.default_rng(0)
    errors = {}
    for name in GRAD_LEAVES:
        direction = jnp.asarray(rng.standard_normal(params[name].shape))
        plus = dict(params, **{name: params[name] + h * direction})
        minus = dict(params, **{name: params[name] - h * direction})
        # the loss values from the gradient's own compiled program (its primal; no second program to compile)
        fd = (grad_of(base, variants, plus)[0] - grad_of(base, variants, minus)[0]) / (2 * h)
        ad = float(jnp.sum(grad[name] * direction))
        errors[name] = abs(ad - fd) / max(abs(fd), 1e-12)
        assert abs(fd) > 1e-8, name  # a real signal, not 0 = 0
    # the tolerance: relative error < 1e-4 on a short float64 horizon
    assert max(errors.values()) < 1e-4, errors
    # subsystems 2 and 3 (active after the switches) get gradient, not only subsystem 1
    assert np.all(np.abs(np.asarray(grad["k1"]))[1:].sum(axis=-1) > 0)


def test_gradient_finite_from_exact_start_across_switches():
    # zero initial error: q(0) = q_d(0), q'(0) = q_d'(0) (z_d = 2 + sin(0.1 t)), so xi = r = 0 at t = 0
    base = switching_base(position=jnp.asarray([0.0, 0.0, 2.0]), euler=jnp.zeros(3),
                          velocity=jnp.asarray([0.0, 0.0, 0.1]), euler_rates=jnp.zeros(3))
    variants = pair(base, [0.1, 0.1])
    params = tune.to_unconstrained(base.gains, GRAD_LEAVES)
    loss, aux, grad = grad_of(base, variants, params)
    assert np.isfinite(loss) and int(aux.n_diverged) == 0
    assert all_finite(grad)
    assert float(optax_norm(grad)) > 0  # gravity pulls the error off zero: a real gradient


def optax_norm(tree):
    return jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree.leaves(tree)))


def test_gradient_finite_with_a_diverging_variant_in_the_batch():
    # varpi = 0.01 at dt = 2 ms diverges within the first steps; varpi = 0.1 does not.
    base = switching_base()
    variants = pair(base, [0.1, 0.01])
    params = tune.to_unconstrained(base.gains, GRAD_LEAVES)
    loss, aux, grad = grad_of(base, variants, params)
    assert int(aux.n_diverged) == 1
    costs = np.asarray(aux.costs)
    assert np.all(np.isfinite(costs)) and costs[1] > SPEC.weights.divergence_cost > costs[0]
    assert np.isfinite(loss) and all_finite(grad)
    # the growth hinge saw the error grow before the freeze: the bad variant pushes the gradient too
    assert float(aux.max_xi[1]) > SPEC.weights.growth_threshold


def test_adt_penalty_is_zero_when_feasible_and_pushes_the_threshold_down():
    gains = qs.paper_scenario().gains
    params = tune.to_unconstrained(gains, ("k1", "k2", "q"))
    start = float(qs.adt_threshold(gains).threshold)  # 6.7597 s
    assert float(tune.adt_penalty(gains, 0.9 * 18.5, 10.0)) == 0.0
    # jitted with the gains an argument: one compile for the descent and the derivative check below
    # (op by op it dispatched every primitive of ten steps)
    penalty = jax.jit(lambda p, g0: tune.adt_penalty(tune.to_gains(p, g0), 6.0, 1.0))  # limit below vartheta*
    grad = jax.jit(jax.grad(penalty))
    assert float(penalty(params, gains)) > 0
    for _ in range(10):  # normalised gradient steps of 0.02 in the free parameters
        g = grad(params, gains)
        params = jax.tree.map(lambda u, d: u - 0.02 * d / optax_norm(g), params, g)
    assert float(qs.adt_threshold(tune.to_gains(params, gains)).threshold) < start - 0.1
    # the penalty's gradient (the ADT term of the mission objective, zero wherever the limit holds, as on the
    # short mission) against central differences, off the paper's ties (K, Q proportional to I) where
    # vartheta* is a min/max over equal eigenvalues; at h = 1e-5 the relative error measured <= 2.5e-9
    # (truncation ~h^2: 2.7e-7 at h = 1e-4), bound 1e-6
    generic = generic_gains(gains)
    p0 = tune.to_unconstrained(generic, ("k1", "k2", "q"))
    g0 = grad(p0, generic)
    rng, h = np.random.default_rng(3), 1e-5
    for name in p0:
        v = jnp.asarray(rng.standard_normal(p0[name].shape))
        fd = (float(penalty(dict(p0, **{name: p0[name] + h * v}), generic))
              - float(penalty(dict(p0, **{name: p0[name] - h * v}), generic))) / (2 * h)
        assert abs(fd) > 1e-6 and float(jnp.sum(g0[name] * v)) == pytest.approx(fd, rel=1e-6), name
    assert qs.schedule_average_dwell_time(qs.paper_scenario().plant_schedule) == pytest.approx(18.5)


def test_cvar_aggregate():
    costs = jnp.asarray([1.0, 5.0, 2.0, 4.0, 3.0])
    assert float(tune.aggregate(costs, "mean")) == pytest.approx(3.0)
    assert float(tune.aggregate(costs, "cvar", 0.4)) == pytest.approx(4.5)


# ---------------------------------------------------------------------------------------------- the mission tuner
# A short mission for the tests: 3 s at 2 ms, metrics after 0.5 s, a yaw pulse on [1, 2) s and two
# switches 1 -> 2 -> 3 (every subsystem's gains matter; with N0 = 2 two switches never constrain the ADT:
# the schedule's ADT is infinite, so the tuner's MissionLoss on it is the default one, adt_limit = inf).
# As a --scenario file, and the library's base is that file's overrides applied the same way, so the CLI's
# and the library's runs share compiled programs.
MISSION = {"plant_schedule": {"switch_times": [1.2, 2.2], "subsystems": [1, 2, 3]},
           "disturbance": {"pulse_start": 1.0, "pulse_width": 1.0},
           "config": {"t_final": 3.0, "dt": 2e-3, "metrics_start": 0.5}}
MISSION_CONFIG = qs.paper_config(t_final=3.0, dt=2e-3, metrics_start=0.5)


def short_mission():
    """The short mission's scenario, as ``quadswitch ... --scenario`` loads the file of ``MISSION``."""
    return scenario_files.apply_overrides(qs.paper_scenario(), qs.paper_config(), MISSION)[0]


def mission_spec():
    """The tuner's default spec (masses and inertias +-20 %), resolved on the short mission."""
    return sw.validate_spec(sw.spec_from_dict(sw.DEFAULT_SPEC), short_mission(), MISSION_CONFIG)


def test_mission_objective_terms_are_the_sweeps_metrics():
    """The objective's metrics (its observer, the tuner's remat config) equal the sweep's columns of the
    same variants and window; at the base gains each term costs its weight. The tuner's default objective
    (``MissionLoss()``, default leaves) on a pool of 4: the tuner's validation program."""
    base = short_mission()
    spec = mission_spec()
    pool = tune.sample_pool(spec, base, 3, 4)
    metrics, diverged = tune.variant_metrics(pool, base, tune.mission_config(MISSION_CONFIG))
    swept = sw.run_sweep(spec, 4, 3, MISSION_CONFIG, base, progress=False)
    assert not diverged.any()
    for i, name in enumerate(tune.OBJECTIVE_METRICS):
        np.testing.assert_allclose(metrics[:, i], swept.columns[name], rtol=1e-12, err_msg=name)
    # each term is relative to the same variant under the base gains: the base gains cost sum(w) exactly. The
    # growth hinge (w_g max(||xi|| - 5, 0)^2) adds nothing here: ||xi|| stays far below 5 on these variants
    # (errors of centimetres and degrees), so a rise of the costs above sum(w) would be a wrong normalisation
    weights = tune.MissionWeights()
    params = tune.to_unconstrained(base.gains)
    loss, aux = tune.mission_loss_jit(params, pool, jnp.asarray(metrics), base, tune.mission_config(MISSION_CONFIG),
                                      tune.MissionLoss())
    np.testing.assert_allclose(np.asarray(aux.costs), sum(weights.metrics), rtol=1e-12)
    # the guard hinge starts at (1 - margin) x base: at the base gains each guarded ratio exceeds it by the margin
    hinge = weights.guard_weight * len(weights.guarded) * weights.guard_margin ** 2
    assert float(loss) == pytest.approx(sum(weights.metrics) + hinge, rel=1e-12)  # no ADT penalty (limit inf)


def mission_gradient_case():
    """The finite-difference test's inputs (its programs shared with the two-device test): the short mission
    with generic gains, 4 pool variants (masses and inertias drawn, every leaf batched), the tuner's config
    without its cut at the window's start (checked on its own below), the tuner's objective (its ADT term:
    test_adt_penalty_... checks that gradient) and the default leaves k1, k2, d, alpha."""
    base = short_mission()
    base = dataclasses.replace(base, gains=generic_gains(base.gains, seed=2))
    variants = tune.sample_pool(mission_spec(), base, 5, 4)
    config = dataclasses.replace(tune.mission_config(MISSION_CONFIG), gradient_start=0.0)
    return base, variants, config, tune.MissionLoss(), tune.to_unconstrained(base.gains)


def test_mission_objective_gradient_matches_central_finite_differences():
    """The gradient the tuner descends (its objective, config, default leaves and batch of 4 pool variants)
    against central differences in float64, over the whole short mission: metrics from 0.5 s, the yaw pulse
    on [1, 2) s, the switches at 1.2 and 2.2 s. Three random directions per leaf: one over every subsystem,
    one over subsystem 2's row only (active on [1.2, 2.2) s) and one over subsystem 3's (from 2.2 s), whose
    gradients exist only through the switches."""
    base, variants, config, spec, params = mission_gradient_case()
    ref = jnp.asarray(tune.variant_metrics(variants, base, config)[0])
    assert set(params) == set(tune.default_leaves("switched_adaptive"))
    (loss, aux), grad = tune.mission_value_and_grad_jit(params, variants, ref, base, config, spec)
    assert not np.asarray(aux.diverged).any() and np.isfinite(float(loss))
    # h = 3e-4 in the free (log / softplus^-1) parameters, measured: the truncation error (~h^2) is at most
    # 2.8e-6 of the derivative (K2), the round-off of the 1500-step loss (~1e-14 absolute, / h) 2.6e-6 of the
    # smallest one (alpha of subsystem 3, -4.1e-7; at h = 1e-5 that round-off reaches 8e-4 of it)
    h, rng, errors = 3e-4, np.random.default_rng(1), {}
    for name in params:
        f = lambda u: float(tune.mission_loss_jit(dict(params, **{name: u}), variants, ref, base, config, spec)[0])  # noqa: E731
        shape = params[name].shape  # (subsystem, axis)
        for k, rows in enumerate((slice(None), slice(1, 2), slice(2, 3))):
            direction = np.zeros(shape)
            direction[rows] = rng.standard_normal(shape)[rows]
            direction = jnp.asarray(direction)
            fd = (f(params[name] + h * direction) - f(params[name] - h * direction)) / (2 * h)
            ad = float(jnp.sum(grad[name] * direction))
            assert abs(fd) > 1e-8, (name, k)  # a real signal, not 0 = 0
            errors[name, k] = abs(ad - fd) / abs(fd)
    assert max(errors.values()) < 1e-4, errors  # the tolerance, relative error < 1e-4


def test_the_tuners_gradient_is_cut_at_the_objectives_window():
    """SimConfig.gradient_start, which the tuner's mission_config sets to the objective window's start (0.5 s
    here: the transient window ends before the headroom hinge's 2 s): the run's values are the uncut run's bit
    for bit; reverse mode passes nothing to what acts only before the cut (the initial height: exactly 0,
    where the uncut gradient is not) and the whole gradient to what acts only after it (the yaw pulse's height,
    on [1, 2) s), against central differences. Float64."""
    base = short_mission()
    cut = tune.mission_config(MISSION_CONFIG)
    assert cut.gradient_start == 0.5
    whole = dataclasses.replace(cut, gradient_start=0.0)

    def loss(z0, pulse, config):
        s = dataclasses.replace(
            base, initial=dataclasses.replace(base.initial, position=base.initial.position.at[2].set(z0)),
            disturbance=dataclasses.replace(base.disturbance, pulse_height=base.disturbance.pulse_height.at[3].set(pulse)))
        return jnp.sum(qs.rollout(s, config).metrics.sum_sq_error)

    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)), static_argnums=2)
    z0, pulse = base.initial.position[2], base.disturbance.pulse_height[3]
    (v_cut, (dz0_cut, dpulse_cut)), (v_whole, (dz0_whole, dpulse_whole)) = (value_and_grad(z0, pulse, c) for c in (cut, whole))
    assert float(v_cut) == float(v_whole)
    assert float(dz0_cut) == 0.0 and abs(float(dz0_whole)) > 1e-6
    h = 1e-6  # the pulse is 2e-4 high; at h = 1e-5 the truncation error is 1.9e-6 of the derivative, at 1e-6 1.8e-8
    fd = (float(jax.jit(loss, static_argnums=2)(z0, pulse + h, whole)) - float(jax.jit(loss, static_argnums=2)(z0, pulse - h, whole))) / (2 * h)
    assert abs(fd) > 1e-8
    assert float(dpulse_cut) == pytest.approx(float(dpulse_whole), rel=1e-12)
    assert float(dpulse_cut) == pytest.approx(fd, rel=1e-6)

def test_the_early_check_runs_what_the_gradient_does_not_see():
    """TuneSettings.n_early: the early check's config is the run up to the gradient's start (0.5 s on the short
    mission), every step counted, forward only; with no cut there is nothing to check. Its rows are the
    sweep's over the same first 0.5 s (the early pool is the sweep's variants of seed + 3)."""
    cut = tune.mission_config(MISSION_CONFIG)
    early = tune.early_config(cut)
    assert (early.t_final, early.metrics_start, early.gradient_start, early.checkpoint) == (0.5, 0.0, 0.0, False)
    assert tune.early_config(dataclasses.replace(cut, gradient_start=0.0)) is None
    base, spec = short_mission(), mission_spec()
    pool = tune.sample_pool(spec, base, 0 + tune.SEED_OFFSETS["early"], 4)
    metrics, diverged = tune.variant_metrics(pool, base, early)
    swept = sw.run_sweep(spec, 4, 3, dataclasses.replace(MISSION_CONFIG, t_final=0.5, metrics_start=0.0), base, progress=False)
    np.testing.assert_allclose(metrics[:, 0], swept.columns["rms_e_z_m"], rtol=1e-12)
    assert not diverged.any()

def test_headroom_term_gradient_matches_central_finite_differences():
    """The rotor headroom hinge of the objective, isolated and checked against central differences in
    float64, through the tuner's own program (default objective, the mission config, a batch of 4). With
    ideal actuation ``actuator.rotor_thrust_max`` enters the loss only through the hinge, so the same
    variants with 10 N rotors (hover at ~4 N per rotor, inside the band [1, 9] N: the hinge acts only
    briefly, at the switches and the yaw pulse) and with 4 N rotors (hover above 0.9 x 4 N: it acts
    throughout) differ by the headroom terms alone. Their values are the integrals written out from the
    saved commands; the gradient of the difference is the difference of the two gradients."""
    from quadswitch_jax.realism.actuation import mixer_matrix

    base = short_mission()
    base = dataclasses.replace(base, gains=generic_gains(base.gains, seed=3))
    weights = tune.MissionWeights()
    spec, config = tune.MissionLoss(), dataclasses.replace(tune.mission_config(MISSION_CONFIG), gradient_start=0.0)
    pools = {}
    for limit in (10.0, 4.0):
        scn = dataclasses.replace(base, actuator=dataclasses.replace(base.actuator, rotor_thrust_max=jnp.asarray(limit)))
        pools[limit] = tune.sample_pool(mission_spec(), scn, 5, 4)
    ref = jnp.asarray(tune.variant_metrics(pools[10.0], base, config)[0])
    params = tune.to_unconstrained(base.gains)
    out = {k: tune.mission_value_and_grad_jit(params, v, ref, base, config, spec) for k, v in pools.items()}

    def integral(limit):
        """int_{t >= 2 s} sum_j h_j^2 dt per variant, from the commands of a rollout saved at every step."""
        values = []
        for i in range(4):  # the state after step k holds the command tau_k (ideal actuation, zero-order hold)
            one = tune.with_tuned(params, jax.tree.map(lambda x: x[i], pools[limit]), base, "gains")[0]
            traj = qs.rollout_jit(one, dataclasses.replace(MISSION_CONFIG, save_every=1)).trajectory
            t, tau = np.asarray(traj.t)[:-1], np.asarray(traj.state.control)[1:]
            u = np.linalg.solve(np.asarray(mixer_matrix(one.actuator.yaw_coefficient)), tau.T).T / limit  # f / f_max
            h = np.maximum(u - 0.9, 0.0) + np.maximum(0.1 - u, 0.0)
            values.append(np.sum(h[t >= weights.headroom_start] ** 2) * MISSION_CONFIG.dt)
        return np.asarray(values)

    window = MISSION_CONFIG.t_final - weights.headroom_start
    for limit, ((_, aux), _) in out.items():
        np.testing.assert_allclose(np.asarray(aux.headroom), integral(limit), rtol=1e-9, atol=1e-15)
    (loss_wide, aux_wide), grad_wide = out[10.0]
    (loss_tight, aux_tight), grad_tight = out[4.0]
    assert np.all(np.asarray(aux_tight.headroom) > 100 * np.asarray(aux_wide.headroom))
    assert float(loss_tight) - float(loss_wide) == pytest.approx(
        weights.headroom_weight * float(np.mean(np.asarray(aux_tight.headroom) - np.asarray(aux_wide.headroom))) / window,
        rel=1e-9)
    # the gradient of the hinge alone against central differences of the loss difference
    def headroom_part(p):
        return (float(tune.mission_loss_jit(p, pools[4.0], ref, base, config, spec)[0])
                - float(tune.mission_loss_jit(p, pools[10.0], ref, base, config, spec)[0]))

    h_fd, rng, errors = 3e-4, np.random.default_rng(4), {}
    for name in params:
        direction = jnp.asarray(rng.standard_normal(params[name].shape))
        plus, minus = (dict(params, **{name: params[name] + sgn * h_fd * direction}) for sgn in (1, -1))
        fd = (headroom_part(plus) - headroom_part(minus)) / (2 * h_fd)
        ad = float(jnp.sum((grad_tight[name] - grad_wide[name]) * direction))
        assert abs(fd) > 1e-8, name  # the hinge moves with every leaf
        errors[name] = abs(ad - fd) / abs(fd)
    assert max(errors.values()) < 1e-4, errors


def test_noise_headroom_against_sampled_noise_and_finite_differences():
    """The noise headroom term: the std of the hover rotor commands it linearises equals the std over
    sampled noise of the law's own output (20,000 draws through ``controller.step`` at the same trim, the
    realistic preset's stds; the law is linear in the noise there up to the adaptive terms); the hover
    commands are m g / 4 per rotor; its gradient in the gains against central differences (float64)."""
    from quadswitch_jax.controllers import CONTROLLERS
    from quadswitch_jax.controllers.base import Measurement
    from quadswitch_jax.sim.rollout import derive
    from quadswitch_jax.realism.actuation import unmix

    base, config = qs.paper_scenario(), qs.paper_config()
    base = dataclasses.replace(base, gains=generic_gains(base.gains, seed=5))
    std = tune.noise_std(base, config)
    assert std[:12] == tuple(float(x) for x in np.asarray(realistic_sensors(0).state_noise_std))
    hover, spread = tune.hover_rotor_noise(base, config, std)
    weight = np.asarray(base.vehicle.mass) * float(base.vehicle.gravity)
    # m g / 4 per rotor, up to the adaptive robust term's share with the states at (9f) (rho_0 ~ 0: 0.2 %)
    np.testing.assert_allclose(np.asarray(hover), np.repeat(weight[:, None] / 4.0, 4, axis=1), rtol=5e-3)
    # the PID holds each phase's hover with its integral at the trim value (not the nominal mass's thrust)
    hover_pid = tune.hover_rotor_noise(base, qs.paper_config(controller="pid"), std)[0]
    np.testing.assert_allclose(np.asarray(hover_pid), np.repeat(weight[:, None] / 4.0, 4, axis=1), rtol=1e-9)
    ctrl = CONTROLLERS["switched_adaptive"]
    derived, state = derive(base, config.dt), ctrl.init(base)
    rng = np.random.default_rng(0)
    idx = np.r_[2:6, 8:12]
    for sigma in range(3):
        ez = float(ctrl.static_error(base, sigma, sigma))
        n_q = rng.standard_normal((20000, 8)) * np.asarray(std)[idx]
        n_a = rng.standard_normal((20000, 4)) * np.asarray(std)[12:]
        e = np.zeros(4)
        e[0] = ez

        def rotors(nq, na, sigma=sigma, e=jnp.asarray(e)):
            seen = Measurement(e + nq[:4], nq[4:], e + nq[:4], nq[4:], jnp.zeros(4), na)
            return unmix(ctrl.step(state, seen, base, derived, jnp.asarray(sigma, jnp.int32), config.dt)[0].tau, base.actuator)

        f = np.asarray(jax.jit(jax.vmap(rotors))(jnp.asarray(n_q), jnp.asarray(n_a)))
        np.testing.assert_allclose(f.std(axis=0), np.asarray(spread[sigma]), rtol=0.03)  # 20,000 draws: ~1 %
    # the hinge's gradient in the gains, central differences in the free parameters
    hot = dataclasses.replace(base, gains=dataclasses.replace(base.gains, k1=base.gains.k1 * 3.0, d=base.gains.d * 4.0))

    def value(params):  # K1 x 3, D x 4: noise beyond the band, the hinge acts in every phase
        return tune.noise_headroom(dataclasses.replace(hot, gains=tune.to_gains(params, hot.gains)), config, std, 2.0, 0.1)

    params = tune.to_unconstrained(hot.gains)
    assert float(value(params)) > 0
    grad = jax.grad(value)(params)
    rng, h = np.random.default_rng(6), 1e-6
    for name in params:
        direction = jnp.asarray(rng.standard_normal(params[name].shape))
        fd = (float(value(dict(params, **{name: params[name] + h * direction})))
              - float(value(dict(params, **{name: params[name] - h * direction})))) / (2 * h)
        ad = float(jnp.sum(grad[name] * direction))
        assert abs(ad - fd) <= 1e-6 * max(abs(fd), 1e-3), (name, ad, fd)


def test_objective_rms_has_a_finite_gradient_down_to_zero():
    """An RMS that gains drive to 0 (the attitude RMS of a tight loop reaches 1e-10 rad, whose float32 sum
    of squares underflows) gives sqrt a derivative of inf, which stopped a tuning run; the objective's
    floored RMS has the sweep's value above the floor, the floor below it, and a finite gradient."""
    from quadswitch_jax.core.metrics import init_metrics

    config = tune.mission_config(MISSION_CONFIG)
    floors = tune.mission.METRIC_FLOORS
    empty = init_metrics(short_mission(), MISSION_CONFIG)._replace(n_samples=jnp.asarray(100, jnp.int32))

    def rms(sum_sq, floors=floors):
        return tune.mission_metrics(empty._replace(sum_sq_error=sum_sq), config, floors)[:4]

    tiny, big = jnp.zeros(4), jnp.asarray([1e-2, 4e-4, 9e-4, 1.6e-3])
    assert not np.all(np.isfinite(np.asarray(jax.jacobian(lambda x: rms(x, None))(tiny))))  # the failure mode
    np.testing.assert_allclose(np.asarray(rms(tiny)), floors[:4], rtol=0)
    np.testing.assert_allclose(np.asarray(rms(big)), np.sqrt(np.asarray(big) / 100), rtol=1e-12)
    assert np.all(np.asarray(jax.jacobian(rms)(tiny)) == 0.0)
    np.testing.assert_allclose(np.diag(np.asarray(jax.jacobian(rms)(big))), 0.5 / np.sqrt(np.asarray(big) * 100), rtol=1e-12)


def test_verdict_refuses_gains_worse_on_a_guarded_metric():
    """Gains with a quarter of the yaw input scaling D_psi leave the height unchanged but make the yaw
    pulse's error larger: the verdict fails on rms_e_psi_rad and says so (in this short mission the
    largest attitude error is the initial roll/pitch transient, which D_psi does not touch)."""
    base = short_mission()
    spec = sw.spec_from_dict(sw.DEFAULT_SPEC)
    worse = dataclasses.replace(base, gains=dataclasses.replace(base.gains, d=base.gains.d.at[:, 3].multiply(0.25)))
    a, b = (sw.run_sweep(spec, 8, 11, MISSION_CONFIG, scn, progress=False) for scn in (base, worse))
    verdict = tune.verdict_from_summaries(a.summary, b.summary, seed=11)
    failed = {g["metric"] for g in verdict.guards if not g["pass"]}
    assert not verdict.passed and "rms_e_psi_rad" in failed and "rms_e_phi_rad" not in failed
    assert "GUARD FAILED" in verdict.last_line() and "rms_e_psi_rad" in verdict.last_line()
    same = tune.verdict_from_summaries(a.summary, a.summary, seed=11)
    assert same.passed and same.headline["change"] == 0.0  # the base against itself passes
    # the floors, on a synthetic summary where the floor is what decides (5 % of 1e-7 rad is far below it):
    # a rise below 1e-3 deg on a tiny metric is not a regression, above it is; a missing tuned value fails
    floor = tune.GUARD_FLOORS["rms_e_phi_rad"]
    summary = lambda v: {"metrics": {"rms_e_phi_rad": {"q50": v, "q99": v}}, "n_diverged": 0, "failure_rate": 0.0}  # noqa: E731
    check = lambda t: [g["pass"] for g in tune.guard_check(summary(1e-7), t, guards=("rms_e_phi_rad",))]  # noqa: E731
    assert 0.05 * 1e-7 < 0.5 * floor and check(summary(1e-7 + 0.5 * floor)) == [True, True, True]
    assert check(summary(1e-7 + 1.5 * floor)) == [False, False, True]
    missing = {"metrics": {"rms_e_phi_rad": {}}, "n_diverged": 8, "failure_rate": 1.0}
    assert check(missing) == [False, False, False]  # every tuned variant diverged: no quantile, no pass
    # the saturation fraction is in the table where the actuation can saturate, in percent
    from quadswitch_jax.tune.verdict import REPORTED

    assert tune.reported_metrics("ideal") == REPORTED and "saturation_fraction" not in REPORTED
    sat = {"metrics": {"saturation_fraction": {"q50": 0.02, "q99": 0.04}}, "n_variants": 8, "n_diverged": 0, "failure_rate": 0.0}
    rotors = tune.verdict_from_summaries(sat, sat, seed=11, guards=(), metrics=tune.reported_metrics("rotors"))
    assert [r["metric"] for r in rotors.rows] == ["saturation_fraction"]
    assert "| saturation_fraction (%) | 2 | 2 | +0.0 % | 4 | 4 | +0.0 % |" in rotors.to_markdown()


def test_realistic_verdict_fails_gains_that_saturate_the_rotors():
    """Gains like main 0ef2edb's default tune (K1_z about 3x, D_z about 5x the paper's: an ideal-model
    improvement of the height error) on the short mission's variants under realistic sensing and rotors:
    the rotors saturate in far more control steps than with the paper's gains and beyond the limits
    (q50 5 %, q99 10 %), so the realistic verdict fails on ``saturation_fraction`` and says so; the paper's
    gains against themselves pass. The limit rule itself (max(limit, base)) on synthetic summaries."""
    base = short_mission()
    g = base.gains
    hot = dataclasses.replace(base, gains=dataclasses.replace(g, k1=g.k1.at[:, 0].multiply(3.0), d=g.d.at[:, 0].multiply(5.0)))
    spec = sw.spec_from_dict(sw.DEFAULT_SPEC)
    real_base, real_config = tune.realistic_setup(base, MISSION_CONFIG)
    assert real_config == dataclasses.replace(MISSION_CONFIG, sensors="noisy", actuation="rotors")
    real_hot = dataclasses.replace(real_base, gains=hot.gains)
    a, b = (sw.run_sweep(spec, 8, 2, real_config, scn, progress=False) for scn in (real_base, real_hot))
    limits = tune.SATURATION_LIMITS
    verdict = tune.verdict_from_summaries(a.summary, b.summary, seed=2, limits=limits, metrics=tune.reported_metrics("rotors"))
    sat = {g_["quantile"]: g_ for g_ in verdict.guards if g_["metric"] == "saturation_fraction"}
    assert sat["q50"]["tuned"] > max(0.05, sat["q50"]["base"]) and not sat["q50"]["pass"], sat
    assert not verdict.passed and "saturation_fraction" in verdict.last_line() and "GUARD FAILED" in verdict.last_line()
    assert tune.verdict_from_summaries(a.summary, a.summary, seed=2, limits=limits).passed
    # the rule: up to the limit, or up to the base value where that is higher; a missing tuned value fails
    summary = lambda v: {"metrics": {"saturation_fraction": {"q50": v, "q99": v}}, "n_diverged": 0, "failure_rate": 0.0}  # noqa: E731
    rows = lambda b_, t_: [r["pass"] for r in tune.guard_check(summary(b_), summary(t_), guards=(), limits=tune.SATURATION_LIMITS)]  # noqa: E731
    assert rows(0.01, 0.049) == [True, True, True] and rows(0.01, 0.07) == [False, True, True]
    assert rows(0.08, 0.08) == [True, True, True] and rows(0.08, 0.081) == [False, True, True]
    assert rows(0.01, 0.11) == [False, False, True]


@pytest.fixture(scope="module")
def mission_file(tmp_path_factory):
    """The short mission as a ``--scenario`` file (it loads to ``short_mission()``, ``MISSION_CONFIG``)."""
    f = tmp_path_factory.mktemp("mission") / "mission.json"
    f.write_text(json.dumps(MISSION))
    return f


TUNE_ARGS = ["--n-train", "8", "--n-val", "4", "--n-test", "8", "--batch-size", "4", "--eval-every", "2",
             "--lr", "0.1", "--n-early", "64", "--quiet"]  # an early check of 64: vmapped (1024 compiles batch-last)
TUNE_STEPS = 4


@pytest.fixture(scope="module")
def tuned(mission_file, tmp_path_factory):
    """One ``quadswitch tune`` of the short mission (in this process: float64, the programs shared with the
    library tests), run once for every test that reads its outputs: its ``--out`` and its stdout."""
    from tests.test_cli_io import cli_run  # here, not at the top: the float32 subprocess imports this module

    out = tmp_path_factory.mktemp("tune") / "run"
    code, stdout, err = cli_run("tune", "--scenario", str(mission_file), *TUNE_ARGS, "--steps", str(TUNE_STEPS),
                                "--out", str(out))
    assert code == 0, err
    return out, stdout


def test_cli_tune_on_the_mission_writes_the_verdict(tuned):
    out, stdout = tuned
    last = stdout.strip().splitlines()[-1]
    data = json.loads((out / "tuned_gains.json").read_text())
    from tests.test_cli_io import PROVENANCE_KEYS

    assert set(data["provenance"]) >= PROVENANCE_KEYS | {"config", "settings"}
    assert data["provenance"]["command"][:2] == ["quadswitch", "tune"]  # the sub-command once
    summary = data["tune"]
    ev = json.loads((out / "evaluation.json").read_text())
    assert ev == summary["verdict"] and ev["n_variants"] == 8 and ev["seed"] == 2  # held out: seed + 2
    assert last.startswith("held-out sweep (8 variants, seed 2): median rms_e_z_m")
    assert ("GUARD FAILED" not in last and "BELOW" not in last) == ev["passed"]
    assert "realistic sensing + rotors (8 variants, seed 2)" in last and "stability margin" in last
    assert (out / "evaluation.md").read_text().count("| rms_e_z_m (cm) |") == 2  # the tuned options' and the realistic sweeps'
    hist = json.loads((out / "history.json").read_text())["history"]
    assert [r["step"] for r in hist] == [0, 1, 2, 3, 4] and all("validation_loss" in r for r in hist if r["step"] % 2 == 0)
    for name in ("loss_curves.png", "tracking_before_after.png", "evaluation.png", "checkpoint.npz"):
        assert (out / name).stat().st_size > 0
    paper = qs.paper_scenario()
    gains = scenario_files.load_gains(out / "tuned_gains.json", paper.gains)  # the `quadswitch simulate --gains` path
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
        qs.validate_scenario(dataclasses.replace(paper, gains=gains))  # K1, K2, Q, D > 0; (9e); (9f)
    assert np.all(np.linalg.eigvalsh(np.asarray(qs.lyapunov_matrix(gains.k1, gains.k2, gains.q))) > 0)  # P > 0
    threshold = float(qs.adt_threshold(gains).threshold)
    assert summary["adt_satisfied"] and threshold == pytest.approx(summary["adt_threshold_after_s"], rel=1e-6)
    assert summary["step_check"]["stable"] and summary["step_check"]["accurate"]
    # a real improvement, not the base gains handed back: on validation, and on the held-out sweep
    assert summary["validation_loss_after"] < 0.95 * summary["validation_loss_before"] and summary["best_step"] > 0
    assert ev["headline"]["change"] < 0 and not summary["chose_base_gains"]
    # the chosen gains are the best passing validation evaluation
    passing = [r for r in hist if "validation_loss" in r and not r["guards_failed"]]
    assert summary["best_step"] == min(passing, key=lambda r: r["validation_loss"])["step"]
    assert summary["chose_base_gains"] == (summary["best_step"] == 0)


def _quantiles(columns: dict, name: str) -> dict:
    """q50 and q99 of a sweep column over the live variants with a finite value (NumPy's linear
    interpolation), None where there is none: written out here, not taken from the sweep's summary."""
    x = np.asarray(columns[name], np.float64)[~np.asarray(columns["diverged"], bool)]
    x = x[np.isfinite(x)]
    return {q: (float(np.quantile(x, p)) if x.size else None) for q, p in (("q50", 0.5), ("q99", 0.99))}


# Next to the CLI tune fixture's first test: queued in the same pytest-xdist worker, its two tunes reuse the
# fixture's compiled programs (cold, level 0: 27.6 s after the fixture in one process against 82.5 s alone).
def test_pareto_front_points_are_loadable_and_non_dominated(mission_file, tmp_path, capsys):
    assert tune.thrust_weights(3) == pytest.approx((0.0, 0.01, 1.0))
    pts = [{"rms_e_z_m_q50": 1.0, "max_thrust_N_q50": 5.0}, {"rms_e_z_m_q50": 2.0, "max_thrust_N_q50": 1.0},
           {"rms_e_z_m_q50": 2.0, "max_thrust_N_q50": 6.0}]
    assert tune.non_dominated(pts) == [0, 1]  # the third is beaten on both by the first
    out = tmp_path / "front"
    args = ["tune", "--scenario", str(mission_file)] + TUNE_ARGS + ["--steps", "2", "--no-plots", "--pareto", "2",
                                                                   "--no-step-check", "--out", str(out)]
    assert cli_main(args) == 0
    rows = json.loads((out / "pareto.json").read_text())
    assert [r["thrust_weight"] for r in rows] == [0.0, 0.01] and any(r["on_front"] for r in rows)
    for r in rows:  # each point: a gains file simulate can load, judged by its own held-out sweep
        scn, _ = scenario_files.load_scenario(None, r["gains_file"])
        assert np.all(np.asarray(scn.gains.k1) > 0)
        ev = json.loads((Path(r["gains_file"]).parent / "evaluation.json").read_text())
        assert ev["n_variants"] == 8
        real = {m["metric"]: m for m in ev["realistic"]["metrics"]}  # the point on a vehicle, from its own verdict
        assert r["realistic_saturation_fraction_q50"] == real["saturation_fraction"]["tuned_q50"]
        assert r["realistic_rms_e_z_m_q50"] == real["rms_e_z_m"]["tuned_q50"]
    assert cli_main(["tune", "--pareto", "1", "--out", str(tmp_path / "x")]) == 2
    assert "--pareto needs at least 2 points" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_tuned_gains_file_reproduces_the_verdict(tuned, mission_file):
    """``evaluation.json`` against an independent re-sweep: the tuned gains reloaded from ``tuned_gains.json``
    through ``scenario_files.load_scenario(scenario, gains)`` (the path of ``quadswitch simulate/sweep --gains``) and the
    base gains, each swept with ``run_sweep`` over the verdict's variants (its n and seed, the tuner's
    default spec, the mission's config); every quantile, bound and pass/fail of the verdict recomputed from
    the columns with the rule of docs (q50 and q99 may rise by 5 % or the floor of 1e-3 deg; no more
    divergences; limit guards up to max(limit, base)), for the sweep of the tuned options, for the same
    variants under realistic sensing and rotors, and the stability margin against the analysis' edges. The
    tiny tune's ideal guards must hold."""
    out, _ = tuned
    ev = json.loads((out / "evaluation.json").read_text())
    base, config = scenario_files.load_scenario(mission_file)
    tuned_scn, tuned_config = scenario_files.load_scenario(mission_file, out / "tuned_gains.json")
    assert tuned_config == config == MISSION_CONFIG
    for a, b in zip(jax.tree.leaves(base), jax.tree.leaves(short_mission()), strict=True):  # the library tests' mission
        assert jax.typeof(a) == jax.typeof(b) and np.array_equal(a, b)
    for name in tune.default_leaves("switched_adaptive"):  # the gains really moved (and were read)
        assert not np.allclose(np.asarray(getattr(tuned_scn.gains, name)), np.asarray(getattr(base.gains, name))), name
    spec = sw.validate_spec(sw.spec_from_dict(sw.DEFAULT_SPEC), base, config)
    cols = {who: sw.run_sweep(spec, ev["n_variants"], ev["seed"], config, scn, progress=False).columns
            for who, scn in (("base", base), ("tuned", tuned_scn))}
    recheck_verdict(ev, cols, {"max_thrust_settled_N": {"q50": 40.0, "q99": 40.0}}, "ideal")
    assert ev["guards_hold"]
    # the realistic verdict: the same variants with the sensor preset and rotors, built here from the docs'
    # definition (scenarios.realistic_sensors, sensors "noisy", actuation "rotors"), not from realistic_setup
    real_base = dataclasses.replace(base, sensor=realistic_sensors(0))
    real_tuned = dataclasses.replace(tuned_scn, sensor=realistic_sensors(0))
    real_config = dataclasses.replace(config, sensors="noisy", actuation="rotors")
    real = ev["realistic"]
    assert (real["n_variants"], real["seed"], real["options"]) == (ev["n_variants"], ev["seed"],
                                                                   {"sensors": "noisy", "actuation": "rotors"})
    cols = {who: sw.run_sweep(spec, ev["n_variants"], ev["seed"], real_config, scn, progress=False).columns
            for who, scn in (("base", real_base), ("tuned", real_tuned))}
    recheck_verdict(real, cols, {"saturation_fraction": {"q50": 0.05, "q99": 0.10}}, "rotors")
    # the margin: each phase's edge is the analysis' own (quadswitch analyze's bisection, finer), >= 3 dt
    from quadswitch_jax.analysis import stability_edge

    margin = ev["margin"]
    assert margin["factor"] == 3.0 and margin["required_s"] == 3.0 * config.dt
    for who, scn in (("base", base), ("tuned", tuned_scn)):
        for phase, edge in margin[f"{who}_edge_s"].items():
            assert edge == pytest.approx(stability_edge(scn, config, int(phase) - 1).dt_edge, rel=2e-3), (who, phase)
    assert margin["holds"] == all(e >= 3.0 * config.dt for e in margin["tuned_edge_s"].values())
    assert ev["passed"] == (ev["guards_hold"] and real["passed"] and margin["holds"])


def recheck_verdict(ev: dict, cols: dict, limits: dict, actuation: str) -> None:
    """One sweep pair's verdict (``ev``) against the columns of an independent re-sweep: every quantile and
    change of the table, every guard's bound and pass/fail with the rule of the docs (relative guards: q50 and
    q99 may rise by 5 % or the floor of 1e-3 deg; limit guards: up to max(limit, base); no more divergences),
    and the headline, median RMS e_z (the same float expressions as the verdict's: equal to the last bit)."""
    assert [r["metric"] for r in ev["metrics"]] == list(tune.reported_metrics(actuation))
    for row in ev["metrics"]:
        q = {who: _quantiles(cols[who], row["metric"]) for who in cols}
        for who in ("base", "tuned"):
            for k in ("q50", "q99"):
                assert row[f"{who}_{k}"] == q[who][k], (row["metric"], who, k, row[f"{who}_{k}"], q[who][k])
        for k in ("q50", "q99"):
            assert row[f"change_{k}"] == q["tuned"][k] / q["base"][k] - 1.0, (row["metric"], k)
    floor = math.radians(1e-3)  # docs: 1e-3 deg on the angles
    relative = [g for g in ev["guards"] if g.get("rule") != "limit" and g["metric"] != "failure_rate"]
    assert [(g["metric"], g["quantile"]) for g in relative] == [
        (m, k) for m in ("max_e_att_rad", "rms_e_phi_rad", "rms_e_theta_rad", "rms_e_psi_rad") for k in ("q50", "q99")]
    for g in relative:
        b, t = _quantiles(cols["base"], g["metric"])[g["quantile"]], _quantiles(cols["tuned"], g["metric"])[g["quantile"]]
        allowed = b + max(0.05 * abs(b), floor)
        assert (g["base"], g["tuned"], g["allowed"]) == (b, t, allowed), g
        assert g["pass"] == (t <= allowed), g
    limit_rows = [g for g in ev["guards"] if g.get("rule") == "limit"]
    assert [(g["metric"], g["quantile"]) for g in limit_rows] == [(m, k) for m in limits for k in limits[m]]
    for g in limit_rows:
        b, t = _quantiles(cols["base"], g["metric"])[g["quantile"]], _quantiles(cols["tuned"], g["metric"])[g["quantile"]]
        allowed = max(limits[g["metric"]][g["quantile"]], b)
        assert (g["base"], g["tuned"], g["allowed"]) == (b, t, allowed), g
        assert g["pass"] == (t <= allowed), g
    div = {who: int(np.sum(cols[who]["diverged"])) for who in cols}
    rate = ev["guards"][-1]
    assert rate["metric"] == "failure_rate"
    assert rate["base"] == div["base"] / ev["n_variants"] and rate["tuned"] == div["tuned"] / ev["n_variants"]
    assert rate["pass"] == (div["tuned"] <= div["base"])
    assert ev["guards_hold"] == all(g["pass"] for g in ev["guards"])
    z = {who: _quantiles(cols[who], "rms_e_z_m")["q50"] for who in cols}
    assert ev["headline"]["metric"] == "rms_e_z_m" and ev["headline"]["change"] == z["tuned"] / z["base"] - 1.0


def test_tune_a_baseline_alike_and_its_gains_file(mission_file, tmp_path):
    """``--controller pd``: the baseline group tuned and written alone. Pools of 4 (one shape for the
    training and the validation programs of this controller)."""
    out = tmp_path / "pd"
    assert cli_main(["tune", "--controller", "pd", "--scenario", str(mission_file)] + TUNE_ARGS
                    + ["--n-train", "4", "--steps", "2", "--n-test", "0", "--no-plots", "--no-step-check",
                       "--out", str(out)]) == 0
    data = json.loads((out / "tuned_gains.json").read_text())
    assert data["controller"] == "pd" and set(data["baseline"]) >= {"kp", "kd", "ki"} and "gains" not in data
    assert data["tune"]["leaves"] == ["kp", "kd"] and data["tune"]["verdict"] is None
    scn, _ = scenario_files.load_scenario(None, out / "tuned_gains.json")
    assert not np.allclose(np.asarray(scn.baseline.kp), 120.0) and np.all(np.asarray(scn.baseline.kp) > 0)
    scenario_files.check_gains_file_controller(out / "tuned_gains.json", "pd")
    with pytest.raises(ValueError, match="does not read"):  # baseline gains for the adaptive law: refused, not ignored
        scenario_files.check_gains_file_controller(out / "tuned_gains.json", "switched_adaptive")


def test_resume_continues_exactly(tuned, tmp_path):
    """Stopped after 3 of 4 steps and resumed: the same steps, losses and chosen parameters as the
    uninterrupted run, which is the ``tuned`` fixture's (same settings, mission and pools; its held-out
    verdict and step re-check come after the training and do not touch it)."""
    base = short_mission()
    settings = tune.TuneSettings(n_train=8, n_val=4, n_test=0, batch_size=4, steps=TUNE_STEPS, eval_every=2,
                                 learning_rate=0.1, n_early=64)  # the fixture's TUNE_ARGS, without its held-out sweep
    kw = dict(progress=False, step_check=False)
    out, _ = tuned
    direct = json.loads((out / "history.json").read_text())["history"]
    assert json.loads((out / "tuned_gains.json").read_text())["tune"]["steps_done"] == TUNE_STEPS
    part = tune.tune(base, MISSION_CONFIG, settings, out_dir=tmp_path / "b", stop_after=3, **kw)
    assert part.steps_done == 3 and part.verdict is None
    resumed = tune.tune(base, MISSION_CONFIG, settings, out_dir=tmp_path / "b", resume=True, **kw)
    assert resumed.steps_done == 4
    with np.load(out / "checkpoint.npz") as ckpt:  # the uninterrupted run's chosen (best) free parameters
        best = [ckpt[f"best/{i}"] for i in range(len(resumed.params))]
    for mine, theirs in zip(jax.tree.leaves(resumed.params), best, strict=True):
        np.testing.assert_allclose(np.asarray(mine), theirs, rtol=1e-12)
    losses = lambda hist: [r["train_loss"] for r in hist if "train_loss" in r]  # noqa: E731
    assert len(losses(direct)) == TUNE_STEPS and losses(resumed.history) == pytest.approx(losses(direct), rel=1e-12)
    with pytest.raises(ValueError, match="another tuning run"):
        tune.tune(base, MISSION_CONFIG, dataclasses.replace(settings, learning_rate=0.2), out_dir=tmp_path / "b",
                  resume=True, **kw)
    other = dataclasses.replace(base, gains=dataclasses.replace(base.gains, k2=base.gains.k2 * 1.1))
    with pytest.raises(ValueError, match="base_scenario"):  # other starting gains: the losses are relative to them
        tune.tune(other, MISSION_CONFIG, settings, out_dir=tmp_path / "b", resume=True, **kw)
    with pytest.raises(ValueError, match="no checkpoint"):
        tune.tune(base, MISSION_CONFIG, settings, out_dir=tmp_path / "none", resume=True, **kw)
    # a spec with tuple-valued fields (choice values, vector bounds) resumes: its identity reads back equal.
    # Its boundary-layer choice also makes one variant in four diverge under the base gains (varpi = 0.01 at
    # dt = 2 ms, see test_gradient_finite_with_a_diverging_variant_in_the_batch): such a pool still gets a
    # reference (the pool's median) and tunes (formerly in test_validation_guards_and_a_diverged_base_variant)
    spec = sw.spec_from_dict({"params": {"vehicle.mass": {"dist": "choice", "values": [1.4, 1.5]},
                                         "vehicle.inertia": {"dist": "uniform", "low": [0.9, 0.9, 0.9], "high": 1.1,
                                                             "relative": True},
                                         "gains.boundary_layer": {"dist": "choice", "values": [0.1, 0.1, 0.1, 0.01]}}})
    # pools of 4 (one sampling shape), one step and one resumed; seed 3: each pool draws varpi = 0.01 once
    short = dataclasses.replace(settings, n_train=4, steps=2, seed=3)
    for n, seed in ((short.n_train, short.seed), (short.n_val, short.seed + 1)):  # the training and validation pools
        pool = tune.sample_pool(sw.validate_spec(spec, base, MISSION_CONFIG, probe=0), base, seed, n)
        assert tune.variant_metrics(pool, base, tune.mission_config(MISSION_CONFIG))[1].any(), seed
    tune.tune(base, MISSION_CONFIG, short, spec=spec, out_dir=tmp_path / "c", stop_after=1, **kw)
    result = tune.tune(base, MISSION_CONFIG, short, spec=spec, out_dir=tmp_path / "c", resume=True, **kw)
    assert result.steps_done == 2 and np.isfinite(result.val_loss_after) and np.isfinite(result.val_loss_before)
    (tmp_path / "c" / "checkpoint.npz").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="cannot resume from"):
        tune.tune(base, MISSION_CONFIG, short, spec=spec, out_dir=tmp_path / "c", resume=True, **kw)


@pytest.mark.parametrize("change, match", [
    (dict(n_val=0), "n_val"), (dict(batch_size=9), "batch_size"), (dict(learning_rate=-1.0), "learning_rate"),
    (dict(learning_rate=float("nan")), "learning_rate"), (dict(cvar_fraction=0.0), "cvar_fraction"),
    (dict(patience=-1), "patience"), (dict(seed=-3), "seed"), (dict(risk="max"), "risk"),
    (dict(guards=("rms_e_q",)), "guards"), (dict(eval_every=0), "eval_every"), (dict(steps=2.5), "steps"),
    (dict(margin=-1.0), "TuneSettings.margin"), (dict(n_early=-1), "TuneSettings.n_early"), (dict(noise_headroom=float("inf")), "noise_headroom"),
    (dict(verdict_realism="yes"), "verdict_realism"),
    (dict(weights=dict(headroom_fraction=0.5)), "headroom_fraction"), (dict(weights=dict(headroom_weight=-1.0)), "headroom_weight"),
])
def test_bad_settings_are_refused_before_any_work(change, match):
    with pytest.raises(ValueError, match=match):
        if "weights" in change:  # refused where the weights are built
            change = {"weights": tune.MissionWeights(**change["weights"])}
        settings = dataclasses.replace(tune.TuneSettings(n_train=8, batch_size=4), **change)
        tune.tune(short_mission(), MISSION_CONFIG, settings, progress=False)


def test_a_spec_that_samples_a_tuned_leaf_is_refused():
    spec = sw.spec_from_dict({"params": {"gains.k1": {"dist": "uniform", "low": 0.9, "high": 1.1, "relative": True}}})
    with pytest.raises(ValueError, match="gains.k1"):
        tune.tune(short_mission(), MISSION_CONFIG, tune.TuneSettings(n_train=8, batch_size=4), spec=spec, progress=False)


# the float32 side, in a fresh process (x64 off), from this module's own helpers
_FLOAT32_GRAD = r"""
import json
import jax, jax.numpy as jnp, numpy as np
from quadswitch_jax import tune
from tests.test_tune import GRAD_CONFIG, GRAD_LEAVES, SPEC, pair, switching_base
base = switching_base()
params = tune.to_unconstrained(base.gains, GRAD_LEAVES)
(loss, _), g = tune.value_and_grad_jit(params, pair(base, [0.1, 0.1]), base, GRAD_CONFIG, SPEC)
assert base.vehicle.mass.dtype == jnp.float32 and jax.tree.leaves(g)[0].dtype == jnp.float32
print(json.dumps({"loss": float(loss), "grad": {k: np.asarray(v, np.float64).tolist() for k, v in g.items()}}))
"""


def test_float32_gradient_through_the_rollout_matches_float64():
    # float32 takes fastmath's polynomial sin/cos and its custom derivative; float64 takes jnp.sin/cos.
    # A subprocess, since the suite runs in float64 (conftest). The variants are the gradient tests' pair (no
    # PRNG: both processes see the same bodies), so the float64 side reuses their compiled program.
    root = Path(__file__).resolve().parent.parent  # where ``tests`` imports from
    proc = subprocess.run([sys.executable, "-c", _FLOAT32_GRAD], capture_output=True, text=True, timeout=600, cwd=root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    f32 = json.loads(proc.stdout.strip().splitlines()[-1])
    base = switching_base()
    loss, _, g = grad_of(base, pair(base, [0.1, 0.1]), tune.to_unconstrained(base.gains, GRAD_LEAVES))
    np.testing.assert_allclose(f32["loss"], loss, rtol=1e-5)  # measured 1.4e-7
    for name, g64 in g.items():
        g64 = np.asarray(g64)
        err = np.linalg.norm(np.asarray(f32["grad"][name]) - g64) / np.linalg.norm(g64)
        assert err < 1e-5, (name, err)  # measured 2e-7 to 8e-7; a sign slip in d cos gives 2e-4


# the tuner's variant blocks over two host devices, in a fresh process (the device count is fixed at JAX's start)
_TWO_DEVICES = r"""
import json
import jax
jax.config.update("jax_num_cpu_devices", 2)
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np
from quadswitch_jax import tune
from tests.test_tune import mission_gradient_case
devices = tuple(jax.devices())
assert len(devices) == 2
base, variants, config, spec, params = mission_gradient_case()
ref, _ = tune.variant_metrics(variants, base, config, devices=devices)
(loss, aux), grad = tune.mission_value_and_grad_jit(params, variants, jnp.asarray(ref), base, config, spec, devices=devices)
tuned, _ = tune.with_tuned(params, variants, base, "gains")  # the early check's trees: the tuned leaves shared
metrics, _ = tune.variant_metrics(tuned, base, config, devices=devices)
# a short tune on both devices: each step's gradient and each validation reuse the first call's program (an
# update that came back placed on the devices' mesh would change the arguments' type and compile them again)
import dataclasses
from tests.test_tune import MISSION_CONFIG
sizes = lambda: [tune.mission_value_and_grad_jit._cache_size(), tune.mission_loss_jit._cache_size()]
before = sizes()
settings = tune.TuneSettings(n_train=4, n_val=4, n_test=0, batch_size=4, steps=4, eval_every=2, n_early=0, margin=0)
tuned = tune.tune(base, dataclasses.replace(MISSION_CONFIG, t_final=1.0), settings, devices=devices, progress=False,
                  step_check=False)
print(json.dumps({"ref": ref.tolist(), "loss": float(loss), "costs": np.asarray(aux.costs).tolist(),
                  "metrics": metrics.tolist(), "grad": {k: np.asarray(v).tolist() for k, v in grad.items()},
                  "split": [len(x.sharding.device_set) for x in (aux.costs, aux.metrics)],
                  "compiles": [a - b for a, b in zip(sizes(), before)], "steps": tuned.steps_done}))
"""


def test_variant_blocks_over_two_devices_give_the_one_device_loss_and_gradient():
    """The tuner splits its mini-batch, pools and early check into one block per device (mission.over_devices).
    On two host devices (a fresh process) the finite-difference test's case gives this process's one-device
    reference metrics, loss, per-variant costs and gradient to float64 rounding, and the tuned variants'
    metrics with the tuned leaves shared (the early check's trees) equal the loss's own metrics."""
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen([sys.executable, "-c", _TWO_DEVICES], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=root)
    base, variants, config, spec, params = mission_gradient_case()  # this process's side meanwhile (one device)
    ref = tune.variant_metrics(variants, base, config)[0]
    (loss, aux), grad = tune.mission_value_and_grad_jit(params, variants, jnp.asarray(ref), base, config, spec)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    r = json.loads(out.strip().splitlines()[-1])
    assert r["split"] == [2, 2]  # computed on both devices
    assert r["steps"] == 4 and r["compiles"] == [1, 1]  # four gradient steps, three validations: one program each
    np.testing.assert_allclose(r["ref"], ref, rtol=1e-12)
    np.testing.assert_allclose(r["loss"], float(loss), rtol=1e-12)
    np.testing.assert_allclose(r["costs"], np.asarray(aux.costs), rtol=1e-12)
    np.testing.assert_allclose(r["metrics"], np.asarray(aux.metrics), rtol=1e-12)
    for k, g in grad.items():
        g = np.asarray(g)
        assert np.linalg.norm(g) > 0
        np.testing.assert_allclose(r["grad"][k], g, rtol=1e-10, atol=1e-12 * np.abs(g).max())


def test_a_program_compiled_ahead_in_a_thread_is_the_one_the_call_runs():
    """sim.compile_options.compile_ahead (the tuner's gradient): the later call compiles nothing more (XLA's compile
    events counted), the thread traces at the caller's float width (per thread in JAX), and an error in the thread is
    raised by result()."""
    from quadswitch_jax.sim.compile_options import compile_ahead

    fn = jax.jit(lambda x, n: jnp.cumsum(x * n) ** 2, static_argnames="n")
    compiles = []
    listener = lambda name, secs, **kw: compiles.append(name) if name.endswith("backend_compile_duration") else None  # noqa: E731
    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        x = np.linspace(0.0, 1.0, 7)
        with jax.enable_x64(False):  # the suite runs with float64 on: the thread must follow this block's width
            compiled = compile_ahead(fn, x, n=3).result()
            ahead = len(compiles)  # 1 (or 0 where a persistent cache held the program)
            y = fn(x, n=3)
        assert len(compiles) == ahead and compiled.out_info.dtype == y.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(y), np.cumsum(x * 3) ** 2, rtol=1e-6)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    with pytest.raises(TypeError):
        compile_ahead(fn, x).result()  # n missing: raised in the caller's thread


def test_variant_blocks_fall_back_to_one_block_when_the_devices_do_not_divide_the_batch():
    from quadswitch_jax.tune.mission import over_devices

    device = jax.devices()[0]
    calls = []
    fn = lambda p, b, v, r: calls.append(1) or v["x"] * 2 + r  # noqa: E731
    assert over_devices(fn, None) is fn and over_devices(fn, (device,)) is fn  # one device: fn itself
    split = over_devices(fn, (device, device))  # two "devices", three variants: never split (no mesh built)
    out = split(None, {"x": np.zeros(2)}, {"x": np.ones((3, 2))}, np.ones((3, 2)))
    np.testing.assert_array_equal(out, np.full((3, 2), 3.0))
    assert calls == [1]


def test_validation_guards_are_the_verdicts_rule():
    """The validation rule is the verdict's (tolerance + floor on q50/q99, no more divergences). (A pool
    whose base gains diverge in a variant, tuned: in test_resume_continues_exactly.)"""
    rng = np.random.default_rng(0)
    ref = np.abs(rng.normal(1.0, 0.1, (16, len(tune.OBJECTIVE_METRICS))))
    none = np.zeros(16, bool)
    assert tune.validation_guards(ref, none, ref, none, tune.DEFAULT_GUARDS, 0.05) == []
    i = tune.OBJECTIVE_METRICS.index("rms_e_psi_rad")
    worse = ref.copy()
    worse[:, i] *= 1.2
    assert tune.validation_guards(worse, none, ref, none, tune.DEFAULT_GUARDS, 0.05) == ["rms_e_psi_rad"]
    assert tune.validation_guards(ref, none | (np.arange(16) == 3), ref, none, (), 0.05) == ["failure_rate"]
