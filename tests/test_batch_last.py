"""The batch-last evaluator (batch_last/evaluator.py) against jax.vmap, rule by rule, and the closed loop through it.

jax.vmap is the independent reference: every test runs the same single-variant function both ways.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

import quadswitch_jax as qs
from quadswitch_jax.batch_last import evaluator as batch_last, fusion
from quadswitch_jax.core.fastmath import sincos
from quadswitch_jax.sim.rollout import batch_in_axes, rollout
from quadswitch_jax.sim.scenarios import realistic_sensors

B = 7
RNG = np.random.default_rng(0)


def both(fun, tree, in_axes):
    """(jax.vmap result, batch-last result) of ``fun`` over ``tree``, both jitted."""
    ref = jax.jit(jax.vmap(fun, in_axes=(in_axes,)))(tree)
    got = jax.jit(batch_last.vmap_batch_last(fun, in_axes, B))(tree)
    return ref, got


def assert_same(ref, got, rtol=1e-13, atol=1e-14):
    assert jax.tree.structure(ref) == jax.tree.structure(got)
    for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(got)):
        assert np.shape(a) == np.shape(b) and np.asarray(a).dtype == np.asarray(b).dtype
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=rtol, atol=atol)


def shape_ops(t):
    x, m, i = t["x"], t["m"], t["i"]
    parts = [x[0] * 2.0 + 1.0, jnp.maximum(x[1], 0.3), jnp.where(x[2] > 0, x[2], -x[2])]
    v = jnp.stack(parts)  # stack
    c = jnp.concatenate([v, x[::2], jnp.ones(2)])  # concatenate of batched and unbatched, strided slice
    r = m.reshape(2, 6).T  # reshape, transpose
    p = jnp.pad(v, (1, 2))
    return {
        "c": c, "r": r, "p": p,
        "sum": jnp.sum(m, axis=-1), "max": jnp.max(m, axis=0), "arg": jnp.argmax(m, axis=1),
        "cum": jnp.cumsum(x), "row": m[i], "col": m[:, i], "clamped": m[i + 5],  # dynamic_slice with a batched index
        "fixed": m[1], "squeezed": jnp.squeeze(m[None, 1:2], axis=(0, 1)), "bcast": jnp.broadcast_to(x[:, None], (3, 2)),
        "split": jnp.split(c, [2, 5])[1], "unbatched": jnp.arange(3.0) * 2.0,
    }


def test_shape_and_elementwise_rules_equal_vmap():
    tree = {"x": jnp.asarray(RNG.normal(size=(B, 3))), "m": jnp.asarray(RNG.normal(size=(3, 4))),
            "i": jnp.asarray(RNG.integers(-1, 4, size=B), jnp.int32)}
    axes = {"x": 0, "m": None, "i": 0}
    assert_same(*both(shape_ops, tree, axes))
    # the batched matrix and an unbatched index: the plain dynamic_slice path
    tree2 = {"x": tree["x"], "m": jnp.asarray(RNG.normal(size=(B, 3, 4))), "i": jnp.asarray(2, jnp.int32)}
    assert_same(*both(shape_ops, tree2, {"x": 0, "m": 0, "i": None}))


def dense_ops(t):
    """The same kinds of operations on values above SOA_LIMIT elements per variant (held dense, (*shape, B))."""
    x, m, i = t["x"], t["m"], t["i"]
    return {
        "ew": jnp.where(m > 0, m * 2.0 + 1.0, jnp.maximum(-m, 0.25)), "bcast": jnp.broadcast_to(x[:, None], (70, 2)),
        "reshape": m.reshape(10, 9), "T": m.T, "strided": x[::3], "cat": jnp.concatenate([x, jnp.ones(5)]),
        "stack": jnp.stack([x, 2.0 * x]), "pad": jnp.pad(x, (1, 2)), "sum": jnp.sum(m, axis=1), "max": jnp.max(m, axis=0),
        "arg": jnp.argmax(m, axis=1), "cum": jnp.cumsum(x), "row": m[i], "col": m[:, i], "clamped": m[i + 5],
        "split": jnp.split(x, [20, 50])[1], "squeezed": jnp.squeeze(m[None, 2:3], axis=(0, 1)),
    }


def test_dense_rules_for_large_values_equal_vmap():
    from quadswitch_jax.batch_last.soa import SOA_LIMIT
    assert 70 > SOA_LIMIT and 90 > SOA_LIMIT
    tree = {"x": jnp.asarray(RNG.normal(size=(B, 70))), "m": jnp.asarray(RNG.normal(size=(B, 9, 10))),
            "i": jnp.asarray(RNG.integers(-1, 9, size=B), jnp.int32)}
    assert_same(*both(dense_ops, tree, {"x": 0, "m": 0, "i": 0}))
    shared = {"x": tree["x"], "m": tree["m"][0], "i": tree["i"]}  # a shared large table, a per-variant index
    assert_same(*both(dense_ops, shared, {"x": 0, "m": None, "i": 0}))


def fallbacks(t):
    x, m, i = t["x"], t["m"], t["i"]
    big = jnp.arange(100.0) * x[0]
    return {
        "long_dot": jnp.ones((20, 20)) @ jnp.tile(x, 7)[:20], "gather": x[jnp.array([2, 0, 2])], "big_row": big[i],  # dot_general, gather, a long table
        "cond": lax.cond(x[0] > 0, lambda: x * 2.0, lambda: -x),
        "while": lax.while_loop(lambda c: c[1] < 3, lambda c: (c[0] * 1.5, c[1] + 1), (x, 0))[0],
        "noise": jax.random.normal(jax.random.fold_in(jax.random.key(3), i), (2,)),
        "sincos": jnp.stack(sincos(x)),  # custom_jvp
        "update": x.at[i % 3].set(5.0),  # scatter
    }


def test_fallback_primitives_equal_vmap():
    tree = {"x": jnp.asarray(RNG.normal(size=(B, 3))), "m": jnp.asarray(RNG.normal(size=(B, 4, 3))),
            "i": jnp.asarray(RNG.integers(0, 100, size=B), jnp.int32)}
    assert_same(*both(fallbacks, tree, {"x": 0, "m": 0, "i": 0}))


def dots(t):
    x, m, w = t["x"], t["m"], t["w"]
    return {"mv": m @ x, "vm": x @ w, "vv": x @ x, "mm": m @ w, "shared": w.T @ jnp.ones(3),
            "batch_dims": jnp.einsum("bij,bj->bi", jnp.stack([m, 2.0 * m]), jnp.stack([x, -x])),
            "int": jnp.arange(3) @ jnp.round(x).astype(jnp.int32)}


def test_dot_general_rule_equals_vmap():
    tree = {"x": jnp.asarray(RNG.normal(size=(B, 3))), "m": jnp.asarray(RNG.normal(size=(B, 4, 3))),
            "w": jnp.asarray(RNG.normal(size=(3, 5)))}
    assert_same(*both(dots, tree, {"x": 0, "m": 0, "w": None}))


def scanned(t):
    """A scan whose step counter is unbatched, a carry that becomes batched only through its update,
    and a checkpointed body."""
    x, a = t["x"], t["a"]

    @jax.checkpoint
    def body(c, y):
        k, acc, late = c
        acc = acc * jnp.cos(a * y) + x[k % 3]
        late = jnp.maximum(late, acc[0])  # initially unbatched (a constant)
        return (k + 1, acc, late), acc[1] * y

    (k, acc, late), ys = lax.scan(body, (0, jnp.zeros(2), -jnp.inf), jnp.linspace(0.0, 1.0, 5))
    return k, acc, late, ys


def test_scan_carries_and_checkpoint_equal_vmap_and_their_gradients():
    tree = {"x": jnp.asarray(RNG.normal(size=(B, 3, 2))), "a": jnp.asarray(RNG.uniform(0.5, 2.0, size=B))}
    axes = {"x": 0, "a": 0}
    ref, got = both(scanned, tree, axes)
    assert_same(ref, got)
    assert np.shape(got[0]) == (B,)  # an unbatched output is broadcast as vmap does

    def loss(vm):
        def f(a):
            out = vm(scanned, {"x": tree["x"], "a": a}, axes)
            return jnp.sum(out[1] ** 2) + jnp.sum(out[3])
        return jax.grad(f)(tree["a"])

    g_ref = loss(lambda f, t, ax: jax.vmap(f, in_axes=(ax,))(t))
    g_got = loss(lambda f, t, ax: batch_last.vmap_batch_last(f, ax, B)(t))
    np.testing.assert_allclose(np.asarray(g_got), np.asarray(g_ref), rtol=1e-12)


def _shared_cone(x, links=10):
    """A value with a cone of 2 x ``links`` elementwise operations, read by three outputs, and a one-operation
    value read by two."""
    c = x
    for _ in range(links):
        c = c * 1.5 + 0.25
    small = x * 3.0
    return c + 1.0, c * 2.0, c - 3.0, small + 1.0, small - 1.0


def test_shared_plan_stores_a_shared_value_only_when_recomputing_it_costs_more_than_a_kernel():
    """Hand-derived from the model: c's 20 operations would run in 3 kernels, (3 - 1) x 20 = 40 repeated
    operations, so c is stored for any kernel cost below 40; `small` repeats (2 - 1) x 1 = 1 and never is;
    once c is stored nothing else repeats."""
    jaxpr = jax.make_jaxpr(_shared_cone)(jnp.zeros(B)).jaxpr
    c_var = jaxpr.eqns[2 * 10 - 1].outvars[0]
    assert fusion.shared_plan(jaxpr, 4) == {c_var}
    assert fusion.shared_plan(jaxpr, 39) == {c_var}
    assert fusion.shared_plan(jaxpr, 40) == set()
    assert fusion.shared_plan(jaxpr, 0) == set()


def test_shared_values_computed_once_keep_the_results_and_gradients():
    """A scan step with a shared cone: the pass stores it (one division by the run-time 1 per stored value in
    the program) and the values and the gradient stay jax.vmap's."""

    def stepped(t):
        def body(carry, _):  # three carried outputs read c: three kernels
            outs = _shared_cone(jnp.tanh(carry[0] + carry[1] * carry[2]) * t["a"])
            return (outs[0], outs[1], 0.1 * outs[2]), outs[3] * outs[4]
        return lax.scan(body, (t["x"], t["x"], t["x"]), None, length=4)

    tree = {"x": jnp.asarray(RNG.normal(size=B)), "a": jnp.asarray(RNG.uniform(0.1, 0.3, size=B))}
    axes = {"x": 0, "a": 0}
    on = batch_last.vmap_batch_last(stepped, axes, B)
    off = batch_last.vmap_batch_last(stepped, axes, B, shared_kernel_cost=0)
    divides = [jax.jit(f).lower(tree).as_text().count("stablehlo.divide") for f in (on, off)]
    assert divides[0] > divides[1]
    ref = jax.vmap(stepped, in_axes=(axes,))(tree)
    assert_same(ref, jax.jit(on)(tree), rtol=1e-12, atol=1e-13)

    def grad(f):
        return jax.grad(lambda a: jnp.sum(f({"x": tree["x"], "a": a})[0][0] ** 2))(tree["a"])

    np.testing.assert_allclose(np.asarray(grad(on)), np.asarray(grad(lambda t: jax.vmap(stepped, in_axes=(axes,))(t))),
                               rtol=1e-11)


