"""Monte Carlo sweeps: against the single rollout, chunking, seeds, divergence, spec errors, resume, CLI.

Sharding over devices, shards and lanes at the default block width: tests/test_shards.py.
"""

import dataclasses
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import matplotlib.image
import numpy as np
import pytest
import scipy.stats

import quadswitch_jax as qs
from quadswitch_jax import sweep as sw
from tests.conftest import tree_allclose
from tests.test_cli_io import cli_in_process
from tests.test_rollout import z_offset

T_FINAL = 3.0

FULL_SPEC = {
    "params": {
        "vehicle.arm": {"dist": "uniform", "low": 0.18, "high": 0.22},
        "disturbance.pulse_height[3]": {"dist": "uniform", "low": 0.0, "high": 1e-3},
        "initial.euler": {"dist": "normal", "mean": 0.1, "std": 0.02},
        "gains.boundary_layer": {"dist": "choice", "values": [0.05, 0.1]},
    },
    "payload": {
        "airframe_mass": {"dist": "uniform", "low": 1.4, "high": 1.6},
        "airframe_inertia": [1.69e-5, 1.69e-5, 3.38e-5],
        "payloads": [
            {"mass": {"dist": "uniform", "low": 0.05, "high": 0.15}, "offset": {"dist": "normal", "mean": [0, 0, -0.1], "std": 0.01},
             "size": [0.05, 0.05, 0.05], "phases": [2, 3]},
            {"mass": {"dist": "lognormal", "median": 0.1, "sigma": 0.2}, "offset": [0.0, 0.0, -0.12], "phases": [3]},
        ],
    },
    "schedule": {"dwell_time": 0.5, "chatter_bound": 2, "max_switches": 6,
                 "controller_delay": {"dist": "uniform", "low": 0.0, "high": 0.02}},
}


def _config(**kw):
    return qs.paper_config(t_final=kw.pop("t_final", T_FINAL), metrics_start=kw.pop("metrics_start", 1.0), **kw)


def _switching_base():
    """The paper scenario with switches at 1 and 2 s, so a 3 s run crosses two."""
    sched = qs.make_schedule([1.0, 2.0], [1, 2, 3])
    return dataclasses.replace(qs.paper_scenario(), plant_schedule=sched, controller_schedule=sched)


def test_saturation_fraction_counts_the_clipped_rotor_commands():
    """Against hand-derived cases, over 50 ms (one config, so both rotor runs share one block executable):
    - the paper's start, 2 m below z_d: the law asks T >= D_z (K1 |e_z| - K2 |e_z'|) >= 2 (120 x 1.98 - 100 x 0.85)
      = 305 N for the whole 50 ms (|e_z| shrinks by at most (4 x 10 N / 1.5 kg - g) t^2 / 2 <= 2 cm, |e_z'| grows
      to at most 0.85 m/s), far above 4 x rotor_thrust_max = 40 N: every step saturated, fraction exactly 1;
    - a settled hover (e_z at the PD offset -m g / (D_z K1), on z_d's slope, attitude 0, adaptive gains at their
      settled values so rho ~ 0.02): T = m g = 14.7 N, 3.7 N a rotor, inside (0, 10) N: fraction exactly 0;
    - ideal actuation never saturates."""
    base = _switching_base()
    base = dataclasses.replace(base, actuator=dataclasses.replace(base.actuator, motor_time_constant=jnp.asarray(0.0)))
    config = _config(actuation="rotors", t_final=0.05, metrics_start=0.0)
    start = sw.run_sweep(sw.SweepSpec(), 2, 0, config, base, chunk_size=2, progress=False)
    np.testing.assert_array_equal(start.columns["saturation_fraction"], 1.0)
    offset = z_offset(0)  # phase 1's PD offset -m g / (D_z K1)
    n = base.n_subsystems
    hover = dataclasses.replace(
        base,
        initial=qs.PlantState(jnp.asarray([0.0, 0.0, 2.0 + offset]), jnp.zeros(3), jnp.asarray([0.0, 0.0, 0.1]), jnp.zeros(3)),
        adaptive_init=dataclasses.replace(base.adaptive_init, theta_hat=jnp.full((n, 4), 1e-3), zeta=jnp.full(n, 6e-3),
                                          gamma=jnp.full(n, 6e-3)))  # (9f): > eps, eps_bar = 5e-3
    settled = sw.run_sweep(sw.SweepSpec(), 2, 0, config, hover, chunk_size=2, progress=False)
    assert not settled.columns["diverged"].any()
    np.testing.assert_array_equal(settled.columns["saturation_fraction"], 0.0)
    ideal = sw.run_sweep(sw.SweepSpec(), 2, 0, _config(t_final=0.05, metrics_start=0.0), _switching_base(), chunk_size=2,
                         progress=False)
    np.testing.assert_array_equal(ideal.columns["saturation_fraction"], 0.0)
    # one rotor beyond its range is saturation: a 10 N m roll torque needs two rotors 50 N apart (arm 0.2 m), so one
    # leaves [0, 10] N while the pitch pair holds m g / 4 = 3.7 N each; the hover wrench saturates none
    from quadswitch_jax.realism.actuation import saturated

    assert bool(saturated(jnp.asarray([14.7, 10.0, 0.0, 0.0]), base.actuator, "rotors"))
    assert not bool(saturated(jnp.asarray([14.7, 0.0, 0.0, 0.0]), base.actuator, "rotors"))


