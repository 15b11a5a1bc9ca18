"""Missions as data (docs/missions.md): knot profiles, sums of sinusoids, pulse windows and the gust
against finite differences, hand-built sums and their stated variance; a knot value differentiated
through a rollout; profile tables in scenario JSON; validation; the vertical-operation preset with
rotors; and the paper scenario's reference and disturbance unchanged (no operation added)."""

import dataclasses
import json
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax.sim import scenario_files
from quadswitch_jax.sim import scenarios
from quadswitch_jax.core import profiles
from quadswitch_jax.core.disturbance import disturbance, reference
from quadswitch_jax.core.profiles import HOLD, LINEAR, QUINTIC

# A table with every segment kind: hold, linear up, quintic down, hold (whose end value is not read),
# linear with a yaw ramp. Knot values per channel (z, phi, theta, psi).
TIMES = np.array([0.0, 1.0, 3.0, 4.5, 6.0, 7.0])
VALUES = np.array([[0.5, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0], [2.0, 0.1, 0.0, 0.0], [1.0, 0.0, -0.05, 0.0],
                   [9.9, 0.0, 0.0, 0.0], [1.5, 0.0, 0.0, 0.3]])
KINDS = np.array([HOLD, LINEAR, QUINTIC, HOLD, LINEAR], np.int32)


def _ref(times=TIMES, values=VALUES, kinds=KINDS, **extra):
    z4 = jnp.zeros(4)
    return qs.ReferenceParams(offset=z4, amplitude=z4, frequency=z4, knot_time=jnp.asarray(times),
                              knot_value=jnp.asarray(values), segment_kind=jnp.asarray(kinds, jnp.int32), **extra)


def _fd(f, t, h=1e-5):
    return (np.asarray(f(t + h)) - np.asarray(f(t - h))) / (2 * h)


@pytest.mark.parametrize("kind", [HOLD, LINEAR, QUINTIC])
def test_segment_rates_match_finite_differences(kind):
    """q_d' and q_d'' of each segment kind against central differences of q_d and q_d' inside it."""
    ref = _ref(np.array([1.0, 3.0]), np.array([[0.2, 0.1, -0.1, 0.0], [1.7, -0.2, 0.3, 0.5]]), np.array([kind]))
    q = jax.jit(lambda t: reference(ref, t))
    for t in np.linspace(1.05, 2.95, 9):
        _, q1, q2 = (np.asarray(x) for x in q(t))
        np.testing.assert_allclose(q1, _fd(lambda s: q(s)[0], t), atol=1e-8)
        np.testing.assert_allclose(q2, _fd(lambda s: q(s)[1], t), atol=1e-7)
    if kind == HOLD:
        assert np.all(np.asarray(q(2.0)[0]) == [0.2, 0.1, -0.1, 0.0])  # the end value is not read


def test_harmonic_reference_rates_match_finite_differences():
    amp, freq, ph = (jnp.asarray(x) for x in ([[0.3, 0.0, 0.1, 0.0], [0.05, 0.02, 0.0, 0.2]],
                                              [[0.7, 1.0, 2.0, 1.0], [3.0, 0.5, 1.0, 0.25]],
                                              [[0.0, 0.3, 1.0, 0.0], [1.5, 0.0, 0.0, -0.7]]))
    z4 = jnp.zeros(4)
    ref = qs.ReferenceParams(offset=z4, amplitude=z4, frequency=z4, harmonic_amplitude=amp,
                             harmonic_frequency=freq, harmonic_phase=ph)
    q = jax.jit(lambda t: reference(ref, t))
    for t in (0.0, 1.3, 7.7):
        np.testing.assert_allclose(q(t)[0], np.sum(np.asarray(amp) * np.sin(np.asarray(freq) * t + np.asarray(ph)), 0))
        np.testing.assert_allclose(q(t)[1], _fd(lambda s: q(s)[0], t), atol=1e-8)
        np.testing.assert_allclose(q(t)[2], _fd(lambda s: q(s)[1], t), atol=1e-7)


