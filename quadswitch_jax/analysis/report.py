"""The design report: per payload phase, the trim, the modes of the sampled closed loop, its spectral
radius at the configured dt and the largest stable dt; the steady errors and the ADT threshold (10);
and the one-line warning the commands print when dt is near or beyond the predicted edge."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from quadswitch_jax import outdir
from quadswitch_jax.analysis.jacobian import Mode, linearize, modes, radius_function, slowest_fastest
from quadswitch_jax.analysis.stability import (
    DEFAULT_DT_BOUNDS,
    SimulatedEdge,
    StabilityEdge,
    check_bounds,
    search_edge,
    simulated_edge,
    with_crossing,
)
from quadswitch_jax.analysis.warning import check_concrete, format_ms
from quadswitch_jax.analysis.trim import (
    DEFAULT_SETTLE_TIME,
    NULL_OBSERVER,
    check_options,
    check_sigma,
    controller_mode,
    frozen_scenario,
    settle_run,
    trim_point,
    trim_terms,
)
from quadswitch_jax.controllers import CONTROLLERS
from quadswitch_jax.sim.params import Scenario, SimConfig
from quadswitch_jax.core.state import AdaptiveState, actuated
from quadswitch_jax.core.switching import (
    DEFAULT_CHATTER_BOUND,
    check_adt,
)


ASSUMPTIONS = (
    "The one-step map is the project's own closed-loop step (sim/rollout.py) with the given SimConfig, "
    "sampled at the control instants t_k = k dt: zero-order hold of the command by default (the law (5a), (5b), "
    "(8) evaluated once per step, the adaptive laws (9) advanced exactly over the held step), the measured q'' "
    "of the previous step (Remark 4) a state of the loop.",
    "Time frozen: both switching signals held at the phase (no switch), the reference held at q_d(t_trim) "
    "(its rate and acceleration dropped: a hover), sensor noise off.",
    "Trim: hover on the reference with the registry's static error e_z* (for the adaptive law -m g / (D_z K1), "
    "docs/model.md) and zero rates; x, y at the initial position (or the outer loop's reference). The registry's "
    "e_z* neglects the robust term, so the trim is a fixed point only up to the stated defect F(x*) - x*.",
    "Adaptive states frozen at the stated values (parameters of the map) unless included; the inactive "
    "theta_hat, zeta and the active gamma are exactly frozen by (9) and never states.",
    "Boundary-layer regime: at the trim ||r|| < varpi, so the robust term (5b) is rho r / varpi, linear in r; "
    "theta_hat_3 ||q''|| is taken at its kink q'' = 0 with derivative 0. Transients that leave the boundary "
    "layer (the 2 m initial error of the paper scenario) are outside the linearisation.",
    "Without the outer loop, x, y, x', y' are neutral (eigenvalue 1, Jordan blocks: the lateral drift) and "
    "left out of the spectrum.",
    "Largest stable dt: the first crossing of spectral radius 1 on a log grid over the stated bounds, refined "
    "by bisection, with the trim (and any adaptive values found at config.dt) held for every dt.",
)


@dataclasses.dataclass
class PhaseReport:
    """The analysis of one payload phase (ids 1-based here, as in the paper).

    Attributes:
        phase: payload phase id (1-based).
        controller_subsystem: the controller's subsystem at the trim (1-based).
        mass_kg: the phase's mass.
        trim_q: (z, phi, theta, psi) at the trim (m, rad).
        static_error_z_m: e_z* from the controller registry.
        rho_at_trim: rho of (8) at the trim (0 for the baselines).
        r_norm_at_trim: ||r|| of (4) at the trim (0 for the baselines).
        boundary_layer: varpi of (5b).
        in_boundary_layer: ||r|| < varpi at the trim (None for the baselines).
        defect_max: max |F(x*) - x*| over the kept coordinates.
        defect_coordinate: where it is largest.
        settled_error_z_m: z - z_d at the end of the settling run (``adaptive="settled"``), else None.
        settled_diverged: whether that run diverged (None if none was run).
        n_states: size of the kept state.
        labels: names of the kept coordinates.
        dt_s: the control period of the Jacobian.
        spectral_radius: max |lambda| at dt_s.
        eigenvalues: every eigenvalue.
        modes: one per conjugate pair, slowest first.
        slowest, fastest: the largest |lambda| and the smallest non-deadbeat |lambda|.
        n_deadbeat: eigenvalues at 0 (registers the law does not read).
        edge: the predicted largest stable dt.
        simulated: the simulated edge from a settled hover (when asked for).
        notes: what the analysis decided for this phase.
    """

    phase: int
    controller_subsystem: int
    mass_kg: float
    trim_q: list
    static_error_z_m: float
    rho_at_trim: float
    r_norm_at_trim: float
    boundary_layer: float
    in_boundary_layer: bool | None
    defect_max: float
    defect_coordinate: str
    settled_error_z_m: float | None
    settled_diverged: bool | None
    n_states: int
    labels: list
    dt_s: float
    spectral_radius: float
    eigenvalues: list
    modes: list
    slowest: Mode | None
    fastest: Mode | None
    n_deadbeat: int
    edge: StabilityEdge
    simulated: SimulatedEdge | None
    notes: list


@dataclasses.dataclass
class DesignReport:
    """The design analysis of one scenario and configuration (:func:`design_report`).

    Attributes:
        config: the ``SimConfig`` fields.
        dtype: float32 or float64.
        adaptive: where the adaptive states of the trims come from, in words.
        include_adaptive: whether the moving adaptive gains are states of the map.
        disturbance: ``"off"`` or ``"trim"`` (held at d(t_trim)).
        t_trim: s, where the reference (and the held disturbance) are frozen.
        dt_bounds: (lower, upper) s, the bracket of the edge search.
        adt: the ADT threshold (10) and its ingredients, the schedule's ADT and whether (10) holds.
        phases: one :class:`PhaseReport` per analysed phase.
        assumptions: the method's assumptions, in words.
        notes: warnings met while building the report (non-physical inertias, ...).
    """

    config: dict
    dtype: str
    adaptive: str
    include_adaptive: bool
    disturbance: str
    t_trim: float
    dt_bounds: tuple
    adt: dict
    phases: list
    assumptions: list
    notes: list

    def to_dict(self) -> dict:
        return outdir.jsonable(self, infinity_as_null=True)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    def to_markdown(self) -> str:
        return _markdown(self)


def _time(t) -> str:
    if t is None:
        return "-"
    return f"{t:.4g} s" if t >= 1.0 else f"{t * 1e3:.4g} ms"


def _edge_text(edge: StabilityEdge) -> str:
    if edge.status == "unstable_throughout":
        return f"unstable at {format_ms(edge.bounds[0])} already"
    if edge.status == "stable_throughout":
        return f"> {format_ms(edge.bounds[1])} (stable on the whole bracket)"
    text = f"{format_ms(edge.dt_edge)}"
    if edge.crossing_axis is not None:
        lam = edge.crossing_eigenvalue
        where = "through -1" if lam.real < 0 and abs(lam.imag) < 1e-9 else f"at lambda = {lam.real:.3g}{lam.imag:+.3g}i"
        text += f" ({edge.crossing_axis} mode {where})"
    if edge.regained_at is not None:
        text += f" (stable again at {format_ms(edge.regained_at)})"
    return text


def _mode_where(mode: Mode | None) -> str:
    if mode is None:
        return "-"
    return ", ".join(f"{name} {share:.2f}" for name, share in mode.axes[:2])


def _markdown(r: DesignReport) -> str:
    c = r.config
    lines = [f"# Design report: {c['controller']} controller, {c['plant']} plant, {c['actuation']} actuation",
             "",
             f"Sampled closed loop at dt = {format_ms(c['dt'])} ({c['timing']} timing, {c['integrator']} plant integrator, "
             f"{c['substeps']} substep(s)), {r.dtype}. Trim: hover on q_d(t = {r.t_trim:g} s) with the registry's "
             f"static error, zero rates; disturbance {'off' if r.disturbance == 'off' else 'held at d(t_trim)'}. "
             f"Adaptive states: {r.adaptive}; "
             f"{'included in the state (moving ones)' if r.include_adaptive else 'frozen (parameters of the map)'}.",
             ""]
    a = r.adt
    if a:
        sched = "none (no interval holds more than N0 switches)" if a["schedule_adt_s"] is None else f"{a['schedule_adt_s']:.4g} s"
        lines += [f"ADT threshold (10): vartheta* = {a['threshold_s']:.5g} s (mu = {a['mu']:.4g}, varrho = "
                  f"{a['varrho']:.5g}, kappa = {a['kappa']:.5g}); schedule ADT (N0 = {a['chatter_bound']:g}): {sched}: "
                  f"{'satisfied' if a['satisfied'] else 'VIOLATED'}.", ""]
    lines += ["| phase | m (kg) | e_z* (cm) | states | spectral radius at dt | predicted largest stable dt | "
              "slowest mode: tau, 2 % settle (where) | fastest mode: tau (where) |",
              "|---|---|---|---|---|---|---|---|"]
    for p in r.phases:
        s, f = p.slowest, p.fastest
        slow = "-" if s is None else f"{_time(s.time_constant_s)}, {_time(s.settle_time_s)} ({_mode_where(s)})"
        fast = "-" if f is None else f"{_time(f.time_constant_s)} ({_mode_where(f)})"
        lines.append(f"| {p.phase} | {p.mass_kg:.4g} | {p.static_error_z_m * 100:.4g} | {p.n_states} | "
                     f"{p.spectral_radius:.6g} | {_edge_text(p.edge)} | {slow} | {fast} |")
    if any(p.simulated is not None for p in r.phases):
        lines += ["", "| phase | predicted largest stable dt | simulated from a settled hover: stable / unstable |",
                  "|---|---|---|"]
        for p in r.phases:
            if p.simulated is not None:
                lines.append(f"| {p.phase} | {_edge_text(p.edge)} | {format_ms(p.simulated.dt_stable)} / "
                             f"{format_ms(p.simulated.dt_unstable)} |")
    for p in r.phases:
        lines += ["", f"## Phase {p.phase}", ""]
        z, phi, theta, psi = p.trim_q
        lines.append(f"Trim: z = {z:.6g} m (e_z* = {p.static_error_z_m * 100:.4g} cm), (phi, theta, psi) = "
                     f"({phi:.3g}, {theta:.3g}, {psi:.3g}) rad; controller subsystem {p.controller_subsystem}.")
        if p.in_boundary_layer is not None:
            lines.append(f"rho (8) = {p.rho_at_trim:.4g}, ||r|| = {p.r_norm_at_trim:.4g} "
                         f"{'<' if p.in_boundary_layer else '>='} varpi = {p.boundary_layer:g}"
                         f"{'' if p.in_boundary_layer else ' (OUTSIDE the boundary layer: (5b) is not linear here)'}.")
        lines.append(f"Fixed-point defect max |F(x*) - x*| = {p.defect_max:.3g} (at {p.defect_coordinate}).")
        if p.settled_error_z_m is not None:
            lines.append(f"Settling run: e_z at its end = {p.settled_error_z_m * 100:.4g} cm"
                         f"{' (DIVERGED)' if p.settled_diverged else ''}.")
        lines.append(f"{p.n_states} states; spectral radius {p.spectral_radius:.6g} at dt = {format_ms(p.dt_s)}; "
                     f"{p.n_deadbeat} deadbeat eigenvalue(s); predicted largest stable dt {_edge_text(p.edge)} "
                     f"(bracket {format_ms(p.edge.bounds[0])} .. {format_ms(p.edge.bounds[1])}"
                     f"{'' if p.edge.dt_unstable is None else f', unstable at {format_ms(p.edge.dt_unstable)}'}).")
        for n in p.notes:
            lines.append(f"Note: {n}")
        lines += ["", "| lambda | abs | tau | 2 % settle | freq (rad/s) | axis (share) | largest eigenvector "
                  "components (share, SI units) |", "|---|---|---|---|---|---|---|"]
        for m in p.modes:
            if m.deadbeat:
                continue
            lam = m.eigenvalue
            lam_text = f"{lam.real:.6g} {'+-' if m.conjugate_pair else ''}{f'{abs(lam.imag):.4g}i' if m.conjugate_pair else ''}"
            where = ", ".join(f"{name} {share:.2f}" for name, share in m.coordinates)
            lines.append(f"| {lam_text.strip()} | {m.magnitude:.6g} | {_time(m.time_constant_s)} | "
                         f"{_time(m.settle_time_s)} | {m.frequency_rad_s:.4g} | {_mode_where(m)} | {where} |")
    lines += ["", "## Assumptions", ""] + [f"- {x}" for x in r.assumptions]
    if r.notes:
        lines += ["", "## Notes", ""] + [f"- {x}" for x in r.notes]
    return "\n".join(lines) + "\n"


def check_adaptive_state(adaptive: AdaptiveState, n: int) -> None:
    """Shapes and finiteness of an explicit ``AdaptiveState`` for N subsystems (ValueError naming it)."""
    for name, shape in (("theta_hat", (n, 4)), ("zeta", (n,)), ("gamma", (n,))):
        value = np.asarray(getattr(adaptive, name), np.float64)
        if value.shape != shape or not np.all(np.isfinite(value)):
            raise ValueError(f"adaptive.{name} must be finite with shape {shape}; got shape {value.shape}")


def _adaptive_text(adaptive, controller, settle_time: float, config: SimConfig) -> str:
    if not controller.adaptive:
        extra = " (the PID integral at its trim value)" if controller.name == "pid" else ""
        return f"none ({controller.name} has no adaptive states{extra})"
    if isinstance(adaptive, AdaptiveState):
        return "given explicitly"
    if adaptive == "initial":
        return "initial values (9f)"
    if adaptive == "settled":
        return f"settled: the end of a {settle_time:g} s constant-phase run from the trim at dt = {format_ms(config.dt)}"
    return f"the end of the scenario's own run ({config.t_final:g} s, its schedule)"


def design_report(scenario: Scenario, config: SimConfig, *, sigmas=None, adaptive="initial",
                  include_adaptive: bool = False, t_trim: float = 0.0, disturbance: str = "off",
                  settle_time: float = DEFAULT_SETTLE_TIME, dt_bounds=DEFAULT_DT_BOUNDS,
                  chatter_bound: float = DEFAULT_CHATTER_BOUND, simulate_edges: bool = False,
                  top: int = 3) -> DesignReport:
    """The design report of ``scenario`` under ``config`` (validated first: ``ValueError`` before tracing).

    Args:
        scenario: one (unbatched) scenario.
        config: the configuration (its dt is where the spectra are reported).
        sigmas: the 0-based phases to analyse (default: all N).
        adaptive: ``"initial"`` (9f), ``"settled"``, ``"run_end"`` or an ``AdaptiveState``
            (:func:`~quadswitch_jax.analysis.trim.trim_point`).
        include_adaptive: the moving adaptive gains as states of the map (default: frozen).
        t_trim: s, where the reference (and a held disturbance) are frozen.
        disturbance: ``"off"`` or ``"trim"``.
        settle_time: s, the settling run of ``adaptive="settled"`` and of ``simulate_edges``.
        dt_bounds: (lower, upper) s, the bracket of the edge search.
        chatter_bound: N0 of Definition 1 for the schedule's ADT.
        simulate_edges: also find the edge by simulation from a settled hover (:func:`simulated_edge`).
        top: eigenvector components named per mode.
    """
    notes = check_concrete(scenario, config)
    n = scenario.n_subsystems
    check_sigma(scenario, 0)
    sigmas = list(range(n)) if sigmas is None else [check_sigma(scenario, s, "sigmas") for s in sigmas]
    check_options(adaptive=adaptive, disturbance=disturbance, t_trim=t_trim, settle_time=settle_time,
                  include_adaptive=include_adaptive)
    lo, hi = check_bounds(dt_bounds)
    if not (isinstance(top, int) and top >= 1):
        raise ValueError(f"top must be an integer >= 1; got {top!r}")
    controller = CONTROLLERS[config.controller]
    if isinstance(adaptive, AdaptiveState):
        check_adaptive_state(adaptive, n)
    run_end = None
    if controller.adaptive and adaptive == "run_end":
        from quadswitch_jax.sim.rollout import rollout_jit

        full = dataclasses.replace(config, save_every=config.n_steps)
        final = rollout_jit(scenario, config=full, observer=NULL_OBSERVER).final
        run_end = final.controller
        if bool(final.diverged):
            notes.append("the scenario's own run diverged: its adaptive states are those of its last good step")

    phases = []
    for sigma in sigmas:
        phase_notes = []
        settled_e, settled_div, value = None, None, adaptive
        if controller.adaptive and adaptive == "settled":
            settled = settle_run(scenario, config, sigma, t_trim=t_trim, disturbance=disturbance,
                                 settle_time=settle_time)
            q, _ = actuated(settled.plant)
            z_d = frozen_scenario(scenario, sigma, t_trim=t_trim).reference.offset[0]
            settled_e = float(q[0] - z_d)
            settled_div = bool(settled.diverged)
            value = settled.controller
            if settled_div:
                phase_notes.append("the settling run diverged at config.dt: adaptive values of its last good step")
        elif run_end is not None:
            value = run_end
        trim = trim_point(scenario, config, sigma, adaptive=value, t_trim=t_trim, disturbance=disturbance,
                          settle_time=settle_time)
        lin = linearize(scenario, config, sigma, include_adaptive=include_adaptive, trim=trim)
        phase_notes += list(lin.notes)
        mode_list = modes(lin.jacobian, lin.labels, lin.dt, top=top)
        slow, fast = slowest_fastest(mode_list)
        lam = np.linalg.eigvals(lin.jacobian)
        edge = with_crossing(search_edge(radius_function(trim, config, lin.layout), (lo, hi)), trim, config,
                             lin.layout)
        out = trim_terms(trim, config, sigma)
        varpi = float(scenario.gains.boundary_layer)
        r_norm = float(out.r_norm)
        k = int(np.argmax(np.abs(lin.defect))) if lin.defect.size else 0
        sim = None
        if simulate_edges:
            sim = simulated_edge(scenario, config, sigma, settle_time=settle_time, t_trim=t_trim,
                                 disturbance=disturbance)
        q_trim, _ = actuated(trim.state.plant)
        phases.append(PhaseReport(
            phase=sigma + 1, controller_subsystem=controller_mode(config, sigma) + 1,
            mass_kg=float(scenario.vehicle.mass[sigma]), trim_q=[float(x) for x in np.asarray(q_trim)],
            static_error_z_m=float(trim.static_error[0]), rho_at_trim=float(out.rho), r_norm_at_trim=r_norm,
            boundary_layer=varpi, in_boundary_layer=(r_norm < varpi) if controller.adaptive else None,
            defect_max=float(np.max(np.abs(lin.defect))) if lin.defect.size else 0.0,
            defect_coordinate=lin.labels[k] if lin.labels else "-",
            settled_error_z_m=settled_e, settled_diverged=settled_div, n_states=len(lin.labels),
            labels=list(lin.labels), dt_s=lin.dt, spectral_radius=float(np.max(np.abs(lam))) if lam.size else 0.0,
            eigenvalues=[complex(z) for z in lam[np.argsort(-np.abs(lam), kind="stable")]], modes=mode_list,
            slowest=slow, fastest=fast, n_deadbeat=int(np.sum(np.abs(lam) <= 1e-12)), edge=edge, simulated=sim,
            notes=phase_notes))

    adt = {}
    if controller.adaptive:
        a = check_adt(scenario.gains, scenario.plant_schedule, config.t_final, chatter_bound)
        adt = {"threshold_s": a.threshold, "mu": a.mu, "varrho": a.varrho, "kappa": a.kappa,
               "chatter_bound": float(a.chatter_bound), "schedule_adt_s": a.schedule_adt if math.isfinite(a.schedule_adt) else None,
               "satisfied": a.satisfied}
    import jax.numpy as jnp

    dtype = str(jnp.asarray(scenario.vehicle.mass).dtype)
    return DesignReport(
        config=dataclasses.asdict(config), dtype=dtype, adaptive=_adaptive_text(adaptive, controller, settle_time, config),
        include_adaptive=include_adaptive, disturbance=disturbance, t_trim=float(t_trim), dt_bounds=(lo, hi),
        adt=adt, phases=phases, assumptions=list(ASSUMPTIONS), notes=notes)


def save_figures(report: DesignReport, out_dir) -> list[Path]:
    """One PNG per phase, ``eigenvalues_phase<k>.png``: the eigenvalues in the complex plane against the
    unit circle (left) and a close-up of the neighbourhood of z = 1 where the slow modes sit (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    circle = np.exp(1j * np.linspace(0.0, 2.0 * np.pi, 721))
    for p in report.phases:
        lam = np.asarray(p.eigenvalues, complex)
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
        for ax, zoom in zip(axes, (False, True)):
            ax.plot(circle.real, circle.imag, color="0.6", lw=1, label="|z| = 1")
            ax.scatter(lam.real, lam.imag, s=22, marker="x", color="C3" if p.spectral_radius >= 1 else "C0",
                       label=f"eigenvalues (dt = {format_ms(p.dt_s)})")
            ax.axhline(0, color="0.85", lw=0.8)
            ax.axvline(0, color="0.85", lw=0.8)
            ax.set_xlabel("Re lambda")
            ax.set_ylabel("Im lambda")
            if zoom:
                near = lam[np.abs(lam - 1.0) < 0.05]
                span = max(0.002, 1.2 * float(np.max(np.abs(near - 1.0)))) if near.size else 0.05
                ax.set_xlim(1.0 - span, 1.0 + 0.25 * span)
                ax.set_ylim(-0.6 * span, 0.6 * span)
                ax.set_title("close-up near z = 1 (slow modes)")
            else:
                ax.set_aspect("equal")
                lim = max(1.1, 1.05 * float(np.max(np.abs(lam))) if lam.size else 1.1)
                ax.set_xlim(-lim, lim)
                ax.set_ylim(-lim, lim)
                ax.set_title(f"phase {p.phase}: spectral radius {p.spectral_radius:.6g}")
                ax.legend(loc="lower left", fontsize=8)
        fig.suptitle(f"Sampled closed loop, {report.config['controller']}, phase {p.phase}: predicted largest "
                     f"stable dt {_edge_text(p.edge)}", fontsize=10)
        fig.tight_layout()
        path = out / f"eigenvalues_phase{p.phase}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
