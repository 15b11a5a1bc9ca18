"""The design analysis (quadswitch_jax.analysis, docs/analysis.md): the one-step Jacobian against central
differences of the step, the PD's modes against the hand-derived sampled double integrator, the
differentiable spectral radius, the stability warning on a known divergence, the predicted edge
against simulation from a settled hover, the report and its command. Float64 (conftest)."""

import argparse
import dataclasses
import json
import math
import warnings

import jax
import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax import analysis as an
from quadswitch_jax.cli import analyze as command
from quadswitch_jax.analysis import jacobian as jac
from tests.test_cli_io import cli_in_process

warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)


@pytest.fixture(scope="module")
def paper():
    return qs.paper_scenario()


def _central_differences(trim, config, dt, rel=1e-6):
    v0 = np.asarray(jac.flat_state(trim.state), np.float64)
    out = np.zeros((v0.size, v0.size))
    for i in range(v0.size):
        h = rel * max(1.0, abs(v0[i]))
        up, down = v0.copy(), v0.copy()
        up[i] += h
        down[i] -= h
        out[:, i] = (jac.full_step(trim, config, dt, up) - jac.full_step(trim, config, dt, down)) / (2 * h)
    return out


@pytest.mark.parametrize("options", [
    {},  # the paper's loop: switched adaptive law, (A1), ideal actuation, q'' of the previous step
    {"actuation": "rotors", "accel_delay": 1},  # state leaves the default loop does not have
])
def test_jacobian_matches_central_differences(paper, options):
    config = qs.paper_config(**options)
    lin = an.linearize(paper, config, 1, include_adaptive=True)
    full = jac.full_jacobian(lin.trim, config, config.dt)
    fd = _central_differences(lin.trim, config, config.dt)
    scale = np.abs(full).max()
    np.testing.assert_allclose(full, fd, rtol=1e-6, atol=1e-8 * scale)
    np.testing.assert_array_equal(lin.jacobian, full[np.ix_(lin.layout.kept, lin.layout.kept)])
    np.testing.assert_array_equal(jac.host_flat_state(lin.trim.state), np.asarray(jac.flat_state(lin.trim.state)))
    # the kept state: no x, y (no outer loop), the moving adaptive gains of subsystem 2 only
    assert "x" not in lin.labels and "y_dot" not in lin.labels
    assert {"theta_hat0[2]", "theta_hat3[2]", "zeta[2]", "gamma[1]", "gamma[3]"} <= set(lin.labels)
    assert not {"theta_hat0[1]", "zeta[1]", "gamma[2]"} & set(lin.labels)
    assert ("f1" in lin.labels) == (config.actuation == "rotors")
    assert ("psi_ddot_delay1" in lin.labels) == (config.accel_delay == 1)


def test_the_warnings_quick_jacobian_is_the_analysis_one_in_float64(paper):
    """The stability warning's Jacobian program (XLA level 0, float64) against level 3's (XLA's default) with
    rotors and a controller delay, at dt across the phase-1 edge (6.5-6.8 ms); and the warning computes in
    float64 from a float32 scenario (its edge that of the float64 analysis)."""
    config = qs.paper_config(actuation="rotors", accel_delay=1)
    lin = an.linearize(paper, config, 0)
    # level 3 named here: the suite compiles at level 0 (conftest.LEVEL_ENV), which would make the reference the same program
    level3 = jax.jit(jax.jacfwd(jac.flat_step), static_argnames=("config",),
                     compiler_options={"xla_backend_optimization_level": 3})
    for dt in (1e-3, 6.5e-3, 6.8e-3, 2e-2):
        quick = jac.full_jacobian(lin.trim, config, dt, program=jac.jacobian_quick)
        full = jac.full_jacobian(lin.trim, config, dt, program=level3)
        np.testing.assert_allclose(quick, full, rtol=1e-12, atol=1e-12 * np.abs(full).max())
        assert (jac.radius_function(lin.trim, config, lin.layout, program=jac.jacobian_quick)(dt)
                == pytest.approx(jac.radius_function(lin.trim, config, lin.layout, program=level3)(dt), rel=1e-12))
    edge = an.stability_edge(paper, config, 0, rtol=1e-3)  # float64, the analysis' own program, the warning's tolerance
    dt = 0.8 * edge.dt_edge * 1.01  # within 20 % of the edge
    near = qs.paper_config(dt=dt, t_final=1000 * dt, actuation="rotors", accel_delay=1)
    with jax.enable_x64(False):  # a float32 process (the suite runs with float64 on): the warning turns it on
        message = an.stability_warning(qs.as_dtype(paper, np.float32), near)
    assert message is not None and f"({edge.dt_edge * 1e3:.4g} ms;" in message and "phase 1" in message