def test_continuity_at_knots():
    """q_d is continuous at every knot (also at the end of a hold whose end value is not read, and
    outside the table); q_d' and q_d'' are continuous at knots between holds and quintics."""
    ref = _ref()
    q = jax.jit(lambda t: reference(ref, t))
    eps = 1e-9
    for k, tk in enumerate(TIMES):
        left, right = (np.asarray(x) for x in (q(tk - eps)[0], q(tk + eps)[0]))
        np.testing.assert_allclose(left, right, atol=1e-7, err_msg=f"q_d jumps at knot {k}")
        smooth = all(KINDS[j] in (HOLD, QUINTIC) for j in (k - 1, k) if 0 <= j < KINDS.size)
        if smooth:
            for i in (1, 2):
                np.testing.assert_allclose(q(tk - eps)[i], q(tk + eps)[i], atol=1e-6, err_msg=f"q_d^({i}) at knot {k}")
    # ends hold, at rest
    np.testing.assert_array_equal(q(-5.0)[0], VALUES[0])
    assert np.all(np.asarray(q(100.0)[1]) == 0) and np.all(np.asarray(q(100.0)[2]) == 0)
    np.testing.assert_allclose(q(100.0)[0], VALUES[-1])
    # the hold on [4.5, 6) keeps the value reached at 4.5 (1.0), not the unread 9.9
    np.testing.assert_allclose(q(5.0)[0], VALUES[3])


def test_gradient_flows_to_read_knots_only():
    def z_d(values):  # inside the hold [4.5, 6) and halfway along the ramp [6, 7)
        return reference(_ref(values=values), 5.5)[0][0] + reference(_ref(values=values), 6.5)[0][0]

    g = np.asarray(jax.jit(jax.grad(z_d))(jnp.asarray(VALUES)))[:, 0]
    assert g[3] == 1.5 and g[5] == 0.5 and g[4] == 0.0  # the hold's end knot (4) is not read


def test_multi_pulse_equals_hand_built_sum():
    p = qs.paper_scenario().disturbance
    start, width = np.array([1.0, 4.0, 4.5]), np.array([2.0, 1.0, 0.0])
    height = np.array([[0.1, 0.0, 0.0, 1e-4], [0.0, 0.2, 0.0, -2e-4], [5.0, 5.0, 5.0, 5.0]])
    multi = dataclasses.replace(p, window_start=jnp.asarray(start), window_width=jnp.asarray(width),
                                window_height=jnp.asarray(height))
    for t in np.linspace(0.0, 30.0, 601):
        hand = np.asarray(disturbance(p, t)) + sum(height[i] * (start[i] <= t < start[i] + width[i]) for i in range(3))
        np.testing.assert_allclose(disturbance(multi, t), hand, rtol=1e-12, atol=1e-15)


def _gust_params(seed=3, std=((0.2, 0.0, 0.05, 1e-4),), scale=(2.0,), grid=None):
    grid = profiles.gust_grid(32, 0.05, 20.0) if grid is None else grid
    z4 = jnp.zeros(4)
    return qs.DisturbanceParams(sine_amplitude=z4, sine_frequency=z4, pulse_height=z4, pulse_start=jnp.asarray(0.0),
                                pulse_width=jnp.asarray(0.0), gust_std=jnp.asarray(std), gust_time_scale=jnp.asarray(scale),
                                gust_seed=jnp.asarray([seed] * len(scale), jnp.int32), gust_frequency=jnp.asarray(grid))