def test_the_scan_carry_is_a_struct_of_arrays_over_the_variants():
    """The point of the evaluator: inside the rollout's scan, each element of a small per-variant value is its
    own (B,) array (12 plant states, 4 + 4 + 4 of q'', tau and rotors, 3 x 6 adaptive gains, ...)."""
    base = qs.paper_scenario()
    masses = jnp.asarray(RNG.uniform(1.3, 2.0, size=(B, 3)))
    scns = dataclasses.replace(base, vehicle=dataclasses.replace(base.vehicle, mass=masses))
    config = qs.paper_config(t_final=0.01, save_every=10)
    shapes = _carry_shapes(scns, config, base, "batch_last")
    assert set(shapes) <= {(), (B,)}  # the step counter is unbatched, everything else one (B,) lane per element
    assert shapes.count((B,)) >= 12 + 4 + 4 + 4 + 18


def _scan_carry(closed):
    """The carry shapes of the first scan of a traced rollout_batch."""
    scans = [e for e in closed.jaxpr.eqns if e.primitive.name == "scan"]
    assert scans
    p = scans[0].params
    return [tuple(a.shape) for a in p["jaxpr"].in_avals[p["num_consts"]:][:p["num_carry"]]]


def _carry_shapes(scns, config, base, layout):
    return _scan_carry(jax.make_jaxpr(lambda s: qs.rollout_batch(s, config, base, layout=layout))(scns))