def _pd_matrix(kp, kd, dt):
    """The ZOH'd double integrator e'' = u, u_k = -Kp e_k - Kd e'_k held over [t_k, t_k + dt]:
    x_{k+1} = [[1, dt], [0, 1]] x_k + [dt^2 / 2, dt] u_k (exact; RK2 integrates it exactly too)."""
    a = np.array([[1.0, dt], [0.0, 1.0]])
    b = np.array([[dt * dt / 2.0], [dt]])
    return a - b @ np.array([[kp, kd]])


@pytest.mark.parametrize("dt", [1e-3, 1e-2, 1.9e-2])
def test_pd_modes_match_the_sampled_double_integrator(paper, dt):
    # phase 1 is the PD's nominal body, so inverse dynamics makes every axis e'' = v exactly; the
    # measured q'' (not read by the PD) adds four deadbeat registers, x and y are left out
    config = qs.paper_config(controller="pd")
    lin = an.linearize(paper, config, 0, dt=dt)
    assert lin.labels[:8] == ("z", "phi", "theta", "psi", "z_dot", "phi_dot", "theta_dot", "psi_dot")
    b = paper.baseline
    expected = []
    for i in range(4):
        expected += list(np.linalg.eigvals(_pd_matrix(float(b.kp[i]), float(b.kd[i]), dt)))
    expected = np.sort_complex(np.array(expected + [0.0] * 4, complex))
    got = np.sort_complex(np.linalg.eigvals(lin.jacobian))
    np.testing.assert_allclose(got, expected, atol=1e-9)
    np.testing.assert_allclose(lin.defect, 0.0, atol=1e-12)  # the PD's registry e* = 0 on its nominal body
    mode_list = an.modes(lin.jacobian, lin.labels, dt)
    slow = mode_list[0]
    lam = float(np.max(np.abs(expected)))
    assert slow.time_constant_s == pytest.approx(-dt / math.log(lam), rel=1e-9)
    assert slow.settle_time_s == pytest.approx(slow.time_constant_s * math.log(50.0), rel=1e-12)
    assert sum(m.deadbeat for m in mode_list) == 4


def test_pd_edge_is_two_over_kd(paper):
    # Jury on the 2x2 matrix: det = 1 - Kd dt + Kp dt^2/2, tr = 2 - Kd dt - Kp dt^2/2; the first bound
    # met is 1 + det + tr = 4 - 2 Kd dt > 0, i.e. dt < 2 / Kd = 20 ms (a real eigenvalue through -1)
    edge = an.stability_edge(paper, qs.paper_config(controller="pd"), 0)
    assert edge.status == "edge"
    assert edge.dt_edge == pytest.approx(2.0 / 100.0, rel=2e-4)
    assert edge.dt_edge < 0.02 <= edge.dt_unstable * (1 + 1e-12)


def test_bad_input_is_refused_before_tracing(paper):
    config = qs.paper_config()
    cases = [
        (lambda: an.linearize(paper, config, 3), "sigma"),
        (lambda: an.linearize(paper, config, -1), "sigma"),
        (lambda: an.linearize(paper, config, 1.5), "sigma"),
        (lambda: an.linearize(paper, config, 0, dt=0.0), "dt"),
        (lambda: an.linearize(paper, config, 0, dt=-1e-3), "dt"),
        (lambda: an.trim_point(paper, config, 0, adaptive="frozen"), "adaptive"),
        (lambda: an.trim_point(paper, config, 0, disturbance="on"), "disturbance"),
        (lambda: an.linearize(paper, config, 0, include_adaptive="yes"), "include_adaptive"),
        (lambda: an.spectral_radius(paper, config, 0, method="svd"), "method"),
        (lambda: an.spectral_radius(paper, config, 0, dt=float("nan")), "dt"),
        (lambda: an.stability_edge(paper, config, 0, dt_bounds=(0.1, 0.01)), "dt_bounds"),
        (lambda: an.design_report(paper, config, sigmas=[3]), "sigmas"),
        (lambda: an.stability_warning(paper, qs.paper_config(dt=-1.0)), "dt"),
    ]
    for call, name in cases:
        with pytest.raises(ValueError, match=name):
            call()
    batch = dataclasses.replace(paper, vehicle=dataclasses.replace(paper.vehicle, mass=np.stack([paper.vehicle.mass] * 2)))
    with pytest.raises(ValueError, match="scenario"):
        an.stability_warning(batch, config)


