"""Trim points for the linearisation: hover on a frozen reference, with the static error the law settles to.

A trim is built on a *frozen* copy of the scenario (:func:`frozen_scenario`), in which nothing depends
on time any more, so that the closed-loop one-step map x_{k+1} = F(x_k) is autonomous:

* both switching signals held at the payload phase sigma (no switch ever: ``switch_times = +inf``);
* the reference q_d held at its value q_d(t_trim) (amplitude 0: q_d' = q_d'' = 0, a hover);
* the disturbance d of (1) off (``disturbance="off"``, the default) or held at d(t_trim) (``"trim"``);
* sensor noise off (standard deviations ``None``: nothing drawn, so the map's program has no noise
  generator in it; the noise is additive, it does not change the Jacobian); a sensor bias is kept.

The trim state x* (:func:`trim_point`): the plant at q = q_d + e*, zero rates, where e* = (e_z*, 0, 0, 0)
is the controller registry's ``static_error`` (for the adaptive law (5a) with rho ~ 0,
e_z* = -m g / (D_z K1_z), docs/model.md); x, y at the scenario's initial x, y (or at the outer loop's
position reference when ``SimConfig.lateral`` is on); measured q'' (Remark 4) and its delay line zero;
rotor thrusts at the command that holds the trim (``actuation="rotors"``).
The controller's own state at the trim:

* adaptive controllers ((8), (9)): ``adaptive="initial"``: the initial values (9f); ``"settled"``: the
  values at the end of a constant-phase run of ``settle_time`` seconds that starts at the trim itself
  (:func:`settle_run`); ``"run_end"``: the values at the end of a run of the scenario itself
  (``config.t_final``, its own schedules, from its initial state); or an explicit ``AdaptiveState``;
* PID: the clamped integral that supplies the hover command (so e* and the integral are a fixed point);
* PD and any other controller: its initial state.

The registry's e* neglects the robust term Delta_tau of (5b) (rho r / varpi inside the boundary layer),
and a held disturbance, so x* is a fixed point of F only up to a small *defect* F(x*) - x*, which the
report states (``Linearization.defect``, ``PhaseReport.defect_max``).
"""

from __future__ import annotations

import dataclasses
import math
import operator
from typing import NamedTuple

import jax
import jax.numpy as jnp

from quadswitch_jax.controllers import CONTROLLERS, Measurement
from quadswitch_jax.core.disturbance import disturbance as _disturbance
from quadswitch_jax.core.disturbance import reference as _reference
from quadswitch_jax.core.metrics import Observer
from quadswitch_jax.sim.params import Scenario, SimConfig
from quadswitch_jax.sim.rollout import derive, initial_state, rollout_jit
from quadswitch_jax.core.state import (
    AdaptiveState,
    ClosedLoopState,
    PlantState,
    actuated,
)
from quadswitch_jax.core.switching import Schedule
from quadswitch_jax.realism.actuation import rotor_command

ADAPTIVE_OPTIONS = ("initial", "settled", "run_end")
"""Where the (frozen) adaptive states of the trim come from; an ``AdaptiveState`` is accepted too."""
DISTURBANCE_OPTIONS = ("off", "trim")
"""The disturbance of (1) in the frozen scenario: off, or held at its value at the trim time."""
DEFAULT_SETTLE_TIME = 20.0
"""s, length of the constant-phase settling run (12 leakage time constants 1 / alpha of (9a) at alpha = 0.6)."""

NULL_OBSERVER = Observer(lambda scenario, config: (), lambda carry, sample, scenario, config: carry)
"""An observer that records nothing: the analysis only needs the state the step returns."""


class Trim(NamedTuple):
    """A trim point (a pytree: jit, vmap and grad through it).

    Attributes:
        scenario: the frozen scenario (:func:`frozen_scenario`) the one-step map is built on.
        state: the closed-loop state x* at the trim.
        static_error: ``(4,)`` e* = q - q_d at the trim (the registry's e_z*, zero attitude errors).
    """

    scenario: Scenario
    state: ClosedLoopState
    static_error: jax.Array