def test_gust_reproducible_and_with_its_stated_variance_and_spectrum():
    d = _gust_params()
    many = jax.jit(jax.vmap(lambda t: disturbance(d, t)))
    t = jnp.arange(0.0, 10000.0, 0.1)  # sampled above the grid's Nyquist rate (20 rad/s)
    x = np.asarray(many(t))
    np.testing.assert_array_equal(x[:100], np.asarray(many(t[:100])))  # a function of t and the seed only
    # the phases: the same seed gives the same ones, other seeds others, uniform on [0, 2 pi) over seeds
    phase_of = jax.jit(lambda seed: profiles.gust_components(d.gust_std, d.gust_time_scale, seed, d.gust_frequency)[1])
    phases = lambda seed: np.asarray(phase_of(jnp.asarray([seed], jnp.int32)))  # noqa: E731
    np.testing.assert_array_equal(phases(3), phases(3))
    assert not np.any(phases(3) == phases(4))
    two = _gust_params(std=((0.1, 0, 0, 0), (0.1, 0, 0, 0)), scale=(2.0, 2.0))  # two sources, one seed
    _, ph2 = profiles.gust_components(two.gust_std, two.gust_time_scale, two.gust_seed, two.gust_frequency)
    assert not np.any(np.asarray(ph2[0]) == np.asarray(ph2[1]))
    many_seeds = np.concatenate([phases(seed).ravel() for seed in range(100)])  # 12,800 phases
    counts, _ = np.histogram(many_seeds, bins=10, range=(0, 2 * np.pi))
    assert np.all(np.abs(counts / many_seeds.size - 0.1) < 0.01)
    amp, _ = profiles.gust_components(d.gust_std, d.gust_time_scale, d.gust_seed, d.gust_frequency)
    amp = np.asarray(amp)[0]
    std = np.asarray(d.gust_std)[0]
    np.testing.assert_allclose(np.sum(amp**2 / 2, axis=0), std**2, rtol=1e-12)  # analytic variance, exact
    np.testing.assert_allclose(x.var(axis=0), std**2, rtol=0.03)  # sample variance over 10,000 s
    assert np.all(np.abs(x.mean(axis=0)) < 0.05 * std + 1e-30)
    # the amplitude spectrum has the Dryden shape: a_k^2 / (2 dw_k) proportional to 1 / (1 + (tau w)^2)
    w = np.asarray(d.gust_frequency)
    dw = np.gradient(w)
    psd = amp[:, 0] ** 2 / (2 * dw)
    np.testing.assert_allclose(psd / psd[0], (1 + (2.0 * w[0]) ** 2) / (1 + (2.0 * w) ** 2), rtol=1e-10)


def test_gust_same_phases_in_float32_and_float64():
    d = _gust_params()
    _, ph64 = profiles.gust_components(d.gust_std, d.gust_time_scale, d.gust_seed, d.gust_frequency)
    d32 = qs.as_dtype(d, jnp.float32)
    _, ph32 = profiles.gust_components(d32.gust_std, d32.gust_time_scale, d32.gust_seed, d32.gust_frequency)
    np.testing.assert_allclose(np.asarray(ph32, np.float64), np.asarray(ph64), atol=1e-6)


def test_rollout_gradient_wrt_knots_matches_finite_differences():
    """d(sum of squared errors over 0.5 s)/d(knot value, knot time) through the closed loop, float64."""
    base = scenarios.vertical_operation_scenario(gust_std=0.02)
    config = qs.paper_config(t_final=0.5, metrics_start=0.0, save_every=100)
    # knot times off the 1 ms sample grid: q_d'' is continuous but the quintic's jerk steps at its ends,
    # so the cost has a kink in a knot time where the knot falls exactly on a sample (docs/missions.md)
    value = jnp.asarray([[0.06, 0, 0, 0], [0.06, 0, 0, 0], [0.5, 0.02, 0, 0]])
    time = jnp.asarray([0.0, 0.1003, 0.4504])
    scn = dataclasses.replace(base, reference=dataclasses.replace(
        base.reference, knot_time=time, knot_value=value, segment_kind=jnp.asarray([HOLD, QUINTIC], jnp.int32)))
    qs.validate_scenario(scn)

    def cost(value, time):
        ref = dataclasses.replace(scn.reference, knot_value=value, knot_time=time)
        return qs.rollout(dataclasses.replace(scn, reference=ref), config).metrics.sum_sq_error.sum()

    f = jax.jit(cost)
    gv, gt = jax.jit(jax.grad(cost, argnums=(0, 1)))(value, time)
    h = 1e-6
    for (i, j) in ((2, 0), (2, 1)):
        e = jnp.zeros((3, 4)).at[i, j].set(h)
        np.testing.assert_allclose(gv[i, j], (f(value + e, time) - f(value - e, time)) / (2 * h), rtol=1e-5)
        assert abs(float(gv[i, j])) > 0
    for i in (1, 2):
        e = jnp.zeros(3).at[i].set(h)
        np.testing.assert_allclose(gt[i], (f(value, time + e) - f(value, time - e)) / (2 * h), rtol=1e-5)
    assert float(gv[1, 0]) == 0.0  # the end of the hold is not read