def test_warning_for_a_known_divergence(paper):
    # D_psi x 8 multiplies the yaw loop's gain D_psi / Izz by 8: the predicted edge of phase 1 falls
    # below 1 ms, and the run does diverge
    s8 = dataclasses.replace(paper, gains=dataclasses.replace(paper.gains, d=paper.gains.d.at[:, 3].multiply(8)))
    config = qs.paper_config(t_final=0.1)
    message = an.stability_warning(s8, config)
    assert message is not None and "beyond" in message and "phase 1" in message and "\n" not in message
    assert bool(qs.simulate(s8, config).metrics.diverged)
    assert an.stability_warning(paper, config) is None
    near = an.stability_warning(paper, qs.paper_config(dt=6e-3, t_final=6.0))
    assert near is not None and "within 20 %" in near and "phase 1" in near


def test_spectral_radius_is_differentiable(paper):
    config = qs.paper_config()
    exact = float(an.spectral_radius(paper, config, 0, method="eig"))
    lin = an.linearize(paper, config, 0)
    assert exact == pytest.approx(lin.spectral_radius, rel=1e-12)
    surrogate = float(an.spectral_radius(paper, config, 0))
    assert exact <= surrogate <= exact * (1 + 1e-4)

    def radius(k2_psi):  # near the phase-1 edge the yaw mode dominates
        s = dataclasses.replace(paper, gains=dataclasses.replace(paper.gains, k2=paper.gains.k2.at[0, 3].set(k2_psi)))
        return an.spectral_radius(s, config, 0, dt=6.5e-3)

    grad = float(jax.jit(jax.grad(radius))(100.0))
    h = 1e-3
    radius = jax.jit(radius)
    fd = (float(radius(100.0 + h)) - float(radius(100.0 - h))) / (2 * h)
    assert math.isfinite(grad) and grad > 0  # more yaw damping pushes the Nyquist-side mode out
    assert grad == pytest.approx(fd, rel=1e-5)


@pytest.mark.parametrize("sigma, axis", [(0, "psi"), (1, "z"), (2, "z")])  # the crossing modes of docs/analysis.md
def test_predicted_edge_agrees_with_simulation_from_a_settled_hover(paper, sigma, axis):
    """Each phase's predicted edge (settled adaptive values) against the edge found by simulation from a
    settled hover; one compile serves the three phases (the phase is a value of the frozen scenario)."""
    config = qs.paper_config()
    predicted = an.stability_edge(paper, config, sigma, adaptive="settled")
    simulated = an.simulated_edge(paper, config, sigma)
    assert predicted.status == "edge" and simulated.dt_stable is not None and simulated.dt_unstable is not None
    assert predicted.crossing_axis == axis
    # the issue asks for 10 %; measured within 0.12 % in every phase (phase 1: 6.753 ms predicted, 6.751 / 6.761 ms
    # simulated; 2: 13.32 / 13.32 / 13.34; 3: 12.14 / 12.13 / 12.15, docs/analysis.md): hold it to 1 %
    assert simulated.dt_stable == pytest.approx(predicted.dt_edge, rel=0.01)
    assert simulated.dt_unstable == pytest.approx(predicted.dt_edge, rel=0.01)


@pytest.fixture(scope="module")
def gains_beyond_the_edge(paper, tmp_path_factory):
    """A gains file with D_psi x 8 (predicted phase-1 edge 0.84 ms < dt = 1 ms: test_warning_for_a_known_divergence).
    Only D: the other gains stay the paper's."""
    path = tmp_path_factory.mktemp("gains") / "d_psi_x8.json"
    path.write_text(json.dumps({"gains": {"d": np.asarray(paper.gains.d.at[:, 3].multiply(8)).tolist()}}))
    return path