def test_identical_variants_reproduce_single_rollout():
    base, config = _switching_base(), _config()
    res = sw.run_sweep(sw.SweepSpec(), 3, 0, config, base, chunk_size=3, progress=False)
    c = res.columns
    # every metric in NumPy from the trajectory saved at every step, independent of any observer: the
    # samples are t_k = k dt (k < n_steps), and the state after step k holds the tau_k applied over it
    traj = qs.rollout_jit(base, dataclasses.replace(config, save_every=1)).trajectory
    t, e = np.asarray(traj.t)[:-1], np.asarray(traj.error)[:-1]
    tau, pos = np.asarray(traj.state.control)[1:], np.asarray(traj.state.plant.position)[:-1]
    use = t >= config.metrics_start
    rms, mx = np.sqrt(np.mean(e[use] ** 2, axis=0)), np.abs(e[use]).max(axis=0)
    effort = np.sum(tau ** 2, axis=0) * config.dt
    efforts = ("effort_T_N2s", "effort_tau_phi_N2s", "effort_tau_theta_N2s", "effort_tau_psi_N2m2s")
    for i in range(3):
        np.testing.assert_allclose([c[f"rms_e_{k}_{u}"][i] for k, u in zip(sw.COORDS, sw.UNITS)], rms, rtol=1e-12)
        np.testing.assert_allclose([c[f"max_e_{k}_{u}"][i] for k, u in zip(sw.COORDS, sw.UNITS)], mx, rtol=1e-12)
        np.testing.assert_allclose(c["max_e_att_rad"][i], mx[1:].max(), rtol=1e-12)
        np.testing.assert_allclose([c[k][i] for k in efforts], effort, rtol=1e-12)
        np.testing.assert_allclose(c["max_thrust_N"][i], tau[:, 0].max(), rtol=1e-12)
        np.testing.assert_allclose(c["max_thrust_settled_N"][i], tau[use, 0].max(), rtol=1e-12)  # the command: ideal
        np.testing.assert_allclose(c["max_lateral_m"][i], np.hypot(pos[:, 0], pos[:, 1]).max(), rtol=1e-12)
        assert not c["diverged"][i] and np.isnan(c["diverged_time_s"][i])
    assert np.all(c["n_switches"] == 2) and np.all(c["n_switches_scored"] == 2)
    adt, thr = qs.schedule_average_dwell_time([1.0, 2.0], 2.0), float(qs.adt_threshold(base.gains).threshold)
    np.testing.assert_allclose(c["schedule_adt_s"], adt, rtol=1e-12)
    np.testing.assert_allclose(c["adt_threshold_s"], thr, rtol=1e-12)
    np.testing.assert_array_equal(c["adt_ok"], adt > thr)
    # per-switch peaks and re-settle times, against the band around e* = (-m g / (D_z K1), 0, 0, 0)
    pm, cm = np.asarray(traj.plant_mode)[:-1], np.asarray(traj.controller_mode)[:-1]
    mass, k1 = np.array([1.5, 1.6, 1.7]), np.array([120.0, 150.0, 200.0])
    dev = np.abs(e - np.stack([-mass[pm] * 9.81 / (2.0 * k1[cm]), 0 * t, 0 * t, 0 * t], axis=1))
    out = np.any(dev > np.asarray(sw.DEFAULT_SETTLE_BAND), axis=1)

    def settle(w, t0):
        return 0.0 if not out[w].any() else (np.inf if out[w][-1] else t[w][out[w]].max() + config.dt - t0)

    peaks, settles = [], []
    for s, (t0, t1) in enumerate([(1.0, 2.0), (2.0, T_FINAL)]):
        w = (t >= t0) & (t < t1)
        peaks.append(np.abs(e[w]).max(axis=0))
        settles.append(settle(w, t0))
        np.testing.assert_allclose(res.arrays["switch_peak_abs_e"][0, s], peaks[-1], rtol=1e-12)
        np.testing.assert_allclose(res.arrays["switch_settle_time_s"][0, s], settles[-1], rtol=1e-9)
    assert np.isnan(res.arrays["switch_peak_abs_e"][0, 2:]).all()  # padding slots: no switch
    initial = settle(t < 1.0, 0.0)  # segment 0 counts from t = 0, transient included
    np.testing.assert_allclose(c["settle_time_initial_s"], initial, rtol=1e-9)
    np.testing.assert_allclose(c["switch_peak_e_z_m"], max(p[0] for p in peaks), rtol=1e-12)
    np.testing.assert_allclose(c["switch_peak_e_att_rad"], max(p[1:].max() for p in peaks), rtol=1e-12)
    np.testing.assert_allclose(c["settle_time_max_s"], max(settles), rtol=1e-9)
    np.testing.assert_array_equal(c["n_unsettled"], sum(np.isinf(x) for x in [initial, *settles]))