TWO_PULSE_YAW = """{"disturbance": {"pulse_height": 0,
                 "window_start": [15, 35], "window_width": [2, 2],
                 "window_height": [[0, 0, 0, 1e-4], [0, 0, 0, 1e-4]]}}"""


def test_two_pulse_yaw_disturbance_from_scenario_json():
    scn, _ = scenario_files.apply_overrides(qs.paper_scenario(), qs.paper_config(), json.loads(TWO_PULSE_YAW))
    qs.validate_scenario(scn)
    assert scn.disturbance.window_height.shape == (2, 4)
    for t in np.linspace(0.0, 60.0, 1201):
        on = (15 <= t < 17) or (35 <= t < 37)
        hand = np.array([0.05 * np.sin(0.5 * t), 0.0, 0.0, 1e-4 * on])
        np.testing.assert_allclose(disturbance(scn.disturbance, t), hand, rtol=1e-12, atol=1e-18)
    # the resolved scenario writes the tables and reads them back; empty ones are left out
    d = scenario_files.scenario_to_dict(scn)
    assert d["disturbance"]["window_start"] == [15.0, 35.0] and "gust_std" not in d["disturbance"]
    back, _ = scenario_files.apply_overrides(qs.paper_scenario(), qs.paper_config(), json.loads(json.dumps(d)))
    jax.tree.map(np.testing.assert_array_equal, back, scn)


def test_json_tables_take_the_files_shape():
    """A profile table is never broadcast: one knot stays one knot, [] empties a table."""
    one = {"reference": {"knot_time": [5.0], "knot_value": [[1.0, 0, 0, 0]], "segment_kind": []}}
    scn, _ = scenario_files.apply_overrides(qs.paper_scenario(), qs.paper_config(), one)
    assert scn.reference.knot_time.shape == (1,) and scn.reference.segment_kind.shape == (0,)
    assert scn.reference.segment_kind.dtype == jnp.int32
    qs.validate_scenario(scn)
    np.testing.assert_allclose(reference(scn.reference, 0.0)[0], [3.0, 0, 0, 0])  # 2 + sin(0) + the knot's 1
    base = scenarios.vertical_operation_scenario()
    empty, _ = scenario_files.apply_overrides(base, qs.paper_config(), {"disturbance": {"gust_std": [], "gust_time_scale": [],
                                                                            "gust_seed": []}})
    assert empty.disturbance.gust_std.shape == (0, 4)
    qs.validate_scenario(empty)
    # a broadcast field still broadcasts
    scn, _ = scenario_files.apply_overrides(qs.paper_scenario(), qs.paper_config(), {"reference": {"offset": 1.0}})
    assert scn.reference.offset.shape == (4,)


def _with(group, **changes):
    base = scenarios.vertical_operation_scenario()
    return dataclasses.replace(base, **{group: dataclasses.replace(getattr(base, group), **changes)})