def test_auto_layout_is_batch_last_from_the_threshold_on_and_vmap_below():
    from quadswitch_jax.sim.rollout import BATCH_LAST_MIN_VARIANTS as n
    base = qs.paper_scenario()
    config = qs.paper_config(t_final=0.002, save_every=2)
    for size, batch_last in ((n, True), (n - 1, False)):
        masses = jnp.asarray(RNG.uniform(1.3, 2.0, size=(size, 3)))
        scns = dataclasses.replace(base, vehicle=dataclasses.replace(base.vehicle, mass=masses))
        shapes = _carry_shapes(scns, config, base, "auto")
        assert ((size, 3) not in shapes) == batch_last and ((size,) in shapes)
    with pytest.raises(ValueError, match="layout must be one of"):
        qs.rollout_batch(scns, config, base, layout="columns")


def _variants(base, n, rng):
    v = base.vehicle
    return dataclasses.replace(base, vehicle=dataclasses.replace(
        v, mass=jnp.asarray(np.asarray(v.mass) * rng.uniform(0.9, 1.1, (n, 3)), v.mass.dtype),
        inertia=jnp.asarray(np.asarray(v.inertia) * rng.uniform(0.9, 1.1, (n, 3, 3)), v.inertia.dtype)))


def _events_inside(base, switches=(0.5, 1.0, 1.5, 2.0), modes=(1, 2, 3, 2, 1), pulse=(1.2, 0.5)):
    """``base`` with the paper's schedule 1 -> 2 -> 3 -> 2 -> 1 switching at 0.5, 1, 1.5 and 2 s (plant and
    controller) and the yaw pulse (its height) on [1.2, 1.7), so that a 2.5 s run crosses every switch of the
    paper schedule and the pulse."""
    sched = qs.make_schedule(list(switches), list(modes))
    dtype = jnp.asarray(base.disturbance.pulse_start).dtype
    d = dataclasses.replace(base.disturbance, pulse_start=jnp.asarray(pulse[0], dtype), pulse_width=jnp.asarray(pulse[1], dtype))
    return dataclasses.replace(base, plant_schedule=sched, controller_schedule=sched, disturbance=d)