WORK = {"simulate": "quadswitch_jax.cli.simulate._run", "sweep": "quadswitch_jax.cli.sweep._sweep_into",
        "tune": "quadswitch_jax.cli.tune._tune_into"}
"""Each command's first piece of work, entered after every check and the warning (stopped here by the test):
simulate's run, whose rollout compiles while the warning is computed; sweep's and tune's first function."""


@pytest.mark.parametrize("command", ["simulate", "sweep", "tune"])
def test_each_command_warns_beyond_the_edge_before_its_work(command, gains_beyond_the_edge, tmp_path, monkeypatch):
    """simulate, sweep and tune print the stability warning on stderr, after their checks and before any work,
    for gains beyond the predicted edge, and print none for the paper's gains. Each is stopped where its work
    starts (the function that runs it raises a ValueError: exit 2): no rollout runs (simulate's compiles, while its
    warning is computed in a thread); 6 s visits phase 1 only, on the config test_warning_for_a_known_divergence
    compiles the Jacobian for."""
    def stop(*args, **kwargs):
        raise ValueError("stopped where the work starts")

    monkeypatch.setattr(WORK[command], stop)
    extra = {"simulate": (), "sweep": ("--n", "4"), "tune": ()}[command]
    for k, (gains, warned) in enumerate(((("--gains", str(gains_beyond_the_edge)), True), ((), False))):
        code, stderr = cli_in_process(command, "--t-final", "6", *extra, "--no-plots", "--out", str(tmp_path / f"{k}"), *gains)
        lines = stderr.splitlines()
        assert code == 2 and lines[-1] == f"quadswitch {command}: error: stopped where the work starts", stderr
        warning = [i for i, line in enumerate(lines) if "stability edge" in line]
        if warned:
            assert len(warning) == 1, stderr
            assert lines[warning[0]].startswith("warning: control period dt = 1 ms is beyond the predicted stability "
                                                "edge of payload phase 1"), stderr
        else:
            assert warning == [], stderr


def test_the_clis_stability_warning_is_kept_beside_the_compiled_programs(paper, gains_beyond_the_edge, tmp_path,
                                                                         monkeypatch):
    """The CLI keeps each warning under the compilation cache, keyed by every input: the second run reads it
    (the analysis is not called again: here it would raise), other inputs get their own entry, and with the
    compilation cache off nothing is kept."""
    from quadswitch_jax.cli import inputs
    from quadswitch_jax.sim import scenario_files

    monkeypatch.setattr(inputs, "compilation_cache_root", lambda: tmp_path / "cache")
    beyond = scenario_files.apply_gains_file(paper, gains_beyond_the_edge)
    config = qs.paper_config(t_final=6.0)
    first = inputs.stability_note(beyond, config)
    assert first.startswith("control period dt = 1 ms is beyond the predicted stability edge of payload phase 1")
    assert len(list((tmp_path / "cache" / "stability_warnings").glob("*.json"))) == 1

    def analysis_again(*args, **kwargs):
        raise AssertionError("the stability analysis ran again")

    monkeypatch.setattr("quadswitch_jax.analysis.stability_warning", analysis_again)
    assert inputs.stability_note(beyond, config) == first  # read back
    with pytest.raises(AssertionError, match="ran again"):  # another dt is another entry: computed
        inputs.stability_note(beyond, qs.paper_config(t_final=6.0, dt=0.9e-3))
    with pytest.raises(AssertionError, match="ran again"):  # one gain changed in its last bit: computed
        inputs.stability_note(dataclasses.replace(beyond, gains=dataclasses.replace(
            beyond.gains, k1=beyond.gains.k1.at[0, 0].set(np.nextafter(float(beyond.gains.k1[0, 0]), 1e9)))), config)
    monkeypatch.setattr(inputs, "compilation_cache_root", lambda: None)  # the compilation cache off
    assert inputs.stability_cache_file(beyond, config) is None
    monkeypatch.undo()
    before = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        assert inputs.compilation_cache_root() is None
    finally:
        jax.config.update("jax_enable_compilation_cache", before)


