"""Parameter pytrees (traced), the static simulation config, and their validation.

Three kinds of data are kept apart:

* **params** -- frozen dataclasses registered as pytrees; every field is an array leaf that may be
  vmapped over or differentiated (gains, masses, inertias, disturbance amplitudes, schedules);
* **state** -- in :mod:`quadswitch_jax.core.state`;
* **config** -- :class:`SimConfig`, hashable, no arrays: step, horizon, integrator, timing.

Subsystems (payload phases) sigma = 1..N of the paper are stacked on a leading ``(N, ...)`` axis and
indexed 0..N-1 inside the code; files, the CLI and plots use the paper's 1-based ids.

The option groups live beside the code that reads them (``BaselineGains`` in
:mod:`quadswitch_jax.controllers.baselines`, ``SensorParams``, ``ActuatorParams``, ``LateralParams`` in
:mod:`quadswitch_jax.realism`); validation is :mod:`quadswitch_jax.sim.validation`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.controllers.baselines import BaselineGains
from quadswitch_jax.core.checks import leaf, pytree_dataclass
from quadswitch_jax.core.state import AdaptiveState, PlantState
from quadswitch_jax.core.switching import Schedule
from quadswitch_jax.realism.actuation import ActuatorParams
from quadswitch_jax.realism.lateral import LateralParams
from quadswitch_jax.realism.sensing import SensorParams


@pytree_dataclass
class VehicleParams:
    """Rigid-body constants of the plant (A1), one row per subsystem sigma.

    Attributes:
        mass: ``(N,)`` kg, m of each payload phase.
        inertia: ``(N, 3)`` kg m^2, (Ixx, Iyy, Izz) of each phase.
        arm: ``()`` m, arm length l of (A1b) (shared by all phases).
        gravity: ``()`` m/s^2, g (shared).
    """

    mass: jax.Array
    inertia: jax.Array
    arm: jax.Array
    gravity: jax.Array


@pytree_dataclass
class GainParams:
    """Controller design of (4), (5), (8), (9) for each subsystem; diagonal matrices as vectors.

    The error is ordered as q = (z, phi, theta, psi) and xi = (e, e') in R^8.

    Attributes:
        k1: ``(N, 4)`` diagonal of K1_sigma (proportional gains), > 0.
        k2: ``(N, 4)`` diagonal of K2_sigma (derivative gains), > 0.
        q: ``(N, 8)`` diagonal of Q_sigma in A^T P + P A = -Q, > 0.
        d: ``(N, 4)`` diagonal of D_sigma (input scaling of (5a)), > 0.
        alpha: ``(N, 4)`` leakage alpha_{i sigma} of (9a), (9b); (9e) needs alpha > varrho_sigma / 2.
        eps: ``(N,)`` epsilon_sigma of (9d), > 0.
        eps_bar: ``(N,)`` epsilon-bar_sigma of (9c), > 0.
        boundary_layer: ``()`` varpi of (5b), > 0.
        kappa_fraction: ``()`` kappa of (10) as a fraction of varrho, in (0, 1) (paper: 0.9).
    """

    k1: jax.Array
    k2: jax.Array
    q: jax.Array
    d: jax.Array
    alpha: jax.Array
    eps: jax.Array
    eps_bar: jax.Array
    boundary_layer: jax.Array
    kappa_fraction: jax.Array


TABLE = {"table": True}
"""Field metadata of a profile table: a leaf whose leading axis counts its terms (knots, sinusoids,
windows, gust sources), empty by default; a scenario file gives its rows (``sim.scenario_files`` keeps the file's shape)."""


def _table(*shape, dtype=None):
    """An empty profile table: a field whose default has 0 rows (it adds no operations)."""
    return dataclasses.field(default_factory=lambda: leaf(np.zeros(shape), dtype), metadata=TABLE)


def table_fields(group) -> tuple[str, ...]:
    """The names of the profile-table fields of a parameter group (a dataclass instance or class)."""
    return tuple(f.name for f in dataclasses.fields(group) if f.metadata.get("table"))


@pytree_dataclass
class DisturbanceParams:
    """External disturbance d(t) of (1), in q-coordinates (z along the body z-axis, N; roll and
    pitch as forces at the arm, N; yaw as a torque, N m).

    d_i(t) = sine_amplitude_i sin(sine_frequency_i t) + pulse_height_i [pulse_start <= t < pulse_start + pulse_width]
    plus the profile tables (empty by default, adding nothing; :mod:`quadswitch_jax.core.profiles`,
    docs/missions.md): a sum of sinusoids, any number of pulse windows, a Dryden-shaped gust.

    Attributes:
        sine_amplitude: ``(4,)`` amplitude of the sinusoid per channel.
        sine_frequency: ``(4,)`` rad/s.
        pulse_height: ``(4,)`` height of the rectangular pulse per channel (Fig. 4: the yaw channel).
        pulse_start: ``()`` s.
        pulse_width: ``()`` s, >= 0.
        harmonic_amplitude, harmonic_frequency, harmonic_phase: ``(S, 4)`` sum_s A sin(w t + phase)
            (rad/s, rad).
        window_start, window_width: ``(P,)`` s (width >= 0); window_height: ``(P, 4)``: sum_p height_p
            on [start_p, start_p + width_p).
        gust_std: ``(M, 4)`` >= 0, standard deviation of gust source m per channel; gust_time_scale:
            ``(M,)`` s >= 0, tau = L / V of its Dryden spectrum 1 / (1 + (tau w)^2); gust_seed: ``(M,)``
            int32, its phases; gust_frequency: ``(G,)`` rad/s > 0, increasing, the grid of its cosines.
    """

    sine_amplitude: jax.Array
    sine_frequency: jax.Array
    pulse_height: jax.Array
    pulse_start: jax.Array
    pulse_width: jax.Array
    harmonic_amplitude: jax.Array = _table(0, 4)
    harmonic_frequency: jax.Array = _table(0, 4)
    harmonic_phase: jax.Array = _table(0, 4)
    window_start: jax.Array = _table(0)
    window_width: jax.Array = _table(0)
    window_height: jax.Array = _table(0, 4)
    gust_std: jax.Array = _table(0, 4)
    gust_time_scale: jax.Array = _table(0)
    gust_seed: jax.Array = _table(0, dtype=jnp.int32)
    gust_frequency: jax.Array = _table(0)


@pytree_dataclass
class ReferenceParams:
    """Desired trajectory q_d(t) = offset + amplitude sin(frequency t) per actuated coordinate
    (z in m; phi, theta, psi in rad), plus a sum of sinusoids and a knot profile (tables, empty by
    default, adding nothing; :mod:`quadswitch_jax.core.profiles`, docs/missions.md).
    Paper: z_d = 2 + sin(0.1 t), attitudes 0.

    Attributes:
        offset: ``(4,)``.
        amplitude: ``(4,)``.
        frequency: ``(4,)`` rad/s.
        harmonic_amplitude, harmonic_frequency, harmonic_phase: ``(S, 4)`` sum_s A sin(w t + phase).
        knot_time: ``(K,)`` s, strictly increasing; knot_value: ``(K, 4)`` q_d at the knots;
            segment_kind: ``(K-1,)`` int32, 0 hold, 1 linear, 2 quintic (minimum jerk).
    """

    offset: jax.Array
    amplitude: jax.Array
    frequency: jax.Array
    harmonic_amplitude: jax.Array = _table(0, 4)
    harmonic_frequency: jax.Array = _table(0, 4)
    harmonic_phase: jax.Array = _table(0, 4)
    knot_time: jax.Array = _table(0)
    knot_value: jax.Array = _table(0, 4)
    segment_kind: jax.Array = _table(0, dtype=jnp.int32)


@pytree_dataclass
class Scenario:
    """Everything traced that defines one closed-loop run (one *variant*).

    ``adaptive_init`` holds the initial gains (9f) of every subsystem (theta_hat(0) ``(N, 4)`` > 0,
    zeta(0) > eps_bar, gamma(0) > eps); ``initial`` the plant state at t = 0.
    ``plant_schedule`` is the payload phase of the plant; ``controller_schedule`` is the subsystem
    the controller believes active. They are usually equal; they differ for a detection delay or a
    controller that never switches.
    ``baseline``, ``sensor``, ``actuator`` and ``lateral`` are read only by the options of
    :class:`SimConfig` that use them (``controller``, ``sensors``, ``actuation``, ``lateral``).
    ``custom`` holds the parameter groups of controllers registered with a group of their own
    (``Controller.gains_type``), by group name; a group it does not hold has its type's defaults
    (read every group through :func:`parameter_group`, set one with :func:`with_parameter_group`).
    """

    vehicle: VehicleParams
    gains: GainParams
    adaptive_init: AdaptiveState
    disturbance: DisturbanceParams
    reference: ReferenceParams
    initial: PlantState
    plant_schedule: Schedule
    controller_schedule: Schedule
    baseline: BaselineGains = dataclasses.field(default_factory=BaselineGains)
    sensor: SensorParams = dataclasses.field(default_factory=SensorParams)
    actuator: ActuatorParams = dataclasses.field(default_factory=ActuatorParams)
    lateral: LateralParams = dataclasses.field(default_factory=LateralParams)
    custom: dict = dataclasses.field(default_factory=dict)

    @property
    def n_subsystems(self) -> int:
        return int(np.shape(self.vehicle.mass)[-1])


SCHEDULES = ("plant_schedule", "controller_schedule")
"""The Scenario fields that are switching signals."""
PARAMETER_GROUPS = tuple(f.name for f in dataclasses.fields(Scenario) if f.name not in SCHEDULES + ("custom",))
"""The Scenario fields that are parameter groups (vehicle, gains, ..., lateral), in field order."""


def custom_groups() -> dict:
    """``{group name: the Controller record that owns it}`` of the registered controllers that keep their design
    in a group of their own (``Controller.gains_type``; ``Scenario.custom``)."""
    from quadswitch_jax.registry import CONTROLLERS

    owners = {}
    for name in CONTROLLERS:
        c = CONTROLLERS[name]
        if c.gains_type is not None:
            owners.setdefault(c.gains_group, c)
    return owners


def parameter_group(scenario: Scenario, name: str):
    """The parameter group ``name`` of ``scenario``: a Scenario field, or a registered controller's own group
    (``scenario.custom[name]``, else its type's defaults). ``ValueError`` for an unknown name."""
    if name in PARAMETER_GROUPS:
        return getattr(scenario, name)
    if name in scenario.custom:
        return scenario.custom[name]
    groups = custom_groups()
    if name not in groups:
        raise ValueError(f"unknown parameter group {name!r}; known: {list(PARAMETER_GROUPS) + list(groups)}")
    return as_dtype(groups[name].gains_type(), jnp.asarray(scenario.vehicle.mass).dtype)  # the scenario's float width


def with_controller_group(scenario: Scenario, controller: str) -> Scenario:
    """``scenario`` holding the parameter group of the named controller: unchanged for a Scenario field or a
    group ``scenario.custom`` holds already, else with that group's defaults in ``scenario.custom`` (so that
    sweeps and the tuner, which vary or replace the group's leaves, see it in the base scenario's tree)."""
    from quadswitch_jax.registry import CONTROLLERS

    group = CONTROLLERS[controller].gains_group
    if group in PARAMETER_GROUPS or group in scenario.custom:
        return scenario
    return with_parameter_group(scenario, group, parameter_group(scenario, group))


def with_parameter_group(scenario: Scenario, name: str, value) -> Scenario:
    """``scenario`` with parameter group ``name`` (a Scenario field or a registered controller's own) set to ``value``."""
    if name in PARAMETER_GROUPS:
        return dataclasses.replace(scenario, **{name: value})
    parameter_group(scenario, name)  # a known group
    return dataclasses.replace(scenario, custom={**scenario.custom, name: value})

TIMINGS = ("zoh", "continuous")
ACCEL_MODELS = ("previous_step", "none")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static (hashable) configuration of a rollout; changing it recompiles.

    Attributes:
        dt: control period in s: the controller samples, and holds tau, once per dt.
        substeps: integrator steps per control period for the plant (zero-order hold only); the
            integration step is dt / substeps.
        t_final: horizon in s; the number of steps is ``round(t_final / dt)``.
        save_every: record the state every this many steps (decimated trajectory).
        integrator: ``"rk2"`` (Heun, the default), ``"rk4"`` or ``"euler"``. At dt = 1 ms RK2 has the
            same stability edge as RK4 (the sampled controller sets it); its plant-integration error is
            1e-8 m on z (below float32 rounding) and 4e-4 deg on attitude (6x below what the 1 kHz
            sampling itself changes); see docs/step_study.md.
        timing: ``"zoh"`` -- controller and adaptive-law rates evaluated once per step from the
            sampled state and held (a digital controller); ``"continuous"`` -- the controller's law and
            its state's rates (``Controller.rates``: the adaptive laws have them) evaluated in every
            integrator stage (the paper's continuous-time reading).
        accel: how q'' of (8), (9b), (9c) is measured: ``"previous_step"`` -- the plant's q'' at the
            end of the previous step (breaks the algebraic loop causally); ``"none"`` -- q'' = 0
            (the theta_3 term is then inert).
        metrics_start: s; errors before this time are the transient and are left out of the
            streaming metrics (RMS, max |e|).
        divergence_bound: a variant whose ||xi|| exceeds this, or whose state turns non-finite, is
            flagged diverged and frozen at its last state.
        checkpoint: rematerialise each saved chunk of steps in reverse mode (``jax.checkpoint``),
            so gradient memory grows with the number of saves, not of steps.
        gradient_start: s; reverse mode passes no gradient through the state before this time: the run
            up to it counts as a given initial condition for what follows (a truncated backpropagation;
            the values are unchanged). 0: the whole run. The tuner sets it to the start of its objective's
            window (docs/tuning.md: the take-off's chattering made the pathwise gradient meaningless).
        unroll: ``lax.scan`` unroll factor of the inner (per-step) loop.
        controller: ``"switched_adaptive"`` (the paper's), ``"single_mode_adaptive"`` (the same law
            with subsystem 1's gains and adaptive state throughout, whatever the schedules say),
            ``"pd"`` (fixed-gain inverse dynamics with the nominal phase-1 mass and inertia) or
            ``"pid"`` (PID on z and attitude with gravity feed-forward); see :mod:`quadswitch_jax.controllers`.
        plant: ``"paper"`` -- (A1) as printed (Euler-angle rates treated as body rates); ``"rigid_body"``
            -- Newton-Euler with body rates and the ZYX Euler-rate kinematics (:mod:`quadswitch_jax.plants.rigid_body`).
        actuation: ``"ideal"`` (tau applied as commanded), ``"limits"`` (T and torques clipped to the
            ``actuator`` limits) or ``"rotors"`` (mixer to four rotor thrusts, per-rotor saturation,
            first-order motor lag; :mod:`quadswitch_jax.realism.actuation`).
        sensors: ``"ideal"`` (the controller sees the true state and q'') or ``"noisy"`` (bias and
            seeded noise of ``scenario.sensor``; :mod:`quadswitch_jax.realism.sensing`).
        accel_delay: extra delay of the measured q'' in control steps (0: the previous step's q'').
        lateral: close the outer (x, y) loop of ``scenario.lateral`` (off in the paper reproduction).

    The controller rate is 1 / dt; integrate the plant at a finer step with ``substeps`` (e.g. a
    500 Hz controller over a 1 kHz plant: ``dt = 2e-3, substeps = 2``).
    """

    dt: float = 1e-3
    substeps: int = 1
    t_final: float = 60.0
    save_every: int = 10
    integrator: str = "rk2"
    timing: str = "zoh"
    accel: str = "previous_step"
    metrics_start: float = 5.0
    divergence_bound: float = 1e3
    checkpoint: bool = False
    gradient_start: float = 0.0
    unroll: int = 1
    controller: str = "switched_adaptive"
    plant: str = "paper"
    actuation: str = "ideal"
    sensors: str = "ideal"
    accel_delay: int = 0
    lateral: bool = False

    def __post_init__(self):
        # a NumPy scalar (np.float32(1e-3), np.int64(10), ...) becomes the Python number it holds, so that it
        # passes the type checks, hashes and compares as that number does (a static jit argument)
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, np.generic):
                object.__setattr__(self, field.name, value.item())

    @property
    def n_steps(self) -> int:
        return int(round(self.t_final / self.dt))


class PhysicalPlausibilityWarning(UserWarning):
    """Parameters that no physical rigid body has (accepted, e.g. the paper's own inertias)."""


def as_dtype(tree, dtype):
    """Cast every floating leaf of a pytree to ``dtype`` (integer leaves, e.g. schedule ids, kept)."""

    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree.map(cast, tree)