EVENTS_CONFIG = qs.paper_config(t_final=2.5, metrics_start=0.5, save_every=100)


def _errors_to_own_scale(ref, got):
    """Leaf name -> max over its components of max |ref - got| / (the component's own scale), every integer
    and boolean leaf compared exactly. A component's scale is its largest |value| in ``ref`` over the variants
    (and the saved times, for a trajectory leaf); a ``final`` leaf, the state at t_final, is scaled by the
    same component's range over the saved trajectory (which holds t_final): a quantity that has settled to
    ~0 by the end (the yaw torque, z'' at hover) is measured in its own units over the run, not in units of
    its cancelled remainder. A component whose scale is exactly 0 must be exactly 0 (inf otherwise)."""
    named = {jax.tree_util.keystr(p): (np.asarray(a), np.asarray(b))
             for (p, a), b in zip(jax.tree_util.tree_flatten_with_path(ref)[0], jax.tree.leaves(got))}
    assert len(named) == len(jax.tree.leaves(got)) and jax.tree.structure(ref) == jax.tree.structure(got)
    out = {}
    for name, (a, b) in named.items():
        assert np.shape(a) == np.shape(b) and a.dtype == b.dtype, name
        if not np.issubdtype(a.dtype, np.floating):
            np.testing.assert_array_equal(b, a, err_msg=name)
            continue
        if not a.size:
            continue
        a, b = a.astype(np.float64), b.astype(np.float64)
        if name.startswith(".trajectory."):
            scale = np.max(np.abs(a), axis=(0, 1))
        elif name.startswith(".final."):
            scale = np.max(np.abs(named[".trajectory.state." + name[len(".final."):]][0].astype(np.float64)), axis=(0, 1))
        else:
            scale = np.max(np.abs(a), axis=0)
        diff = np.max(np.abs(a - b), axis=0)
        ratio = np.where(scale > 0, diff / np.where(scale > 0, scale, 1.0), np.where(diff == 0, 0.0, np.inf))
        out[name] = float(np.max(ratio))
    return out


def _assert_within(errors, tol, looser=None):
    """Every leaf's error (``_errors_to_own_scale``) within ``tol``, those named in ``looser`` (leaf suffix ->
    tolerance) within theirs."""
    looser = looser or {}
    limit = {k: next((v for s, v in looser.items() if k.endswith(s)), tol) for k in errors}
    bad = {k: f"{e:.3g} > {limit[k]:.3g}" for k, e in errors.items() if not e <= limit[k]}
    assert not bad, bad


def _vmapped(config, base):
    return jax.jit(lambda s: jax.vmap(lambda x: rollout(x, config), in_axes=(batch_in_axes(s, base),))(s))


