"""A new controller (its own gains group and state) and a new plant, each one module plus one registry line
(tests/toy_controller.py, tests/toy_plant.py; registered here through the public registries only), accepted
by simulate, sweep, tune and analyze, checked against hand-derived values."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax.controllers import CONTROLLERS
from quadswitch_jax.plants import PLANTS, RigidBody
from quadswitch_jax.plants.paper import plant_rhs
from quadswitch_jax.sim.params import parameter_group, with_controller_group, with_parameter_group
from tests import toy_controller, toy_plant
from tests.test_cli_io import cli_run


@pytest.fixture(scope="module", autouse=True)
def registered():
    CONTROLLERS.register("toy", toy_controller.TOY)  # the one registry line of each
    PLANTS.register("toy_drag", toy_plant.PLANT)
    yield
    CONTROLLERS.unregister("toy")
    PLANTS.unregister("toy_drag")


def unknown_payload(phase: int):
    """The plant held in payload phase ``phase`` (0-based) while the controller believes phase 1 throughout, no
    disturbance, starting level at its reference, which is held at z_d = 2 m."""
    from quadswitch_jax.sim import scenario_files

    paper = qs.paper_scenario()
    scn = scenario_files.apply_overrides(paper, qs.paper_config(), {
        "disturbance": {"sine_amplitude": [0, 0, 0, 0], "pulse_height": [0, 0, 0, 0]},
        "initial": {"position": [0.0, 0.0, 2.0], "euler": [0.0, 0.0, 0.0]}, "reference": {"amplitude": [0, 0, 0, 0]},
        "plant_schedule": {"switch_times": [], "subsystems": [phase + 1]},
        "controller_schedule": {"switch_times": [], "subsystems": [1]}})[0]
    return with_controller_group(scn, "toy")


def test_the_drag_plant_adds_minus_c_v_over_m():
    body = RigidBody(*map(jnp.asarray, (1.6, 0.011, 0.010, 1.27e-4, 0.2, 9.81)))
    state = qs.PlantState(jnp.zeros(3), jnp.asarray([0.05, -0.02, 0.1]), jnp.asarray([0.3, -0.4, 1.0]), jnp.asarray([0.1, 0.2, 0.3]))
    tau, d = jnp.asarray([16.0, 0.01, -0.02, 0.001]), jnp.zeros(4)
    toy, paper = toy_plant.PLANT.rhs(state, tau, body, d), plant_rhs(state, tau, body, d)
    np.testing.assert_allclose(toy.velocity - paper.velocity, -toy_plant.DRAG / 1.6 * state.velocity, rtol=1e-12)
    np.testing.assert_allclose(toy.euler_rates, paper.euler_rates, rtol=0)
    accel = toy_plant.PLANT.actuated_acceleration(state, tau, body, d)
    np.testing.assert_allclose(accel[0], toy.velocity[2], rtol=1e-12)  # the measured z'' is the plant's


def test_simulate_reaches_the_hand_derived_hover_of_a_heavier_phase():
    """The plant in phase 3 (m_3 > m_1), the controller in phase 1: the integral must supply the weight the
    feed-forward misses, Ki I = -g (m_3 / m_1 - 1), with e_z -> 0 (the integral's equilibrium; no drag at rest)."""
    scn = unknown_payload(2)
    config = qs.paper_config(t_final=100.0, controller="toy", plant="toy_drag", metrics_start=90.0)  # slow pole -Ki/Kp
    result = qs.simulate(scn, config)
    m = scn.vehicle.mass
    want = -9.81 * (float(m[2]) / float(m[0]) - 1.0) / 20.0
    assert not bool(result.metrics.diverged)
    np.testing.assert_allclose(float(result.final.controller.integral_z), want, rtol=1e-4)
    assert abs(float(result.final.plant.position[2]) - 2.0) < 1e-5
    # the group is really read: a lower Ki holds the same weight with a proportionally larger integral
    slow = with_parameter_group(scn, "toy", toy_controller.ToyGains(ki=jnp.asarray(10.0)))
    np.testing.assert_allclose(float(qs.simulate(slow, config).final.controller.integral_z), 2 * want, rtol=1e-3)


def test_every_command_accepts_the_toy_controller_and_plant(tmp_path):
    scenario_file = tmp_path / "scenario.json"
    scenario_file.write_text(json.dumps({"toy": {"kp": [90.0, 100.0, 100.0, 100.0]}}))
    opts = ["--controller", "toy", "--plant", "toy_drag"]
    code, _, err = cli_run("simulate", *opts, "--scenario", str(scenario_file), "--t-final", "2", "--no-plots",
                           "--out", str(tmp_path / "sim"))
    assert code == 0, err
    s = json.loads((tmp_path / "sim" / "summary.json").read_text())
    assert s["controller"] == "toy" and s["provenance"]["scenario"]["toy"]["kp"] == [90.0, 100.0, 100.0, 100.0]
    assert s["provenance"]["scenario"]["config"]["plant"] == "toy_drag" and not s["diverged"]

    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"params": {"toy.kp[0]": {"dist": "uniform", "low": 80.0, "high": 120.0}}}))
    code, _, err = cli_run("sweep", "--n", "6", *opts, "--spec", str(spec), "--t-final", "3", "--transient", "1",
                           "--worst", "0", "--no-plots", "--no-progress", "--out", str(tmp_path / "mc"))
    assert code == 0, err
    cols = np.load(tmp_path / "mc" / "metrics.npz")
    assert np.all((cols["toy.kp[0]"] >= 80.0) & (cols["toy.kp[0]"] <= 120.0)) and np.unique(cols["toy.kp[0]"]).size == 6
    assert not cols["diverged"].any()
    # the controller reads the sampled gain: only kp_z varies, and with it each variant's height error (a stiffer
    # z loop tracks the moving reference more closely: the RMS e_z falls as kp_z rises)
    order = np.argsort(cols["toy.kp[0]"])
    assert np.all(np.diff(cols["rms_e_z_m"][order]) < 0), cols["rms_e_z_m"][order]

    code, _, err = cli_run("tune", *opts, "--t-final", "3", "--dt", "2e-3", "--transient", "0.5", "--steps", "2",
                           "--n-train", "4", "--n-val", "2", "--n-test", "0", "--n-early", "0", "--batch-size", "2",
                           "--eval-every", "1",
                           "--margin", "0", "--noise-headroom", "0", "--verdict-realism", "off", "--no-plots",
                           "--no-step-check", "--quiet", "--out", str(tmp_path / "tune"))
    assert code == 0, err
    gains = json.loads((tmp_path / "tune" / "tuned_gains.json").read_text())
    assert gains["controller"] == "toy" and set(gains["toy"]) == {"kp", "kd", "ki"}
    assert gains["tune"]["leaves"] == ["kp", "kd"]
    history = json.loads((tmp_path / "tune" / "history.json").read_text())["history"]
    assert all(r["grad_norm"] > 0 for r in history if "grad_norm" in r) and any("grad_norm" in r for r in history)
    hand = tmp_path / "hand.json"  # a gains file of the toy's group, as the tuner writes one, with distinct values
    hand.write_text(json.dumps({"controller": "toy", "toy": {"kp": [70.0, 90.0, 95.0, 99.0], "ki": 12.5}}))
    for name, path in (("tuned", tmp_path / "tune" / "tuned_gains.json"), ("hand", hand)):
        code, _, err = cli_run("simulate", *opts, "--gains", str(path), "--t-final", "2", "--no-plots",
                               "--out", str(tmp_path / name))
        assert code == 0, err
        read = json.loads((tmp_path / name / "summary.json").read_text())["provenance"]["scenario"]["toy"]
        want = gains["toy"] if name == "tuned" else {"kp": [70.0, 90.0, 95.0, 99.0], "kd": [40.0] * 4, "ki": 12.5}
        for leaf in ("kp", "kd", "ki"):
            np.testing.assert_allclose(read[leaf], want[leaf], rtol=1e-12)
    code, _, err = cli_run("tune", *opts, "--leaves", "k1", "--out", str(tmp_path / "bad"))
    assert code == 2 and "('kp', 'kd', 'ki')" in err and not (tmp_path / "bad").exists()

    code, _, err = cli_run("analyze", *opts, "--no-plots", "--out", str(tmp_path / "an"))
    assert code == 0, err
    report = json.loads((tmp_path / "an" / "report.json").read_text())
    assert [p["phase"] for p in report["phases"]] == [1, 2, 3]
    masses = qs.paper_scenario().vehicle.mass
    for k, phase in enumerate(report["phases"]):
        assert phase["spectral_radius"] < 1 and phase["edge"]["dt_edge"] > 1e-3
        # hand-derived: z'' = u - c z' / m with u = -Kp e - Kd e' - Ki int e gives s^3 + (Kd + c/m) s^2 + Kp s + Ki,
        # whose slowest root (about -Ki / Kp) is the loop's slowest mode (the attitudes': s^2 + Kd s + Kp)
        roots = np.roots([1.0, 40.0 + toy_plant.DRAG / float(masses[k]), 100.0, 20.0])
        slowest = roots[np.argmin(np.abs(roots))].real
        np.testing.assert_allclose(phase["slowest"]["s"][0], slowest, rtol=1e-3)