def check_sigma(scenario: Scenario, sigma, name: str = "sigma") -> int:
    """``sigma`` as a 0-based int in [0, N), or ``ValueError`` naming ``name`` (works on traced scenarios)."""
    n = scenario.n_subsystems
    try:
        if isinstance(sigma, bool):
            raise TypeError
        s = operator.index(sigma)
    except TypeError:
        raise ValueError(f"{name} must be an integer payload phase (0-based here, 1-based in reports); "
                         f"got {sigma!r}") from None
    if not 0 <= s < n:
        raise ValueError(f"{name} = {s} is out of range: the scenario has {n} payload phases, "
                         f"0-based sigma in 0..{n - 1} (1-based phase ids 1..{n})")
    if jnp.ndim(scenario.vehicle.mass) != 1:
        raise ValueError(f"scenario: the analysis takes one variant (vehicle.mass of shape (N,)); got shape "
                         f"{jnp.shape(scenario.vehicle.mass)} (analyse the base scenario of a batch)")
    return s


def check_options(*, adaptive=None, disturbance=None, t_trim=None, settle_time=None, dt=None,
                  include_adaptive=None) -> None:
    """ValueError naming the parameter for a bad option (before anything is traced)."""
    if adaptive is not None and not isinstance(adaptive, AdaptiveState) and adaptive not in ADAPTIVE_OPTIONS:
        raise ValueError(f"adaptive must be one of {ADAPTIVE_OPTIONS} or an AdaptiveState; got {adaptive!r}")
    if disturbance is not None and disturbance not in DISTURBANCE_OPTIONS:
        raise ValueError(f"disturbance must be one of {DISTURBANCE_OPTIONS}; got {disturbance!r}")
    if t_trim is not None and not (isinstance(t_trim, (int, float)) and math.isfinite(t_trim) and t_trim >= 0):
        raise ValueError(f"t_trim must be a finite time >= 0 (s); got {t_trim!r}")
    if settle_time is not None and not (isinstance(settle_time, (int, float)) and math.isfinite(settle_time)
                                        and settle_time > 0):
        raise ValueError(f"settle_time must be a finite time > 0 (s); got {settle_time!r}")
    if dt is not None and not (isinstance(dt, (int, float)) and not isinstance(dt, bool) and math.isfinite(dt)
                               and dt > 0):
        raise ValueError(f"dt must be a finite control period > 0 (s); got {dt!r}")
    if include_adaptive is not None and not isinstance(include_adaptive, bool):
        raise ValueError(f"include_adaptive must be True or False; got {include_adaptive!r}")


def controller_mode(config: SimConfig, sigma: int) -> int:
    """sigma_c at a trim in phase sigma: sigma for a switched controller, 0 (subsystem 1) otherwise."""
    return sigma if CONTROLLERS[config.controller].switched else 0


def constant_schedule(schedule: Schedule, sigma: int) -> Schedule:
    """A schedule of the same shape that never switches and holds phase ``sigma`` (0-based)."""
    k = jnp.shape(schedule.switch_times)[-1]
    return Schedule(jnp.full((k,), jnp.inf, jnp.asarray(schedule.switch_times).dtype),
                    jnp.full((k + 1,), sigma, jnp.int32))


def _only(group, **values):
    """``group`` with ``values`` set and every other field that has a default reset to it.

    The reference and disturbance groups may carry extra terms beyond the paper's (profile tables
    with an empty default that adds nothing); resetting them keeps the frozen group exactly
    ``values`` whatever terms the group grows. Fields without a default keep their value.
    """
    reset = {}
    for f in dataclasses.fields(group):
        if f.name in values:
            continue
        if f.default_factory is not dataclasses.MISSING:
            reset[f.name] = f.default_factory()
        elif f.default is not dataclasses.MISSING:
            reset[f.name] = f.default
    return dataclasses.replace(group, **values, **reset)