def test_rollout_batch_equals_vmapped_rollout_on_the_paper_scenario():
    """rollout_batch (batch-last) against jax.vmap(rollout) (the previous implementation) in float64, 16 payload
    variants (mass and inertia), every switch of the paper schedule and the yaw pulse inside 2.5 s: every
    component within 1e-12 of its own scale (measured <= 2.8e-14, z'' = T cos / m - g: rounding of g), every
    flag and count equal."""
    base = qs.as_dtype(_events_inside(qs.paper_scenario()), jnp.float64)
    scns = _variants(base, 16, np.random.default_rng(1))
    ref = _vmapped(EVENTS_CONFIG, base)(scns)
    got = jax.jit(lambda s: qs.rollout_batch(s, EVENTS_CONFIG, base, layout="batch_last"))(scns)
    assert set(np.unique(np.asarray(ref.trajectory.plant_mode))) == {0, 1, 2}  # every phase flown
    _assert_within(_errors_to_own_scale(ref, got), 1e-12)


def test_the_readmes_1000_variants_through_auto_are_batch_last_and_equal_vmap_in_float32():
    """The README's batch (1000 masses x U(0.8, 1.2), key 0; float32 as the README runs), its call
    (jit(rollout_batch) with layout "auto": batch-last, one (1000,) lane per carried element), against
    jax.vmap(rollout) in float32, every switch and the pulse inside 2.5 s. Relative to each component's own
    scale: states, adaptive gains, errors and metrics within 1e-5 (measured <= 1.1e-6 here and over 10 s of
    the paper schedule); q'' (accel_meas) and tau (control), algebraic in the state through the law's gains,
    within 1e-4 (measured 1.2e-5 here, 3.6e-5 for the yaw torque over 10 s of the paper schedule, where
    jax.vmap's own float32 yaw torque departs from float64's by 3.2e-5 of scale)."""
    scenario = qs.as_dtype(_events_inside(qs.paper_scenario()), jnp.float32)
    masses = scenario.vehicle.mass * jax.random.uniform(jax.random.key(0), (1000, 3), minval=0.8, maxval=1.2,
                                                        dtype=jnp.float32)
    batch = dataclasses.replace(scenario, vehicle=dataclasses.replace(scenario.vehicle, mass=masses))
    traced = jax.jit(qs.rollout_batch, static_argnames="config").trace(batch, EVENTS_CONFIG, scenario)
    shapes = _scan_carry(traced.jaxpr)
    assert (1000, 3) not in shapes and shapes.count((1000,)) >= 12 + 4 + 4 + 4 + 18  # batch-last
    got = traced.lower().compile()(batch, scenario)
    ref = _vmapped(EVENTS_CONFIG, scenario)(batch)
    assert np.asarray(got.trajectory.error).dtype == np.float32
    _assert_within(_errors_to_own_scale(ref, got), 1e-5, {".accel_meas": 1e-4, ".control": 1e-4})


@pytest.mark.parametrize("options", [
    dict(sensors="noisy", actuation="rotors", accel_delay=2, checkpoint=True, plant="rigid_body", lateral=True,
         controller="pid"),
    dict(timing="continuous", controller="single_mode_adaptive", actuation="limits"),
])
def test_rollout_batch_equals_vmapped_rollout_with_options(options):
    """The same in float64 with the model options, every switch and the pulse inside 2.5 s: every component within
    1e-9 of its own scale (measured <= 2.4e-11, the PID's integral state: noisy sensors amplify the last bits)."""
    base = _events_inside(qs.paper_scenario())
    if options.get("sensors") == "noisy":
        base = dataclasses.replace(base, sensor=realistic_sensors())
    scns = _variants(base, 5, np.random.default_rng(2))
    config = dataclasses.replace(EVENTS_CONFIG, **options)
    ref = _vmapped(config, base)(scns)
    got = jax.jit(lambda s: qs.rollout_batch(s, config, base, layout="batch_last"))(scns)
    assert set(np.unique(np.asarray(ref.trajectory.plant_mode))) == {0, 1, 2}
    _assert_within(_errors_to_own_scale(ref, got), 1e-9)


def test_rollout_batch_refuses_a_batch_without_a_batched_leaf():
    base = qs.paper_scenario()
    with pytest.raises(ValueError, match="no leaf of scenarios carries a batch axis"):
        qs.rollout_batch(base, qs.paper_config(t_final=0.01), base)
