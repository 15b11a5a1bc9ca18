import contextlib
import io as io_module
import json
import os
import subprocess
import sys

import matplotlib.image
import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax.sim import scenario_files
from tests.conftest import tree_allclose


PROVENANCE_KEYS = {"command", "quadswitch_jax", "jax", "numpy", "python", "platform", "backend", "devices", "dtype"}
"""The one provenance record (``sim.provenance.provenance``) every command writes."""


def _cli(*args, cwd=None):
    """The CLI in a fresh process (float32 by default, as a user runs it)."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    return subprocess.run([sys.executable, "-m", "quadswitch_jax", *args], capture_output=True, text=True, cwd=cwd, env=env,
                          timeout=300)


def cli_run(*args) -> tuple[int, str, str]:
    """(exit status, stdout, stderr) of the CLI run in this process (this process's precision: float64 in the
    suite unless the run asks otherwise), without the cost of a new interpreter and JAX import: for every run
    whose process boundary is not what is tested. The backend already exists (conftest), so the CLI's
    --host-devices cannot split this process's CPU."""
    from quadswitch_jax.cli import main

    out, err = io_module.StringIO(), io_module.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = main(list(args))
        except SystemExit as exc:  # argparse's own errors
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def cli_in_process(*args) -> tuple[int, str]:
    """(exit status, stderr) of :func:`cli_run`."""
    code, _, err = cli_run(*args)
    return code, err


def test_simulate_cli_writes_figures_trajectory_and_summary(tmp_path):
    out = tmp_path / "run"
    proc = _cli("simulate", "--t-final", "12", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    for key in ["adt_threshold_s", "schedule_adt_s", "adt_satisfied", "t_final_s", "dt_s", "steps", "rms_error",
                "max_abs_error", "final_gains", "wall_time_s", "compile_time_s", "lateral_drift", "provenance"]:
        assert key in s
    assert s["steps"] == 12000 and s["dt_s"] == 1e-3 and s["provenance"]["dtype"] == "float32"
    assert abs(s["adt_threshold_s"] - 6.7597) < 1e-3 and s["adt_satisfied"] is True
    assert set(s["rms_error"]) == {"z_m", "phi_deg", "theta_deg", "psi_deg"}
    assert 0.03 < s["rms_error"]["z_m"] < 0.08  # the PD gravity offset (5-6 cm)
    assert set(s["final_gains"]) == {"subsystem_1", "subsystem_2", "subsystem_3"}
    assert s["provenance"]["scenario"]["plant_schedule"]["subsystems"] == [1, 2, 3, 2, 1]
    assert s["provenance"]["command"] == ["quadswitch", "simulate", "--t-final", "12", "--out", str(out)]
    assert set(s["provenance"]) >= PROVENANCE_KEYS and s["provenance"]["devices"] >= 1
    for name in ["fig3_switching.png", "fig4_disturbance.png", "fig5_tracking_errors.png", "fig6_gains_subsystem1.png",
                 "fig7_gains_subsystem2.png", "fig8_gains_subsystem3.png"]:
        img = matplotlib.image.imread(out / name)
        assert img.shape[0] > 200 and img.shape[1] > 500 and img[..., :3].std() > 0.05  # a real, non-blank plot
    traj = np.load(out / "trajectory.npz")
    assert traj["t"].shape == (1201,) and traj["theta_hat"].shape == (1201, 3, 4)
    assert set(np.unique(traj["plant_subsystem"]).tolist()) == {1, 2, 3}


def test_simulate_cli_overrides_and_gains_roundtrip(tmp_path):
    gains_file = tmp_path / "gains.json"
    base = qs.paper_scenario()
    scenario_files.save_gains(gains_file, base.gains)
    loaded = scenario_files.load_gains(gains_file, base.gains)
    tree_allclose(loaded, base.gains)
    scen_file = tmp_path / "scen.json"
    scen_file.write_text(json.dumps({"gains": {"boundary_layer": 0.05},
                                     "plant_schedule": {"switch_times": [1.0], "subsystems": [1, 3]}}))
    out = tmp_path / "run"
    proc = _cli("simulate", "--t-final", "2", "--x64", "--scenario", str(scen_file), "--gains", str(gains_file),
                "--no-plots", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["provenance"]["dtype"] == "float64"
    # --gains comes after --scenario: the file's boundary layer (0.1) wins over the scenario's 0.05
    assert s["provenance"]["scenario"]["gains"]["boundary_layer"] == 0.1
    assert s["provenance"]["scenario"]["controller_schedule"] == {"switch_times": [1.0], "subsystems": [1, 3]}
    assert s["schedule_adt_s"] is None  # one switch: no interval holds more than N0 = 2


@pytest.mark.parametrize(
    "payload, match",
    [({"vehicle": {"mass": [1.5, -1.0, 1.7]}}, "vehicle.mass"),
     ({"gains": {"kp": 1.0}}, "unknown parameter gains.kp"),
     ({"wind": {}}, "unknown scenario section"),
     ({"config": {"dt": 0}}, "dt")],
)
def test_simulate_cli_bad_input_clear_error(tmp_path, payload, match):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(payload))
    code, stderr = cli_in_process("simulate", "--scenario", str(f), "--out", str(tmp_path / "o"), "--no-plots")
    assert code == 2
    assert match in stderr and "Traceback" not in stderr
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_scenario_dict_roundtrip():
    scn, cfg = qs.paper_scenario(), qs.paper_config()
    d = json.loads(json.dumps(scenario_files.scenario_to_dict(scn, cfg)))
    back, cfg2 = scenario_files.apply_overrides(qs.paper_scenario(0.5), qs.paper_config(dt=0.002), d)
    tree_allclose(back, scn)
    assert cfg2 == cfg


def test_override_broadcasts_scalars():
    scn, _ = scenario_files.apply_overrides(qs.paper_scenario(), qs.paper_config(), {"gains": {"alpha": 0.7}})
    assert scn.gains.alpha.shape == (3, 4) and np.all(np.asarray(scn.gains.alpha) == 0.7)


def test_short_run_reports_empty_metrics_as_null_with_a_warning(tmp_path):
    out = tmp_path / "short"
    proc = _cli("simulate", "--t-final", "1", "--no-plots", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "transient window" in proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["rms_error"]["z_m"] is None and s["max_abs_error"]["psi_deg"] is None