def frozen_scenario(scenario: Scenario, sigma: int, *, t_trim: float = 0.0, disturbance: str = "off") -> Scenario:
    """The time-invariant copy of ``scenario`` the one-step map is built on (module docstring).

    The reference becomes the constant q_d(t_trim) (every term of ``reference`` evaluated there, then
    only the offset kept); the disturbance 0 or the constant d(t_trim) (every term evaluated, held as
    an always-on pulse); sensor noise switched off (standard deviations ``None``: nothing drawn).

    Args:
        scenario: one (unbatched) scenario.
        sigma: 0-based payload phase, held by both switching signals.
        t_trim: s, the time at which the reference (and, with ``disturbance="trim"``, d) are frozen.
        disturbance: ``"off"`` (d = 0) or ``"trim"`` (d held at d(t_trim)).
    """
    ref = scenario.reference
    q_d, _, _ = _reference(ref, t_trim)
    frozen_ref = _only(ref, offset=q_d, amplitude=jnp.zeros_like(ref.amplitude), frequency=jnp.zeros_like(ref.frequency))
    dist = scenario.disturbance
    held = _disturbance(dist, t_trim) if disturbance == "trim" else jnp.zeros_like(dist.pulse_height)
    frozen_dist = _only(dist, sine_amplitude=jnp.zeros_like(dist.sine_amplitude),
                        sine_frequency=jnp.zeros_like(dist.sine_frequency), pulse_height=held,
                        pulse_start=jnp.zeros_like(dist.pulse_start),
                        pulse_width=jnp.full_like(dist.pulse_width, jnp.inf))
    sensor = dataclasses.replace(scenario.sensor, accel_noise_std=None, state_noise_std=None)
    return dataclasses.replace(scenario, reference=frozen_ref, disturbance=frozen_dist, sensor=sensor,
                               plant_schedule=constant_schedule(scenario.plant_schedule, sigma),
                               controller_schedule=constant_schedule(scenario.controller_schedule, sigma))


def hover_plant(frozen: Scenario, config: SimConfig, static_error) -> PlantState:
    """The plant at the trim: q = q_d + e*, zero rates; x, y at the initial (or outer-loop reference) position."""
    q_d = frozen.reference.offset
    q = q_d + static_error
    xy = frozen.lateral.position_ref if config.lateral else frozen.initial.position[:2]
    dtype = jnp.asarray(frozen.initial.position).dtype
    zeros = jnp.zeros(3, dtype)
    return PlantState(position=jnp.concatenate([jnp.asarray(xy, dtype), q[:1].astype(dtype)]),
                      euler=q[1:].astype(dtype), velocity=zeros, euler_rates=zeros)


def trim_measurement(plant: PlantState, frozen: Scenario, config: SimConfig) -> Measurement:
    """What the controller sees at the trim (hover: q_d' = q_d'' = 0; measured q'' = 0, or the sensor
    bias with ``sensors="noisy"``; the noise is off in the frozen scenario)."""
    q, q_dot = actuated(plant)
    q_d = frozen.reference.offset
    zeros = jnp.zeros_like(q)
    accel = zeros + frozen.sensor.accel_bias if config.sensors == "noisy" else zeros
    return Measurement(q, q_dot, q - q_d, q_dot, zeros, accel)


def settle_run(scenario: Scenario, config: SimConfig, sigma: int, *, t_trim: float = 0.0, disturbance: str = "off",
               settle_time: float = DEFAULT_SETTLE_TIME) -> ClosedLoopState:
    """Final state of a constant-phase run of ``settle_time`` s at ``config.dt``, started at the trim.

    The run starts from the hover trim (registry e*, zero rates) with the controller's initial state
    (for the adaptive laws (9): the initial values (9f)) and holds phase ``sigma``, the frozen
    reference and disturbance (:func:`frozen_scenario`). Its final adaptive gains are the
    ``adaptive="settled"`` values; its final plant state is where a restart (the simulated stability
    edge) begins. Unvalidated and traceable (it is a :func:`~quadswitch_jax.sim.rollout.rollout`).
    """
    frozen = frozen_scenario(scenario, sigma, t_trim=t_trim, disturbance=disturbance)
    e_star = static_error(frozen, config, sigma)
    start = dataclasses.replace(frozen, initial=hover_plant(frozen, config, e_star))
    n = max(1, int(round(settle_time / config.dt)))
    run_config = dataclasses.replace(config, t_final=n * config.dt, save_every=n, metrics_start=0.0)
    return rollout_jit(start, config=run_config, observer=NULL_OBSERVER).final