def test_chunked_equals_unchunked_and_same_seed_same_result():
    base, config = qs.paper_scenario(), _config(t_final=2.0)
    spec = sw.spec_from_dict(FULL_SPEC)
    whole = sw.run_sweep(spec, 6, 7, config, base, chunk_size=6, block_width=2, progress=False)
    chunked = sw.run_sweep(spec, 6, 7, config, base, chunk_size=4, block_width=2, progress=False)  # 2 chunks, 3 blocks
    assert (whole.summary["n_chunks"], chunked.summary["n_chunks"]) == (1, 2)
    # every variant runs through the same block of 2: bit-identical (tests/test_outputs.py for more splits)
    tree_allclose(chunked.columns, whole.columns)
    tree_allclose(chunked.arrays, whole.arrays)
    again = sw.run_sweep(spec, 6, 7, config, base, chunk_size=6, block_width=2, progress=False)
    tree_allclose(again.columns, whole.columns)  # exact
    other = sw.run_sweep(spec, 6, 8, config, base, chunk_size=6, block_width=2, progress=False)
    assert not np.allclose(other.columns["mass_1_kg"], whole.columns["mass_1_kg"])
    # a variant depends on its index only: variants 2..5 of a sweep are the same draws
    sub = sw.sample_variants(sw.resolve_spec(spec, base), base, jax.random.key(7), np.arange(2, 6))
    np.testing.assert_array_equal(np.asarray(sub.vehicle.mass[:, 0]), whole.columns["mass_1_kg"][2:])
    # a spec that differs only in its numbers (the arm's range, the airframe's mass) is the same program with other
    # arguments: nothing compiles, and the draws are its own (the same uniforms through its bounds, hand-derived)
    from tests.test_bad_inputs import compiled_programs

    wider = json.loads(json.dumps(FULL_SPEC))
    wider["params"]["vehicle.arm"] = {"dist": "uniform", "low": 0.1, "high": 0.3}
    wider["payload"]["airframe_mass"] = {"dist": "uniform", "low": 2.0, "high": 2.2}
    with compiled_programs() as names:
        new = sw.run_sweep(sw.spec_from_dict(wider), 6, 7, config, base, chunk_size=6, block_width=2, progress=False)
    assert names == []
    u = (whole.columns["vehicle.arm"] - 0.18) / 0.04
    np.testing.assert_allclose(new.columns["vehicle.arm"], 0.1 + 0.2 * u, rtol=1e-6)
    assert np.all(new.columns["mass_1_kg"] >= 2.0) and np.all(new.columns["mass_1_kg"] <= 2.2)
    for name in ("disturbance.pulse_height[3]", "controller_delay_s"):  # the distributions left as they were
        np.testing.assert_array_equal(new.columns[name], whole.columns[name])