def test_the_stability_warning_computed_in_a_thread_is_the_one_in_line(paper, gains_beyond_the_edge, monkeypatch,
                                                                       capsys):
    """``simulate``'s warning, begun in a thread while its rollout compiles, is the in-line one (the same text,
    printed once, by ``wait()`` in the caller); an error of the thread's analysis is raised by ``wait()``. Nothing
    kept: the compilation cache off here."""
    from quadswitch_jax.cli import inputs
    from quadswitch_jax.sim import scenario_files

    monkeypatch.setattr(inputs, "compilation_cache_root", lambda: None)
    beyond = scenario_files.apply_gains_file(paper, gains_beyond_the_edge)
    config = qs.paper_config(t_final=6.0)
    in_line = inputs.stability_note(beyond, config)
    assert in_line.startswith("control period dt = 1 ms is beyond the predicted stability edge of payload phase 1")
    capsys.readouterr()
    wait = inputs.stability_note_started(beyond, config)
    assert capsys.readouterr().err == ""  # nothing printed before wait()
    assert wait() == in_line
    assert capsys.readouterr().err == f"warning: {in_line}\n"

    def broken(*args, **kwargs):
        raise RuntimeError("the analysis failed")

    monkeypatch.setattr("quadswitch_jax.analysis.stability_warning", broken)
    wait = inputs.stability_note_started(beyond, config)
    with pytest.raises(RuntimeError, match="the analysis failed"):
        wait()


def test_report_and_command(paper, tmp_path):
    report = an.design_report(paper, qs.paper_config(), sigmas=[0])
    data = json.loads(report.to_json())
    (phase,) = data["phases"]
    assert phase["phase"] == 1 and phase["static_error_z_m"] == pytest.approx(-1.5 * 9.81 / (2.0 * 120.0))
    assert data["adt"]["threshold_s"] == pytest.approx(float(qs.adt_threshold(paper.gains).threshold))
    assert phase["in_boundary_layer"] is True and phase["n_deadbeat"] == 4
    assert report.phases[0].fastest.axis == "psi"  # D_psi / Izz ~ 3: the phase-1 yaw loop is the fastest
    text = report.to_markdown()
    assert "## Phase 1" in text and "6.7597" in text and "Assumptions" in text
    (figure,) = an.save_figures(report, tmp_path / "fig")
    assert figure.name == "eigenvalues_phase1.png" and figure.stat().st_size > 0

    ap = argparse.ArgumentParser()
    command.add_arguments(ap)
    argv = ["--phase", "2", "--x64", "--no-plots", "--controller", "pd", "--out", str(tmp_path / "cli")]
    out = command.analyze_main(ap.parse_args(argv), argv)
    assert [p["phase"] for p in out["phases"]] == [2] and out["config"]["controller"] == "pd"
    assert json.loads((tmp_path / "cli" / "report.json").read_text())["phases"][0]["phase"] == 2
    assert (tmp_path / "cli" / "report.md").read_text().startswith("# Design report: pd controller")
    with pytest.raises(ValueError, match="--phase"):
        bad = ["--phase", "4", "--no-plots", "--out", str(tmp_path / "bad")]
        command.analyze_main(ap.parse_args(bad), bad)


def test_quadswitch_analyze_sub_command(tmp_path, capsys):
    """``quadswitch analyze`` is registered and reports; a bad phase exits 2 naming it, nothing written."""
    from quadswitch_jax.cli import main

    out = tmp_path / "a"
    assert main(["analyze", "--phase", "1", "--x64", "--no-plots", "--controller", "pd", "--out", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["phases"][0]["phase"] == 1
    from tests.test_cli_io import PROVENANCE_KEYS

    assert set(report["provenance"]) >= PROVENANCE_KEYS | {"scenario"} and report["provenance"]["dtype"] == "float64"
    assert report["provenance"]["scenario"]["config"]["controller"] == "pd"
    assert "# Design report" in capsys.readouterr().out
    assert main(["analyze", "--phase", "7", "--no-plots", "--out", str(tmp_path / "bad")]) == 2
    assert "phase" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    # a non-empty --out is refused before any work; --overwrite replaces the previous report
    assert main(["analyze", "--phase", "1", "--no-plots", "--controller", "pd", "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(["analyze", "--phase", "1", "--x64", "--no-plots", "--controller", "pd", "--overwrite",
                 "--out", str(out)]) == 0