def static_error(frozen: Scenario, config: SimConfig, sigma: int) -> jax.Array:
    """e* = (e_z*, 0, 0, 0) with e_z* from the controller registry's ``static_error`` (docs/model.md)."""
    controller = CONTROLLERS[config.controller]
    e_z = controller.static_error(frozen, sigma, controller_mode(config, sigma))
    dtype = jnp.asarray(frozen.reference.offset).dtype
    return jnp.zeros(4, dtype).at[0].set(jnp.asarray(e_z, dtype))


def trim_point(scenario: Scenario, config: SimConfig, sigma: int, *, adaptive="initial", t_trim: float = 0.0,
               disturbance: str = "off", settle_time: float = DEFAULT_SETTLE_TIME) -> Trim:
    """The trim x* of phase ``sigma`` (0-based) for ``config`` (module docstring).

    Traceable in the scenario's values (gradients of anything built on it flow into the gains through
    e_z* = -m g / (D_z K1) and the adaptive values); options are checked here, before tracing.

    Args:
        scenario: one (unbatched) scenario.
        config: the configuration the one-step map is built for.
        sigma: 0-based payload phase.
        adaptive: ``"initial"`` (9f), ``"settled"`` (constant-phase run, :func:`settle_run`), ``"run_end"``
            (end of the scenario's own run) or an explicit ``AdaptiveState``; ignored by non-adaptive controllers.
        t_trim: s, where the reference (and the held disturbance) are frozen.
        disturbance: ``"off"`` or ``"trim"``.
        settle_time: s, the length of the settling run of ``adaptive="settled"``.
    """
    sigma = check_sigma(scenario, sigma)
    check_options(adaptive=adaptive, disturbance=disturbance, t_trim=t_trim, settle_time=settle_time)
    frozen = frozen_scenario(scenario, sigma, t_trim=t_trim, disturbance=disturbance)
    controller = CONTROLLERS[config.controller]
    e_star = static_error(frozen, config, sigma)
    plant = hover_plant(frozen, config, e_star)
    if controller.adaptive:
        if isinstance(adaptive, AdaptiveState):
            ctrl = adaptive
        elif adaptive == "initial":
            ctrl = scenario.adaptive_init
        elif adaptive == "settled":
            ctrl = settle_run(scenario, config, sigma, t_trim=t_trim, disturbance=disturbance,
                              settle_time=settle_time).controller
        else:  # "run_end"
            full = dataclasses.replace(config, save_every=config.n_steps)
            ctrl = rollout_jit(scenario, config=full, observer=NULL_OBSERVER).final.controller
    else:
        ctrl = controller.init(frozen) if controller.trim_state is None else controller.trim_state(frozen, sigma, e_star)
    state = dataclasses.replace(initial_state(frozen, config), plant=plant, controller=ctrl)
    if config.actuation == "rotors":  # the rotors at the steady command that holds the trim
        out, _ = controller.step(ctrl, trim_measurement(plant, frozen, config), frozen, derive(frozen, config.dt),
                                 controller_mode(config, sigma), config.dt)
        state = dataclasses.replace(state, rotor_thrust=rotor_command(out.tau, frozen.actuator))
    return Trim(frozen, state, e_star)


def trim_terms(trim: Trim, config: SimConfig, sigma: int):
    """The controller's output at the trim (``ControlOutput``: tau, ||r||, rho of (8), ||xi||)."""
    controller = CONTROLLERS[config.controller]
    out, _ = controller.step(trim.state.controller, trim_measurement(trim.state.plant, trim.scenario, config), trim.scenario,
                             derive(trim.scenario, config.dt), controller_mode(config, sigma), config.dt)
    return out