def test_resimulate_many_rows_are_resimulate_bit_for_bit():
    base, config = qs.paper_scenario(), _config(t_final=1.0, save_every=5)
    spec = sw.spec_from_dict(FULL_SPEC)
    batch, many = sw.resimulate_many(spec, 11, [3, 0], config, base)
    for row, i in enumerate((3, 0)):
        scn, one = sw.resimulate(spec, 11, i, config, base)
        for a, b in zip(jax.tree.leaves((scn, one)), jax.tree.leaves(jax.tree.map(lambda x: x[row], (batch, many)))):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_resimulate_reproduces_the_sweeps_row_of_that_variant():
    base, config = qs.paper_scenario(), _config(t_final=2.0)
    spec = sw.spec_from_dict(FULL_SPEC)
    res = sw.run_sweep(spec, 4, 11, config, base, block_width=2, progress=False)
    for i in (0, 3):
        scn, one = sw.resimulate(spec, 11, i, dataclasses.replace(config, save_every=1), base)
        # the same draw
        np.testing.assert_array_equal(np.asarray(scn.vehicle.mass), [res.columns[f"mass_{k}_kg"][i] for k in (1, 2, 3)])
        times = np.asarray(scn.plant_schedule.switch_times)
        occurred = times <= (config.n_steps - 1) * config.dt
        np.testing.assert_array_equal(np.where(occurred, times, np.inf), res.arrays["switch_times_s"][i])
        # the same metrics (one variant against a batch of four: float64 rounding only)
        row = sw.finalize(one.metrics, scn, config, sw.resolve_spec(spec, base))
        assert list(row["columns"]) == list(res.columns)
        for k, v in row["columns"].items():
            np.testing.assert_allclose(np.asarray(v), res.columns[k][i], rtol=1e-11, atol=1e-15, err_msg=k)
        for k, v in row["arrays"].items():
            np.testing.assert_allclose(np.asarray(v), res.arrays[k][i], rtol=1e-11, atol=1e-15, err_msg=k)
        # and its trajectory is the one those metrics describe
        t, e = np.asarray(one.trajectory.t)[:-1], np.asarray(one.trajectory.error)[:-1]
        np.testing.assert_allclose(np.abs(e[t >= config.metrics_start, 0]).max(), res.columns["max_e_z_m"][i], rtol=1e-11)


def test_sampled_bodies_are_physical_and_schedules_satisfy_definition1():
    base = qs.paper_scenario()
    spec = sw.resolve_spec(sw.spec_from_dict(FULL_SPEC), base)
    batch = sw.sample_variants(spec, base, jax.random.key(3), np.arange(64))
    inertia = np.asarray(batch.vehicle.inertia)
    ixx, iyy, izz = inertia[..., 0], inertia[..., 1], inertia[..., 2]
    assert np.all(ixx <= iyy + izz + 1e-15) and np.all(iyy <= ixx + izz + 1e-15) and np.all(izz <= ixx + iyy + 1e-15)
    for i in range(64):
        times = np.asarray(batch.plant_schedule.switch_times[i])
        modes = np.asarray(batch.plant_schedule.modes[i])
        finite = times[np.isfinite(times)]
        assert finite.size >= 1 and np.all(np.diff(finite) > 0)
        assert np.all(modes[1:] != modes[:-1]) and modes[0] == 0
        # NumPy Definition 1 check of the JAX sampler
        assert qs.schedule_average_dwell_time(finite, 2.0) >= 0.5 - 1e-9
        delay = np.asarray(batch.controller_schedule.switch_times[i]) - times
        assert 0 <= delay[0] <= 0.02
    # parallel-axis theorem against the two-body closed form: I = I0 + mu d^2 (mu the reduced mass)
    fixed = sw.spec_from_dict({"payload": {"airframe_mass": 1.5, "airframe_inertia": [1e-3, 2e-3, 3e-3],
                                           "payloads": [{"mass": 0.1, "offset": [0.0, 0.0, -0.1], "phases": [2, 3]}]}})
    one = sw.sample_variants(fixed, base, jax.random.key(0), np.arange(1))
    mu, d2 = 1.5 * 0.1 / 1.6, 0.1 ** 2
    np.testing.assert_allclose(np.asarray(one.vehicle.mass[0]), [1.5, 1.6, 1.6], rtol=1e-14)
    loaded = [1e-3 + mu * d2, 2e-3 + mu * d2, 3e-3]
    np.testing.assert_allclose(np.asarray(one.vehicle.inertia[0]), [[1e-3, 2e-3, 3e-3], loaded, loaded], rtol=1e-12)


