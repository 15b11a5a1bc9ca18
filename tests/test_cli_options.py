"""The model options on the command line: simulate with every realism option, a sweep comparing
controllers on the same variants, and bad options refused with exit status 2 before anything runs.

Run in this process (float64 here; the process boundary is not what these tests check): 1 vs 2 host
devices on the command line is tests/test_outputs.py's kill -9 test, at the API tests/test_shards.py's."""

import json

import numpy as np
import pytest

from tests.test_cli_io import cli_in_process


def test_simulate_with_every_model_option(tmp_path):
    """Every model option at once, the lateral loop asked both by a scenario file and by --lateral."""
    lat = tmp_path / "lat.json"
    lat.write_text(json.dumps({"config": {"lateral": True}}))
    out = tmp_path / "run"
    # pid ignores --accel-delay: said, not silent (a UserWarning: on stderr in a user's process, recorded here)
    with pytest.warns(UserWarning, match="the pid controller does not feed back the measured q''"):
        code, err = cli_in_process("simulate", "--t-final", "3", "--scenario", str(lat), "--controller", "pid", "--plant",
                                   "rigid_body", "--actuation", "rotors", "--sensors", "realistic", "--accel-delay", "2",
                                   "--lateral", "--control-rate", "500", "--integrator", "rk4", "--out", str(out))
    assert code == 0, err
    s = json.loads((out / "summary.json").read_text())
    cfg = s["provenance"]["scenario"]["config"]
    assert (cfg["controller"], cfg["plant"], cfg["actuation"], cfg["sensors"], cfg["accel_delay"], cfg["lateral"]) == \
        ("pid", "rigid_body", "rotors", "noisy", 2, True)
    assert s["lateral_loop"] is True
    assert cfg["dt"] == 2e-3 and cfg["substeps"] == 2 and s["steps"] == 1500 and cfg["integrator"] == "rk4"
    np.testing.assert_allclose(s["provenance"]["scenario"]["sensor"]["accel_noise_std"], [0.05] * 4, rtol=1e-6)
    assert s["final_gains"] is None and s["controller"] == "pid"  # a baseline has no adaptive gains
    traj = np.load(out / "trajectory.npz")
    assert "theta_hat" not in traj and traj["rotor_thrust"].shape == (traj["t"].shape[0], 4)
    f = traj["rotor_thrust"]
    assert f.min() >= 0.0 and f.max() <= 10.0 and f.std(axis=0).min() > 0.01  # the rotor model was flown
    assert (out / "fig5_tracking_errors.png").exists() and not (out / "fig6_gains_subsystem1.png").exists()


def test_sweep_compares_controllers_on_the_same_variants(tmp_path):
    out = tmp_path / "cmp"
    code, err = cli_in_process("sweep", "--n", "8", "--t-final", "6", "--controller", "switched_adaptive,pd", "--no-plots",
                               "--no-progress", "--block-width", "8", "--out", str(out))  # one block of the 8, not 256
    assert code == 0, err
    rows = json.loads((out / "comparison.json").read_text())
    assert [r["controller"] for r in rows] == ["switched_adaptive", "pd"]
    table = (out / "comparison.md").read_text()
    assert "| switched_adaptive |" in table and "| pd |" in table
    a, b = np.load(out / "switched_adaptive" / "metrics.npz"), np.load(out / "pd" / "metrics.npz")
    np.testing.assert_array_equal(a["mass_3_kg"], b["mass_3_kg"])  # paired: the same payload variants
    # the PD's model knows gravity: its height error is far below the paper law's gravity offset
    assert np.median(b["rms_e_z_m"]) < 0.5 * np.median(a["rms_e_z_m"])
    summary = json.loads((out / "pd" / "summary.json").read_text())
    assert summary["n_variants"] == 8 and summary["provenance"]["config"]["controller"] == "pd"
    # comparison.json's keys name the units of its numbers (the table's cm and deg, not the sweep's m, rad)
    assert rows[1]["rms_e_z_cm_q50"] == pytest.approx(100 * summary["metrics"]["rms_e_z_m"]["q50"], rel=1e-12)
    assert rows[1]["max_e_att_deg_q99"] == pytest.approx(np.degrees(summary["metrics"]["max_e_att_rad"]["q99"]), rel=1e-12)
    assert not any(k.startswith("rms_e_z_m") for k in rows[1])


def test_bad_model_options_exit_2_with_a_named_error(tmp_path):
    sensor_file = tmp_path / "sensor.json"
    sensor_file.write_text(json.dumps({"sensor": {"accel_noise_std": 0.3}}))
    cases = [
        (("simulate", "--sensors", "realistic", "--scenario", str(sensor_file)), "--sensors realistic replaces"),
        (("simulate", "--scenario", str(sensor_file)), "SimConfig.sensors='ideal' would ignore"),
        (("sweep", "--n", "4", "--controller", "switched_adaptive,lqr"), "--controller: unknown controller"),
        (("simulate", "--control-rate", "300"), "--control-rate 300 Hz"),
        (("simulate", "--accel-delay", "-1"), "SimConfig.accel_delay"),
        (("tune", "--steps", "1", "--controller", "pd", "--leaves", "k1"), "tuned leaves must be a non-empty set of distinct names from ('kp', 'kd', 'ki')"),
        (("sweep", "--n", "4", "--worst=--"), "--worst=--: an option's value cannot be '--'"),  # argparse passed it on as []
    ]
    for args, match in cases:
        code, stderr = cli_in_process(*args, "--out", str(tmp_path / "o"), "--no-plots")
        assert code == 2, (args, stderr)
        assert match in stderr and "Traceback" not in stderr
        assert not (tmp_path / "o" / "summary.json").exists()


def test_no_lateral_turns_off_a_scenario_files_outer_loop(tmp_path):
    """A scenario file asking for the lateral loop (honoured with --lateral: the every-option test above),
    turned off by --no-lateral."""
    f = tmp_path / "lat.json"
    f.write_text(json.dumps({"config": {"lateral": True}}))
    o = tmp_path / "no-lateral"
    code, err = cli_in_process("simulate", "--t-final", "1", "--scenario", str(f), "--no-lateral", "--no-plots", "--out", str(o))
    assert code == 0, err
    s = json.loads((o / "summary.json").read_text())
    assert s["lateral_loop"] is False and s["provenance"]["scenario"]["config"]["lateral"] is False