@pytest.mark.parametrize("group, changes, match", [
    ("reference", dict(knot_time=jnp.asarray([0.0, 2.0, 2.0] + list(range(3, 13)), float)), "reference.knot_time"),
    ("reference", dict(knot_time=jnp.asarray([0.0, 3.0, 2.0] + list(range(3, 13)), float)), "strictly increasing"),
    ("reference", dict(segment_kind=jnp.asarray([0] * 11 + [7], jnp.int32)), "reference.segment_kind"),
    ("reference", dict(segment_kind=jnp.asarray([0] * 11, jnp.int32)), "reference.segment_kind"),
    ("reference", dict(segment_kind=jnp.zeros(12)), "reference.segment_kind must be integers"),
    ("reference", dict(knot_value=jnp.full((13, 4), jnp.nan)), "reference.knot_value must be finite"),
    ("reference", dict(knot_value=jnp.zeros((12, 4))), "reference.knot_value"),
    ("reference", dict(harmonic_amplitude=jnp.zeros((2, 4))), "same number of rows"),
    ("disturbance", dict(gust_std=jnp.asarray([[-0.1, 0, 0, 0]])), "disturbance.gust_std"),
    ("disturbance", dict(gust_time_scale=jnp.asarray([-1.0])), "disturbance.gust_time_scale"),
    ("disturbance", dict(gust_seed=jnp.asarray([0.5])), "disturbance.gust_seed"),
    ("disturbance", dict(gust_frequency=jnp.asarray([1.0, 0.5])), "disturbance.gust_frequency"),
    ("disturbance", dict(gust_frequency=jnp.asarray([0.0, 0.5])), "disturbance.gust_frequency"),
    ("disturbance", dict(gust_frequency=jnp.zeros(0)), "disturbance.gust_frequency is empty"),
    ("disturbance", dict(window_start=jnp.asarray([1.0]), window_width=jnp.asarray([-1.0]),
                         window_height=jnp.zeros((1, 4))), "disturbance.window_width"),
    ("disturbance", dict(window_start=jnp.asarray([1.0]), window_width=jnp.asarray([1.0, 2.0]),
                         window_height=jnp.zeros((1, 4))), "same number of rows"),
])
def test_validation_names_the_parameter(group, changes, match):
    with pytest.raises(ValueError, match=match):
        qs.validate_scenario(_with(group, **changes))


def test_mission_schedule_switches_at_knot_times():
    plant, ctrl = profiles.mission_schedule([0, 2, 8, 10, 14], [1, 1, 2, 3], controller_delay=0.25)
    np.testing.assert_array_equal(plant.switch_times, [8.0, 10.0])
    np.testing.assert_array_equal(plant.modes, [0, 1, 2])
    np.testing.assert_array_equal(ctrl.switch_times, [8.25, 10.25])
    with pytest.raises(ValueError, match="one phase per segment"):
        profiles.mission_schedule([0, 2, 8], [1, 2, 3])


def test_knot_height_and_time_vary_by_sweep_path():
    """A sweep spec path reaches a knot height and a knot time; the variants run batched."""
    base, config = scenarios.PRESETS["vertical_operation"]()
    spec = qs.spec_from_dict({"params": {"reference.knot_value[2, 0]": {"dist": "uniform", "low": 1.2, "high": 1.8},
                                         "reference.knot_time[2]": {"dist": "uniform", "low": 7.0, "high": 9.0}}})
    config = dataclasses.replace(config, t_final=3.0, metrics_start=0.0)
    qs.validate_spec(spec, base, config)
    batch = qs.sample_variants(spec, base, jax.random.key(0), jnp.arange(8))  # as the spec's probe: compiled once
    heights, times = np.asarray(batch.reference.knot_value[:, 2, 0]), np.asarray(batch.reference.knot_time[:, 2])
    assert batch.reference.knot_value.shape == (8, 13, 4) and np.unique(heights).size == 8
    assert np.all((heights >= 1.2) & (heights <= 1.8)) and np.all((times >= 7.0) & (times <= 9.0))
    out = jax.jit(qs.rollout_batch, static_argnames="config")(batch, dataclasses.replace(config, t_final=0.2), base)
    assert not np.any(np.asarray(out.metrics.diverged))


def _rotor_commands(traj, scenario, dt):
    """The (clipped) per-rotor command held over each step, recovered exactly from the lagged thrusts
    of a trajectory saved every step: f_{k+1} = w f_k + (1 - w) f_cmd, w = exp(-dt / tm)."""
    f = np.asarray(traj.state.rotor_thrust, np.float64)
    w = np.exp(-dt / float(scenario.actuator.motor_time_constant))
    return (f[1:] - w * f[:-1]) / (1 - w)


