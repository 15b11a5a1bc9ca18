"""Gain tuning (``quadswitch_jax.tune``, ``quadswitch tune``): gradients, safety, constraints, a real decrease.

Float64 throughout (conftest). To keep compilation down, the gradient tests share one config and one
batch shape (two variants, boundary layer batched), and the tuning tests share another.
"""

import dataclasses
import json
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax import io, tune
from quadswitch_jax.cli import main as cli_main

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


def pair(base, boundary_layers):
    """Two payload variants (+-20 %) of ``base`` with a per-variant boundary layer (batched leaf)."""
    vehicles = tune.sample_payload_variants(jax.random.PRNGKey(3), base.vehicle, 2, 0.2)
    gains = dataclasses.replace(base.gains, boundary_layer=jnp.asarray(boundary_layers, dtype=jnp.float64))
    return dataclasses.replace(base, vehicle=vehicles, gains=gains)


def grad_of(base, variants, params):
    (loss, aux), g = tune.value_and_grad_jit(params, variants, base, GRAD_CONFIG, SPEC)
    return float(loss), aux, g


def all_finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree))


def test_sampler_shapes_bounds_and_determinism():
    base = qs.paper_scenario()
    v = tune.sample_payload_variants(jax.random.PRNGKey(0), base.vehicle, 50, 0.2)
    assert v.mass.shape == (50, 3) and v.inertia.shape == (50, 3, 3)
    ratio_m, ratio_i = np.asarray(v.mass / base.vehicle.mass), np.asarray(v.inertia / base.vehicle.inertia)
    assert ratio_m.min() >= 0.8 and ratio_m.max() <= 1.2 and ratio_i.min() >= 0.8 and ratio_i.max() <= 1.2
    assert ratio_m.std() > 0.05  # really spread, not constant
    again = tune.sample_payload_variants(jax.random.PRNGKey(0), base.vehicle, 50, 0.2)
    np.testing.assert_array_equal(np.asarray(v.inertia), np.asarray(again.inertia))
    with pytest.raises(ValueError, match="spread"):
        tune.sample_payload_variants(jax.random.PRNGKey(0), base.vehicle, 2, 1.5)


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
        fd = (float(tune.loss_jit(plus, variants, base, GRAD_CONFIG, SPEC)[0])
              - float(tune.loss_jit(minus, variants, base, GRAD_CONFIG, SPEC)[0])) / (2 * h)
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
    pen = lambda p: tune.adt_penalty(tune.to_gains(p, gains), 6.0, 1.0)  # noqa: E731  limit below vartheta*
    assert float(pen(params)) > 0
    for _ in range(10):  # normalised gradient steps of 0.02 in the free parameters
        g = jax.grad(pen)(params)
        params = jax.tree.map(lambda u, d: u - 0.02 * d / optax_norm(g), params, g)
    assert float(qs.adt_threshold(tune.to_gains(params, gains)).threshold) < start - 0.1
    assert qs.schedule_average_dwell_time(qs.paper_scenario().plant_schedule) == pytest.approx(18.5)


def test_cvar_aggregate():
    costs = jnp.asarray([1.0, 5.0, 2.0, 4.0, 3.0])
    assert float(tune.aggregate(costs, "mean")) == pytest.approx(3.0)
    assert float(tune.aggregate(costs, "cvar", 0.4)) == pytest.approx(4.5)


# One config for the tuning tests (the CLI builds the same one, so compiled code is shared).
TUNE_ARGS = ["--t-final", "1.0", "--dt", "2e-3", "--n-train", "8", "--n-test", "4", "--batch-size", "4",
             "--eval-every", "2", "--lr", "0.1", "--check-t-final", "1.0", "--quiet"]