def test_absurd_variant_is_flagged_diverged_and_leaves_others_unchanged():
    base, config = qs.paper_scenario(), _config(t_final=2.0)
    masses = {"vehicle.mass": {"dist": "uniform", "low": 0.9, "high": 1.1, "relative": True}}
    # an absurd payload: every inertia 1e-4 of nominal (yaw mode D_psi / Izz far beyond what dt = 1 ms resolves)
    absurd = sw.spec_from_dict({"params": {**masses, "vehicle.inertia": {"dist": "choice", "values": [1.0, 1e-4],
                                                                          "relative": True, "shared": True}}})
    a = sw.run_sweep(absurd, 8, 1, config, base, chunk_size=8, progress=False)
    scale = a.columns["inertia_zz_1_kgm2"] / 3.38e-5
    bad = scale < 0.5
    assert 0 < bad.sum() < 8
    np.testing.assert_array_equal(a.columns["diverged"], bad)
    assert np.all(np.isfinite(a.columns["diverged_time_s"][bad]))
    # the good variants alone in a block (no diverging block-mate), through the sweep's own executable: their
    # rows bit for bit, none diverged
    from quadswitch_jax.sweep import blocks, runner

    good, width = np.flatnonzero(~bad), a.summary["block_width"]
    compiled = len(blocks.EXECUTABLES)
    exe = blocks.executable(sw.resolve_spec(absurd, base), runner.sweep_config(config), base, width, jax.local_devices())
    assert len(blocks.EXECUTABLES) == compiled  # the sweep's executable
    alone = jax.tree.map(np.asarray, exe(base, jax.random.key(1), np.resize(good, width * jax.local_device_count()).astype(np.int32)))
    alone = {k: v[:good.size] for k, v in alone["columns"].items()}
    assert not alone["diverged"].any()
    for name in a.columns:
        np.testing.assert_array_equal(alone[name], a.columns[name][good], err_msg=name)
    # the same draws by parameter name: a spec without the inertia choice draws the same masses
    plain = sw.sample_variants(sw.resolve_spec(sw.spec_from_dict({"params": masses}), base), base, jax.random.key(1),
                               np.arange(8))
    np.testing.assert_array_equal(np.asarray(plain.vehicle.mass[:, 1]), a.columns["mass_2_kg"])
    s = a.summary
    assert s["n_diverged"] == bad.sum() and s["n_variants"] == 8
    assert s["failure_rate"] == bad.sum() / 8
    ci = scipy.stats.binomtest(int(bad.sum()), 8).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(s["failure_rate_ci95"], [ci.low, ci.high], rtol=1e-12)
    # the statistics are those of the good variants alone
    ref = sw.summarize(alone)
    assert s["metrics"]["max_e_z_m"] == ref["metrics"]["max_e_z_m"]