def test_vertical_operation_preset_with_rotors_does_not_saturate():
    scn, config = scenarios.PRESETS["vertical_operation"]()
    assert config.actuation == "rotors"
    # on the ground at rest, the reference there too (the law's gravity offset above it) and at rest
    assert np.all(np.asarray(scn.initial.position) == 0) and np.all(np.asarray(scn.initial.velocity) == 0)
    q_d, q1, q2 = reference(scn.reference, 0.0)
    assert float(q_d[0]) == scenarios.GROUND_OFFSET and np.all(np.asarray(q1) == 0) and np.all(np.asarray(q2) == 0)
    config = dataclasses.replace(config, save_every=1)
    result = qs.simulate(scn, config)
    f_max = float(scn.actuator.rotor_thrust_max)
    assert not bool(result.metrics.diverged)
    assert float(result.metrics.max_thrust) <= 4 * f_max
    cmd = _rotor_commands(result.trajectory, scn, config.dt)
    t = np.asarray(result.trajectory.t)[:-1]
    take_off = t < 10.0
    assert cmd[take_off].min() > 0.3 * f_max and cmd[take_off].max() < 0.5 * f_max  # far from both limits
    assert cmd.min() > 0.0 and cmd.max() < f_max  # nowhere saturated
    z = np.asarray(result.trajectory.state.plant.position)[:, 2]
    assert abs(z[t.size // 100]) < 1e-3 and abs(z[-1]) < 1e-3  # rests on the ground before take-off and after landing
    e = np.asarray(result.trajectory.error)[:, 0]
    assert np.max(np.abs(e[t.size // 6:] + 0.05)) < 0.02  # z tracks within the PD gravity offsets (4-6 cm)


def test_preset_json_is_the_python_preset():
    path = Path(qs.__file__).parent / "presets" / "vertical_operation.json"
    scn, config = scenario_files.apply_overrides(qs.paper_scenario(), qs.paper_config(), scenario_files.load_json(path))
    want, want_config = scenarios.PRESETS["vertical_operation"]()
    assert config == want_config
    assert jax.tree.structure(scn) == jax.tree.structure(want)
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(np.asarray(a), np.asarray(b)) or
                 (a.dtype == b.dtype or pytest.fail(f"{a.dtype} != {b.dtype}")), scn, want)


def _paper_disturbance_as_before(params, t):
    sine = params.sine_amplitude * jnp.sin(params.sine_frequency * t)
    on = (t >= params.pulse_start) & (t < params.pulse_start + params.pulse_width)
    return sine + jnp.where(on, params.pulse_height, 0.0)


def _paper_reference_as_before(params, t):
    w = params.frequency
    s, c = jnp.sin(w * t), jnp.cos(w * t)
    a = params.amplitude
    return params.offset + a * s, a * w * c, -a * w * w * s


def test_empty_tables_add_no_operations(paper):
    """The paper scenario's d(t) and q_d(t) trace to exactly the operations they had before the
    profile tables (the bit-identity of the paper run itself: docs/missions.md)."""
    t = jnp.asarray(3.0)
    for new, old, params in ((disturbance, _paper_disturbance_as_before, paper.disturbance),
                             (reference, _paper_reference_as_before, paper.reference)):
        assert str(jax.make_jaxpr(new)(params, t)) == str(jax.make_jaxpr(old)(params, t))


def test_scenario_file_examples_of_the_docs_validate():
    """Every scenario-file example of docs/missions.md applies to the paper scenario and validates."""
    text = (Path(__file__).resolve().parent.parent / "docs" / "missions.md").read_text()
    blocks = [json.loads(b) for b in re.findall(r"```json\n(.*?)```", text, flags=re.S)]
    files = [b for b in blocks if "params" not in b]
    assert len(files) >= 3
    for b in files:
        scn, _ = scenario_files.apply_overrides(qs.paper_scenario(), qs.paper_config(), b)
        qs.validate_scenario(scn)