def test_cli_tune_lowers_heldout_cost_and_keeps_constraints(tmp_path):
    out = tmp_path / "run"
    assert cli_main(["tune"] + TUNE_ARGS + ["--steps", "6", "--out", str(out)]) == 0
    data = json.loads((out / "tuned_gains.json").read_text())
    summary = data["tune"]
    # a real decrease of the held-out cost (4 variants never trained on), not a constant
    assert summary["test_cost_after"] < 0.9 * summary["test_cost_before"]
    hist = json.loads((out / "history.json").read_text())["history"]
    train = [r["train_cost"] for r in hist if "train_cost" in r]
    assert len(train) == 6 and len(set(train)) == 6
    assert all("grad_norm" in r and "adt_threshold_s" in r for r in hist[1:])
    for name in ("cost_curves.png", "tracking_before_after.png", "test_cost_distribution.png", "checkpoint.npz"):
        assert (out / name).stat().st_size > 0

    paper = qs.paper_scenario()
    gains = io.load_gains(out / "tuned_gains.json", paper.gains)  # the `quadswitch simulate --gains` path
    assert not np.allclose(np.asarray(gains.k1), np.asarray(paper.gains.k1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
        qs.validate_scenario(dataclasses.replace(paper, gains=gains))  # K1, K2, Q, D > 0; (9e); (9f)
    half = 0.5 * np.asarray(qs.lyapunov_bounds(gains.k1, gains.k2, gains.q).varrho_sigma)[:, None]
    assert np.all(np.asarray(gains.alpha) > half)  # (9e)
    eig = np.linalg.eigvalsh(np.asarray(qs.lyapunov_matrix(gains.k1, gains.k2, gains.q)))
    assert np.all(eig > 0)  # P_sigma > 0
    # the ADT promise (penalty policy): the paper schedule (ADT 18.5 s with N0 = 2) stays feasible
    threshold = float(qs.adt_threshold(gains).threshold)
    assert summary["adt_satisfied"] and threshold < 18.5
    assert threshold == pytest.approx(summary["adt_threshold_after_s"], rel=1e-6)
    # step re-check at dt vs dt/2 was done and passed
    assert summary["step_check"]["stable"] and summary["step_check"]["accurate"]


def test_resume_continues_exactly(tmp_path):
    base = qs.paper_scenario()
    sched = qs.make_schedule(np.asarray(qs.scenarios.PAPER_SWITCH_TIMES) / 60.0, qs.scenarios.PAPER_SUBSYSTEMS)
    base = dataclasses.replace(base, plant_schedule=sched, controller_schedule=sched)
    config = tune.tune_config(t_final=1.0, dt=2e-3)  # as the CLI test: shared compilation
    settings = tune.TuneSettings(n_train=8, n_test=4, batch_size=4, steps=4, eval_every=2, learning_rate=0.1)
    kw = dict(progress=False, step_check=False, adt_schedule=qs.paper_scenario().plant_schedule)
    direct = tune.tune(base, config, settings, out_dir=tmp_path / "a", **kw)
    part = tune.tune(base, config, settings, out_dir=tmp_path / "b", stop_after=3, **kw)
    assert part.steps_done == 3
    resumed = tune.tune(base, config, settings, out_dir=tmp_path / "b", resume=True, **kw)
    assert resumed.steps_done == 4
    for name in direct.params:
        np.testing.assert_allclose(np.asarray(resumed.params[name]), np.asarray(direct.params[name]), rtol=1e-12)
    costs = lambda res: [r["train_cost"] for r in res.history if "train_cost" in r]  # noqa: E731
    assert costs(resumed) == pytest.approx(costs(direct), rel=1e-12)
    with pytest.raises(ValueError, match="other settings"):
        tune.tune(base, config, dataclasses.replace(settings, learning_rate=0.2), out_dir=tmp_path / "b", resume=True, **kw)


def fixed_pair(base):
    """Two fixed payload variants of ``base`` (every mass and inertia -15 % and +15 %), drawn without a
    PRNG so that float32 and float64 runs see the same vehicles."""
    v = base.vehicle
    scale = jnp.asarray([0.85, 1.15], v.mass.dtype)
    return tune.with_vehicles(base, dataclasses.replace(v, mass=v.mass * scale[:, None], inertia=v.inertia * scale[:, None, None]))


# the float32 side, in a fresh process (x64 off), from this module's own helpers
_FLOAT32_GRAD = r"""
import json
import jax, jax.numpy as jnp, numpy as np
from quadswitch_jax import tune
from tests.test_tune import GRAD_CONFIG, GRAD_LEAVES, SPEC, fixed_pair, switching_base
base = switching_base()
params = tune.to_unconstrained(base.gains, GRAD_LEAVES)
(loss, _), g = tune.value_and_grad_jit(params, fixed_pair(base), base, GRAD_CONFIG, SPEC)
assert base.vehicle.mass.dtype == jnp.float32 and jax.tree.leaves(g)[0].dtype == jnp.float32
print(json.dumps({"loss": float(loss), "grad": {k: np.asarray(v, np.float64).tolist() for k, v in g.items()}}))
"""


def test_float32_gradient_through_the_rollout_matches_float64():
    # float32 takes fastmath's polynomial sin/cos and its custom derivative; float64 takes jnp.sin/cos.
    # A subprocess, since the suite runs in float64 (conftest).
    root = Path(__file__).resolve().parent.parent  # where ``tests`` imports from
    proc = subprocess.run([sys.executable, "-c", _FLOAT32_GRAD], capture_output=True, text=True, timeout=600, cwd=root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    f32 = json.loads(proc.stdout.strip().splitlines()[-1])
    base = switching_base()
    loss, _, g = grad_of(base, fixed_pair(base), tune.to_unconstrained(base.gains, GRAD_LEAVES))
    np.testing.assert_allclose(f32["loss"], loss, rtol=1e-5)  # measured 1.4e-7
    for name, g64 in g.items():
        g64 = np.asarray(g64)
        err = np.linalg.norm(np.asarray(f32["grad"][name]) - g64) / np.linalg.norm(g64)
        assert err < 1e-5, (name, err)  # measured 2e-7 to 8e-7; a sign slip in d cos gives 2e-4