@pytest.mark.parametrize("data, match", [
    ({"params": {"vehicle.mass": {"dist": "uniform", "low": -1.0, "high": 2.0}}}, r"vehicle\.mass.*> 0"),
    ({"params": {"vehicle.mas": {"dist": "uniform", "low": 1.0, "high": 2.0}}}, r"unknown parameter 'vehicle\.mas'"),
    ({"params": {"payloads.mass": 1.0}}, r"unknown parameter 'payloads\.mass'"),
    ({"params": {"disturbance.pulse_height[7]": 1.0}}, r"index out of range"),
    ({"params": {"vehicle.arm": {"dist": "gauss", "mean": 0.2}}}, r"dist must be one of"),
    ({"params": {"vehicle.arm": {"dist": "uniform", "low": 0.3, "high": 0.2}}}, r"low must be <= high"),
    ({"schedule": {"dwell_time": 3.0, "require_adt": True}}, r"dwell_time = 3 s does not exceed .* 6\.7597"),
    ({"schedule": {"dwell_factor": 0.9, "require_adt": True}}, r"require_adt"),
    ({"payload": {"airframe_mass": 1.5, "airframe_inertia": [1e-3, 1e-3, 2e-3],
                  "payloads": [{"mass": {"dist": "uniform", "low": -0.1, "high": 0.1}, "phases": [2]}]}}, r"payloads\[0\]\.mass"),
    ({"params": {"gains.alpha": 0.1}}, r"\(9e\)"),
    ({"sweep": {}}, r"unknown sweep spec section"),
])
def test_bad_specs_raise_before_anything_runs(data, match, tmp_path):
    with pytest.raises(ValueError, match=match):
        spec = sw.spec_from_dict(data)
        sw.run_sweep(spec, 4, 0, _config(), out=tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def test_spec_json_round_trip(tmp_path):
    data = {**FULL_SPEC,
            "params": {**FULL_SPEC["params"],
                       "vehicle.arm": {"dist": "uniform", "low": 0.9, "high": 1.1, "relative": True},
                       "disturbance.pulse_height": {"dist": "fixed", "value": [0.0, 0.0, 0.0, 1e-4]},
                       "initial.euler[1]": {"dist": "normal", "mean": 0.0, "std": 0.01, "shared": True}},
            "schedule": {**{k: v for k, v in FULL_SPEC["schedule"].items() if k != "dwell_time"}, "dwell_factor": 1.5,
                         "mean_extra_gap": 0.2, "first_mode": 2, "require_adt": False},
            "settle_band": [0.01, 0.02, 0.03, 0.04]}
    spec = sw.spec_from_dict(data)
    assert spec.payload is not None and spec.schedule is not None and len(spec.params) == 6
    assert spec.schedule.controller_delay == sw.Dist("uniform", low=0.0, high=0.02)
    back = sw.spec_from_dict(json.loads(json.dumps(sw.spec_to_dict(spec))))  # through JSON text
    assert back == spec and hash(back) == hash(spec)
    assert sw.spec_to_dict(back) == sw.spec_to_dict(spec)
    (tmp_path / "spec.json").write_text(json.dumps(sw.spec_to_dict(spec)))
    assert sw.load_spec(tmp_path / "spec.json") == spec
    resolved = sw.resolve_spec(spec, qs.paper_scenario())  # the dwell time filled in: also round-trips
    assert spec.schedule.dwell_time is None and resolved.schedule.dwell_time > 0
    assert sw.spec_from_dict(json.loads(json.dumps(sw.spec_to_dict(resolved)))) == resolved


def test_resume_skips_finished_chunks_and_refuses_a_different_sweep(tmp_path):
    base, config = _switching_base(), _config()
    spec = sw.SweepSpec()
    first = sw.run_sweep(spec, 6, 0, config, base, out=tmp_path, chunk_size=3, block_width=3, progress=False)
    assert sorted(p.name for p in (tmp_path / "chunks").iterdir()) == ["chunk_000000.npz", "chunk_000001.npz"]
    (tmp_path / "chunks" / "chunk_000001.npz").unlink()  # an interrupted sweep
    again = sw.run_sweep(spec, 6, 0, config, base, out=tmp_path, resume=True, progress=False)
    assert again.summary["variants_run"] == 3 and again.summary["variants_resumed"] == 3
    tree_allclose(again.columns, first.columns)
    with pytest.raises(ValueError, match="pass resume=True"):
        sw.run_sweep(spec, 6, 0, config, base, out=tmp_path, progress=False)
    with pytest.raises(ValueError, match="with block_width 4: it was recorded with 3"):
        sw.run_sweep(spec, 6, 0, config, base, out=tmp_path, resume=True, block_width=4, progress=False)
    with pytest.raises(ValueError, match=r"cannot resume .* seed"):
        sw.run_sweep(spec, 6, 1, config, base, out=tmp_path, resume=True, progress=False)
    compiled = []  # another size is refused from the manifest alone, before its variants are drawn and checked
    listen = lambda event, duration, **kw: compiled.append(kw.get("fun_name")) if "compil" in event else None  # noqa: E731
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        with pytest.raises(ValueError, match=r"cannot resume .* n_variants"):
            sw.run_sweep(spec, 7, 0, config, base, out=tmp_path, resume=True, progress=False)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert compiled == []
    with pytest.raises(ValueError, match=r"cannot resume .* spec"):
        sw.run_sweep(sw.spec_from_dict({"params": {"vehicle.arm": 0.25}}), 6, 0, config, base, out=tmp_path, resume=True,
                     progress=False)
    manifest = json.loads((tmp_path / sw.MANIFEST).read_text())
    manifest["versions"]["quadswitch_jax"] = "0.0.0-other"
    (tmp_path / sw.MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"cannot resume .* versions"):
        sw.run_sweep(spec, 6, 0, config, base, out=tmp_path, resume=True, progress=False)


def test_wilson_interval_and_chunk_sizing():
    # reference values of the Wilson score interval (z = 1.96)
    np.testing.assert_allclose(sw.wilson_interval(0, 10), (0.0, 0.27753), atol=1e-5)
    np.testing.assert_allclose(sw.wilson_interval(5, 10), (0.23659, 0.76341), atol=1e-5)
    # the bounds are the roots of (k/n - p)^2 = z^2 p (1 - p) / n
    k, n, z = 10, 1000, 1.959963984540054
    roots = np.sort(np.roots([1 + z * z / n, -(2 * k / n + z * z / n), (k / n) ** 2]))
    np.testing.assert_allclose(sw.wilson_interval(k, n), roots, rtol=1e-12)
    base, spec = qs.paper_scenario(), sw.spec_from_dict(sw.DEFAULT_SPEC)
    per = sw.bytes_per_variant(base, spec)
    # the block width is the platform's, halved only when the budget cannot hold it; a batch-last block of a
    # smaller sweep is its size rounded up to the quantum (its rows do not depend on the width), a vmapped one never
    assert sw.block_width_for_budget(base, spec, 4, 24 << 30, "cpu") == sw.BLOCK_WIDTH["cpu"] == 512
    assert sw.block_width_for_budget(base, spec, 4, 24 << 30, "cpu", n=100) == 128
    assert sw.block_width_for_budget(base, spec, 4, 24 << 30, "cpu", n=5000) == 512
    assert sw.block_width_for_budget(base, spec, 4, 24 << 30, "cpu", n=100, layout="vmap") == 512
    assert sw.block_width_for_budget(base, spec, 4, 24 << 30, "gpu") == 8192
    assert sw.block_width_for_budget(base, spec, 4, 64 * per, "cpu") == 16  # 256 -> 16: 4 x 16 x per fits
    assert sw.chunk_size_for_budget(base, spec, 4, 64 * per, "cpu") == 64 and sw.chunk_size_for_budget(base, spec, 4, 1, "cpu") == 4
    # the estimate's hand-counted carry (state and sweep metrics) is at least the real one
    from quadswitch_jax.sim.rollout import initial_state
    from quadswitch_jax.sweep.runner import _floats_in

    config = qs.paper_config()
    carry = jax.eval_shape(lambda s: (initial_state(s, config), sw.SWEEP.init(s, config)), base)
    k = np.shape(base.plant_schedule.switch_times)[-1]
    itemsize = np.asarray(base.vehicle.mass).dtype.itemsize
    assert per >= itemsize * (32 * (_floats_in(base) + _floats_in(carry)) + 64 + 8 * k)


def test_cli_writes_metrics_summary_plots_and_refuses_bad_resume(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"params": {"vehicle.mass": {"dist": "uniform", "low": 0.9, "high": 1.1, "relative": True}},
                                "schedule": {"dwell_factor": 1.1, "require_adt": True}}))
    out = tmp_path / "mc"
    cmd = [sys.executable, "-m", "quadswitch_jax", "sweep", "--n", "4", "--seed", "3", "--spec", str(spec), "--out", str(out),
           "--t-final", "2", "--transient", "1", "--chunk-size", "2", "--worst", "1"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "variants/s" in proc.stderr  # the progress bar
    s = json.loads((out / "summary.json").read_text())
    for key in ("n_variants", "n_diverged", "failure_rate", "failure_rate_ci95", "metrics", "wall_time_s", "variants_per_s",
                "provenance", "chunk_size"):
        assert key in s
    assert s["n_variants"] == 4 and s["provenance"]["seed"] == 3
    from tests.test_cli_io import PROVENANCE_KEYS

    assert set(s["provenance"]) >= PROVENANCE_KEYS and s["provenance"]["command"][:2] == ["quadswitch", "sweep"]
    devices = len(s["devices"])
    assert devices == len(os.sched_getaffinity(0))  # the CLI uses every usable core by default
    # one block per device, 4 variants rounded up to the width quantum
    assert (s["chunk_size_requested"], s["block_width"], s["chunk_size"]) == (2, 64, 64 * devices)
    assert s["block_layout"] == "batch_last" and s["block_width_source"] == "the sweep's size"
    assert "--chunk-size 2 rounded up to a multiple of block width 64" in proc.stdout
    assert s["provenance"]["spec"]["schedule"]["dwell_time"] > 6.7597 and s["provenance"]["dtype"] == "float32"
    assert set(s["metrics"]["max_e_z_m"]) >= {"q05", "q50", "q95", "q99"}
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 5 and rows[0].startswith("variant,rms_e_z_m")
    z = np.load(out / "metrics.npz")
    assert z["max_e_z_m"].shape == (4,) and z["switch_peak_abs_e"].shape == (4, 8, 4)
    header, *body = [r.split(",") for r in rows]
    for j, name in enumerate(header):  # the CSV reads back to the npz values exactly (nan and inf included)
        np.testing.assert_array_equal(np.array([float(r[j]) for r in body]).astype(z[name].dtype), z[name], err_msg=name)
    for name in ("hist_metrics.png", "error_vs_mass.png", f"worst_1_variant{s['worst_variants'][0]}_errors.png"):
        img = matplotlib.image.imread(out / name)
        assert img.shape[0] > 200 and img[..., :3].std() > 0.05  # a real, non-blank figure
    seed_at = cmd.index("--seed") + 1
    other_seed = cmd[:seed_at] + ["1"] + cmd[seed_at + 1:]
    # refused before any work: in this process (float64 here, so the recorded dtype differs as well; the
    # message lists each recorded field that differs, the seed among them)
    code, err = cli_in_process(*other_seed[3:], "--resume")
    assert code == 2 and "cannot resume" in err and "seed: recorded 3 vs asked 1" in err, err


def test_transient_window_longer_than_run_is_refused():
    import quadswitch_jax as qs
    from quadswitch_jax import sweep as sw

    with pytest.raises(ValueError, match="transient window"):
        sw.validate_spec(sw.spec_from_dict(sw.DEFAULT_SPEC), qs.paper_scenario(), qs.paper_config(t_final=3.0))


def test_batch_last_blocks_agree_with_vmapped_blocks_and_the_layout_is_part_of_the_identity(tmp_path):
    """The full spec (per-variant indexed draws, payload bodies, random schedules with a controller delay) under
    realistic sensors and rotors: batch-last blocks (the CPU default) and vmapped blocks give the same rows to
    float64 rounding (their sums are fused differently; the payload bodies' too, as the sampler's width differs),
    the same direct draws exactly; a sweep recorded with one layout
    is not resumed with the other."""
    base, config = qs.paper_scenario(), _config(t_final=1.0, metrics_start=0.5, sensors="noisy", actuation="rotors")
    spec = sw.spec_from_dict(FULL_SPEC)
    fast = sw.run_sweep(spec, 8, 5, config, base, out=tmp_path / "bl", progress=False)
    slow = sw.run_sweep(spec, 8, 5, config, base, progress=False, layout="vmap")
    assert (fast.summary["block_layout"], slow.summary["block_layout"]) == ("batch_last", "vmap")
    assert fast.summary["block_width"] == 64 and fast.summary["block_width_source"] == "the sweep's size"
    assert fast.columns["saturation_fraction"].max() > 0 and fast.columns["n_switches"].max() > 0  # the realism acts
    for k in slow.columns:
        if k.startswith(("vehicle.", "disturbance.", "initial.", "gains.", "n_switches")):  # drawn, not computed
            np.testing.assert_array_equal(fast.columns[k], slow.columns[k], err_msg=k)
        else:
            np.testing.assert_allclose(fast.columns[k], slow.columns[k], rtol=1e-9, atol=1e-12, err_msg=k)
    for k in slow.arrays:
        np.testing.assert_allclose(fast.arrays[k], slow.arrays[k], rtol=1e-9, atol=1e-12, err_msg=k)
    with pytest.raises(ValueError, match="block_layout"):
        sw.run_sweep(spec, 8, 5, config, base, out=tmp_path / "bl", resume=True, progress=False, layout="vmap")
    with pytest.raises(ValueError, match="layout must be one of"):
        sw.run_sweep(spec, 8, 5, config, base, progress=False, layout="soa")