def test_the_group_is_validated_and_refused_where_unknown():
    scn = with_controller_group(qs.paper_scenario(), "toy")
    config = qs.paper_config(t_final=1.0, controller="toy")
    bad = with_parameter_group(scn, "toy", toy_controller.ToyGains(kd=-jnp.ones(4)))
    with pytest.raises(ValueError, match=r"toy\.kd"):
        qs.simulate(bad, config)
    assert parameter_group(qs.paper_scenario(), "toy").ki == 20.0  # absent: the type's defaults
    with pytest.raises(ValueError, match="unknown parameter group 'nope'"):
        parameter_group(scn, "nope")
    stray = qs.sim.params.dataclasses.replace(scn, custom={"nope": toy_controller.ToyGains()})
    with pytest.raises(ValueError, match=r"scenario.custom\['nope'\]"):
        qs.validate(stray, config)


def test_continuous_timing_runs_the_toys_rates_and_needs_them():
    """``SimConfig.timing = "continuous"`` evaluates ``Controller.rates`` in every RK4 stage: the toy's agrees with
    its zero-order hold at a 10x finer step (both approach the continuous-time loop); a record without rates is
    refused naming why."""
    scn = unknown_payload(2)
    cont = qs.simulate(scn, qs.paper_config(t_final=3.0, controller="toy", timing="continuous", integrator="rk4"))
    held = qs.simulate(scn, qs.paper_config(t_final=3.0, dt=1e-4, controller="toy"))
    np.testing.assert_allclose(float(cont.final.controller.integral_z), float(held.final.controller.integral_z), rtol=2e-3)
    np.testing.assert_allclose(np.asarray(cont.final.plant.velocity), np.asarray(held.final.plant.velocity), atol=1e-4)
    CONTROLLERS.register("toy_held", toy_controller.TOY._replace(name="toy_held", rates=None))
    try:
        with pytest.raises(ValueError, match=r"timing='continuous' supports only controller in \('switched_adaptive', "
                                             r"'single_mode_adaptive', 'toy'\) \(the controllers whose record gives"):
            qs.validate(scn, qs.paper_config(t_final=1.0, controller="toy_held", timing="continuous"))
    finally:
        CONTROLLERS.unregister("toy_held")


def test_a_group_is_checked_even_when_another_controller_runs_and_the_tuner_needs_it_in_base():
    """An unread group must still hold valid values (as the baselines' does); the tuner's replacement needs
    the group in the base scenario's tree and says so."""
    from quadswitch_jax.tune.reparam import to_unconstrained, with_tuned

    bad = with_parameter_group(qs.paper_scenario(), "toy", toy_controller.ToyGains(kd=-jnp.ones(4)))
    with pytest.raises(ValueError, match=r"toy\.kd"):
        qs.validate(bad, qs.paper_config(t_final=1.0))  # the paper's controller, the toy's group invalid
    paper = qs.paper_scenario()
    params = to_unconstrained(toy_controller.ToyGains(), ("kp",))
    with pytest.raises(ValueError, match="does not hold the 'toy' group"):
        with_tuned(params, paper, paper, "toy")
    held = with_controller_group(paper, "toy")
    variants, tuned = with_tuned(params, held, held, "toy")
    np.testing.assert_allclose(np.asarray(parameter_group(variants, "toy").kp), 100.0, rtol=1e-12)  # exp(log 100)
