"""Parameter pytrees (traced), the static simulation config, and their validation.

Three kinds of data are kept apart (see ``STYLE.md``):

* **params** -- frozen dataclasses registered as pytrees; every field is an array leaf that may be
  vmapped over or differentiated (gains, masses, inertias, disturbance amplitudes, schedules);
* **state** -- in :mod:`quadswitch_jax.state`;
* **config** -- :class:`SimConfig`, hashable, no arrays: step, horizon, integrator, timing.

Subsystems (payload phases) sigma = 1..N of the paper are stacked on a leading ``(N, ...)`` axis and
indexed 0..N-1 inside the code; files, the CLI and plots use the paper's 1-based ids.

Validation (:func:`validate_scenario`, :func:`validate_config`) runs in plain NumPy before anything
is traced, and raises ``ValueError`` naming the parameter, the constraint and the value. Leaves may
carry leading batch axes (a batch of variants); the checks apply to every variant.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.linalg import lyapunov_bounds
from quadswitch_jax.state import AdaptiveState, PlantState
from quadswitch_jax.switching import Schedule, validate_schedule


def _pytree(cls):
    return jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))


@_pytree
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


@_pytree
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


@_pytree
class DisturbanceParams:
    """External disturbance d(t) of (1), in q-coordinates (z along the body z-axis, N; roll and
    pitch as forces at the arm, N; yaw as a torque, N m).

    d_i(t) = sine_amplitude_i sin(sine_frequency_i t) + pulse_height_i [pulse_start <= t < pulse_start + pulse_width]

    Attributes:
        sine_amplitude: ``(4,)`` amplitude of the sinusoid per channel.
        sine_frequency: ``(4,)`` rad/s.
        pulse_height: ``(4,)`` height of the rectangular pulse per channel (Fig. 4: the yaw channel).
        pulse_start: ``()`` s.
        pulse_width: ``()`` s, >= 0.
    """

    sine_amplitude: jax.Array
    sine_frequency: jax.Array
    pulse_height: jax.Array
    pulse_start: jax.Array
    pulse_width: jax.Array


@_pytree
class ReferenceParams:
    """Desired trajectory q_d(t) = offset + amplitude sin(frequency t) per actuated coordinate
    (z in m; phi, theta, psi in rad). Paper: z_d = 2 + sin(0.1 t), attitudes 0.

    Attributes:
        offset: ``(4,)``.
        amplitude: ``(4,)``.
        frequency: ``(4,)`` rad/s.
    """

    offset: jax.Array
    amplitude: jax.Array
    frequency: jax.Array


def _zeros(*shape):
    return lambda: jnp.zeros(shape)


@_pytree
class BaselineGains:
    """Design of the baseline controllers (``SimConfig.controller`` = ``"pd"`` or ``"pid"``): gains in
    acceleration units per actuated coordinate q = (z, phi, theta, psi), and the nominal body they were
    designed for (fixed: sweeps that perturb the vehicle leave it alone). Defaults: the PD part of the
    paper's phase-1 design (K1 = 120, K2 = 100), a small integral gain, and the paper's phase-1 body.

    Attributes:
        kp: ``(4,)`` 1/s^2, proportional gain.
        kd: ``(4,)`` 1/s, derivative gain.
        ki: ``(4,)`` 1/s^3, integral gain (PID only).
        integral_limit: ``(4,)`` anti-windup clamp on |integral of e| (m s for z, rad s for angles), > 0:
            the integral's authority is ki * integral_limit (5 m/s^2 on z by default, so the PID removes
            the static error of payloads within 0.49-1.51 x the nominal mass).
        nominal_mass: ``()`` kg, the mass the baselines assume (paper phase 1: 1.5).
        nominal_inertia: ``(3,)`` kg m^2, the (Ixx, Iyy, Izz) they assume (paper phase 1).
    """

    kp: jax.Array = dataclasses.field(default_factory=lambda: jnp.full(4, 120.0))
    kd: jax.Array = dataclasses.field(default_factory=lambda: jnp.full(4, 100.0))
    ki: jax.Array = dataclasses.field(default_factory=lambda: jnp.full(4, 50.0))
    integral_limit: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray([0.1, 0.01, 0.01, 0.01]))
    nominal_mass: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(1.5))
    nominal_inertia: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray([1.69e-5, 1.69e-5, 3.38e-5]))


@_pytree
class SensorParams:
    """Measurement model (``SimConfig.sensors = "noisy"``): what the controller sees is the truth plus
    a constant bias and white Gaussian noise, drawn from ``jax.random.key(seed)`` folded with the step.
    Defaults are zero (a noisy run with these defaults has the ideal run's states, bit for bit).

    Attributes:
        accel_noise_std: ``(4,)`` std of the noise on the measured q'' (m/s^2, rad/s^2), >= 0.
        accel_bias: ``(4,)`` constant bias on the measured q''.
        state_noise_std: ``(12,)`` std of the noise on the fed-back state (position m, Euler angles rad,
            velocity m/s, Euler rates rad/s; 3 each), >= 0.
        seed: ``()`` int32, seed of the noise (vmap over it for independent realisations).
    """

    accel_noise_std: jax.Array = dataclasses.field(default_factory=_zeros(4))
    accel_bias: jax.Array = dataclasses.field(default_factory=_zeros(4))
    state_noise_std: jax.Array = dataclasses.field(default_factory=_zeros(12))
    seed: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros((), jnp.int32))


@_pytree
class ActuatorParams:
    """Actuator limits (``SimConfig.actuation = "limits"``) and the rotor model (``"rotors"``).

    Rotors in a + configuration: 1 on +x, 2 on +y, 3 on -x, 4 on -y; T = sum f_i, tau_phi = f2 - f4,
    tau_theta = f3 - f1 (forces at the arm, as in (A1b)), tau_psi = c (f1 - f2 + f3 - f4).
    The two models are separate: the box of ``"limits"`` admits wrenches four rotors cannot make (full
    thrust with full torque; |tau_psi| up to 0.5 N m where the rotors give at most c T).

    Attributes:
        thrust_min: ``()`` N, lower limit of T (``"limits"``), >= 0.
        thrust_max: ``()`` N, upper limit of T (``"limits"``), above the heaviest hover weight.
        torque_max: ``(3,)`` limits of |tau_phi|, |tau_theta| (N at the arm) and |tau_psi| (N m), > 0.
        rotor_thrust_max: ``()`` N, per-rotor thrust limit (``"rotors"``); 4 of them lift the heaviest phase.
        yaw_coefficient: ``()`` m, c: rotor drag torque per newton of thrust, > 0.
        motor_time_constant: ``()`` s, first-order lag of each rotor's thrust (0: no lag), >= 0.
    """

    thrust_min: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(0.0))
    thrust_max: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(40.0))
    torque_max: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray([5.0, 5.0, 0.5]))
    rotor_thrust_max: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(10.0))
    yaw_coefficient: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(0.016))
    motor_time_constant: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(0.02))


@_pytree
class LateralParams:
    """Outer loop for lateral station-keeping (``SimConfig.lateral = True``): a PD on (x, y) gives a
    desired horizontal acceleration, turned into roll/pitch references (bounded tilt) for the inner loop.

    Attributes:
        position_ref: ``(2,)`` m, (x_d, y_d) to hold.
        kp: ``(2,)`` 1/s^2.
        kd: ``(2,)`` 1/s.
        max_tilt: ``()`` rad, bound on the commanded |phi_d|, |theta_d|, in (0, pi/2).
    """

    position_ref: jax.Array = dataclasses.field(default_factory=_zeros(2))
    kp: jax.Array = dataclasses.field(default_factory=lambda: jnp.full(2, 0.02))
    kd: jax.Array = dataclasses.field(default_factory=lambda: jnp.full(2, 0.2))
    max_tilt: jax.Array = dataclasses.field(default_factory=lambda: jnp.asarray(0.2))


@_pytree
class Scenario:
    """Everything traced that defines one closed-loop run (one *variant*).

    ``adaptive_init`` holds the initial gains (9f) of every subsystem (theta_hat(0) ``(N, 4)`` > 0,
    zeta(0) > eps_bar, gamma(0) > eps); ``initial`` the plant state at t = 0.
    ``plant_schedule`` is the payload phase of the plant; ``controller_schedule`` is the subsystem
    the controller believes active. They are usually equal; they differ for a detection delay or a
    controller that never switches.
    ``baseline``, ``sensor``, ``actuator`` and ``lateral`` are read only by the options of
    :class:`SimConfig` that use them (``controller``, ``sensors``, ``actuation``, ``lateral``).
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

    @property
    def n_subsystems(self) -> int:
        return int(np.shape(self.vehicle.mass)[-1])


INTEGRATORS = ("rk2", "rk4", "euler")
TIMINGS = ("zoh", "continuous")
ACCEL_MODELS = ("previous_step", "none")
CONTROLLERS = ("switched_adaptive", "single_mode_adaptive", "pd", "pid")
PLANTS = ("paper", "rigid_body")
ACTUATIONS = ("ideal", "limits", "rotors")
SENSORS = ("ideal", "noisy")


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
            sampling itself changes); see the README's step study.
        timing: ``"zoh"`` -- controller and adaptive-law rates evaluated once per step from the
            sampled state and held (a digital controller); ``"continuous"`` -- controller and
            adaptive laws evaluated in every integrator stage (the paper's continuous-time reading).
        accel: how q'' of (8), (9b), (9c) is measured: ``"previous_step"`` -- the plant's q'' at the
            end of the previous step (breaks the algebraic loop causally); ``"none"`` -- q'' = 0
            (the theta_3 term is then inert).
        metrics_start: s; errors before this time are the transient and are left out of the
            streaming metrics (RMS, max |e|).
        divergence_bound: a variant whose ||xi|| exceeds this, or whose state turns non-finite, is
            flagged diverged and frozen at its last state.
        checkpoint: rematerialise each saved chunk of steps in reverse mode (``jax.checkpoint``),
            so gradient memory grows with the number of saves, not of steps.
        unroll: ``lax.scan`` unroll factor of the inner (per-step) loop.
        controller: ``"switched_adaptive"`` (the paper's), ``"single_mode_adaptive"`` (the same law
            with subsystem 1's gains and adaptive state throughout, whatever the schedules say),
            ``"pd"`` (fixed-gain inverse dynamics with the nominal phase-1 mass and inertia) or
            ``"pid"`` (PID on z and attitude with gravity feed-forward); see :mod:`quadswitch_jax.controllers`.
        plant: ``"paper"`` -- (A1) as printed (Euler-angle rates treated as body rates); ``"rigid_body"``
            -- Newton-Euler with body rates and the ZYX Euler-rate kinematics (:mod:`quadswitch_jax.rigid_body`).
        actuation: ``"ideal"`` (tau applied as commanded), ``"limits"`` (T and torques clipped to the
            ``actuator`` limits) or ``"rotors"`` (mixer to four rotor thrusts, per-rotor saturation,
            first-order motor lag; :mod:`quadswitch_jax.actuation`).
        sensors: ``"ideal"`` (the controller sees the true state and q'') or ``"noisy"`` (bias and
            seeded noise of ``scenario.sensor``; :mod:`quadswitch_jax.sensing`).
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
    unroll: int = 1
    controller: str = "switched_adaptive"
    plant: str = "paper"
    actuation: str = "ideal"
    sensors: str = "ideal"
    accel_delay: int = 0
    lateral: bool = False

    @property
    def n_steps(self) -> int:
        return int(round(self.t_final / self.dt))


def validate_config(config: SimConfig) -> None:
    """Raise ``ValueError`` for a config that cannot run."""
    if not (isinstance(config.dt, (int, float)) and math.isfinite(config.dt) and config.dt > 0):
        raise ValueError(f"SimConfig.dt must be a finite number > 0 (seconds); got {config.dt!r}")
    if not (math.isfinite(config.t_final) and config.t_final > 0):
        raise ValueError(f"SimConfig.t_final must be > 0 (seconds); got {config.t_final!r}")
    if config.n_steps < 1:
        raise ValueError(
            f"SimConfig.t_final / dt must give at least one step; got t_final={config.t_final}, dt={config.dt}"
        )
    steps_exact = config.t_final / config.dt
    if abs(steps_exact - config.n_steps) > 1e-6 * max(1.0, steps_exact):
        raise ValueError(
            f"SimConfig.t_final must be a whole number of steps dt; t_final/dt = {steps_exact:.6g} "
            f"(t_final={config.t_final}, dt={config.dt})"
        )
    if not (isinstance(config.substeps, int) and config.substeps >= 1):
        raise ValueError(f"SimConfig.substeps must be an integer >= 1; got {config.substeps!r}")
    if config.substeps > 1 and config.timing != "zoh":
        raise ValueError("SimConfig.substeps > 1 needs timing='zoh' (the continuous timing has no held control)")
    if not (isinstance(config.save_every, int) and config.save_every >= 1):
        raise ValueError(f"SimConfig.save_every must be an integer >= 1; got {config.save_every!r}")
    for name, allowed in (("integrator", INTEGRATORS), ("timing", TIMINGS), ("accel", ACCEL_MODELS),
                          ("controller", CONTROLLERS), ("plant", PLANTS), ("actuation", ACTUATIONS),
                          ("sensors", SENSORS)):
        value = getattr(config, name)
        if value not in allowed:
            raise ValueError(f"SimConfig.{name} must be one of {allowed}; got {value!r}")
    if not (isinstance(config.unroll, int) and config.unroll >= 1):
        raise ValueError(f"SimConfig.unroll must be an integer >= 1; got {config.unroll!r}")
    if not (isinstance(config.accel_delay, int) and config.accel_delay >= 0):
        raise ValueError(f"SimConfig.accel_delay must be an integer >= 0 (control steps); got {config.accel_delay!r}")
    if not isinstance(config.lateral, bool):
        raise ValueError(f"SimConfig.lateral must be True or False; got {config.lateral!r}")
    if config.timing == "continuous":
        plain = {"controller": ("switched_adaptive", "single_mode_adaptive"), "actuation": ("ideal",),
                 "sensors": ("ideal",), "accel_delay": (0,), "lateral": (False,)}
        for name, allowed in plain.items():
            if getattr(config, name) not in allowed:
                raise ValueError(f"SimConfig.timing='continuous' supports only {name} in {allowed} "
                                 f"(the realism options are sampled-data models); got {getattr(config, name)!r}")
    if not config.divergence_bound > 0:
        raise ValueError(f"SimConfig.divergence_bound must be > 0; got {config.divergence_bound!r}")
    if not (math.isfinite(config.metrics_start) and config.metrics_start >= 0):
        raise ValueError(f"SimConfig.metrics_start must be >= 0 (seconds); got {config.metrics_start!r}")


class PhysicalPlausibilityWarning(UserWarning):
    """Parameters that no physical rigid body has (accepted, e.g. the paper's own inertias)."""


def _arr(x) -> np.ndarray:
    return np.asarray(jax.device_get(x), dtype=np.float64)


def _check_shape(name: str, value, trailing: tuple[int, ...]) -> np.ndarray:
    a = _arr(value)
    if a.ndim < len(trailing) or (trailing and a.shape[a.ndim - len(trailing):] != trailing):
        raise ValueError(f"{name} must have trailing shape {trailing} (with optional batch axes); got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite; got {a}")
    return a


def _check_positive(name: str, a: np.ndarray, what: str = "> 0") -> None:
    if not np.all(a > 0):
        raise ValueError(f"{name} must be {what} (every entry); got min {a.min():.6g} in {np.array2string(a, precision=6)}")


def validate_scenario(scenario: Scenario) -> None:
    """Check a scenario (or a batch of them) before tracing; warn on non-physical inertias.

    Raises:
        ValueError: naming the parameter and the broken constraint: non-positive mass or inertia,
            non-positive-definite K1, K2, Q, D, alpha violating (9e), initial gains violating (9f),
            boundary layer <= 0, kappa fraction outside (0, 1), a malformed schedule.
    """
    v, g = scenario.vehicle, scenario.gains
    n = int(np.shape(v.mass)[-1]) if np.ndim(v.mass) >= 1 else 0
    if n < 1:
        raise ValueError(f"vehicle.mass must have shape (N,) with N >= 1 subsystems; got shape {np.shape(v.mass)}")
    mass = _check_shape("vehicle.mass", v.mass, (n,))
    inertia = _check_shape("vehicle.inertia", v.inertia, (n, 3))
    _check_positive("vehicle.mass (kg)", mass)
    _check_positive("vehicle.inertia (Ixx, Iyy, Izz in kg m^2)", inertia)
    arm = _check_shape("vehicle.arm", v.arm, ())
    _check_positive("vehicle.arm (m)", arm)
    gravity = _check_shape("vehicle.gravity", v.gravity, ())
    if not np.all(gravity >= 0):
        raise ValueError(f"vehicle.gravity must be >= 0 (m/s^2); got {gravity}")
    ixx, iyy, izz = inertia[..., 0], inertia[..., 1], inertia[..., 2]
    slack = 1e-12
    broken = (ixx > iyy + izz + slack) | (iyy > ixx + izz + slack) | (izz > ixx + iyy + slack)
    if np.any(broken):
        ids = sorted({int(i) + 1 for i in np.nonzero(broken)[-1]})
        warnings.warn(
            f"vehicle.inertia of subsystem(s) {ids} breaks the rigid-body triangle inequality "
            "(each principal moment <= sum of the other two): no physical body has it. Accepted "
            "(the paper's phases 2 and 3 do this); sample physical bodies for robustness studies.",
            PhysicalPlausibilityWarning,
            stacklevel=2,
        )

    k1 = _check_shape("gains.k1", g.k1, (n, 4))
    k2 = _check_shape("gains.k2", g.k2, (n, 4))
    qq = _check_shape("gains.q", g.q, (n, 8))
    dd = _check_shape("gains.d", g.d, (n, 4))
    _check_positive("gains.k1 (diagonal of K1, positive definite)", k1)
    _check_positive("gains.k2 (diagonal of K2, positive definite)", k2)
    _check_positive("gains.q (diagonal of Q, positive definite)", qq)
    _check_positive("gains.d (diagonal of D, positive definite)", dd)
    alpha = _check_shape("gains.alpha", g.alpha, (n, 4))
    eps = _check_shape("gains.eps", g.eps, (n,))
    eps_bar = _check_shape("gains.eps_bar", g.eps_bar, (n,))
    _check_positive("gains.eps (epsilon of (9d))", eps)
    _check_positive("gains.eps_bar (epsilon-bar of (9c))", eps_bar)
    varpi = _check_shape("gains.boundary_layer", g.boundary_layer, ())
    _check_positive("gains.boundary_layer (varpi of (5b))", varpi)
    kf = _check_shape("gains.kappa_fraction", g.kappa_fraction, ())
    if not np.all((kf > 0) & (kf < 1)):
        raise ValueError(f"gains.kappa_fraction (kappa / varrho in (10)) must lie in (0, 1); got {kf}")

    bounds = jax.tree.map(np.asarray, lyapunov_bounds(np.asarray(k1), np.asarray(k2), np.asarray(qq)))
    varrho_sigma = bounds.varrho_sigma  # (..., N)
    need = varrho_sigma[..., None] / 2.0
    if not np.all(alpha > need):
        bad = np.argwhere(~(alpha > need))[0]
        raise ValueError(
            "gains.alpha violates (9e) alpha_i > varrho_sigma / 2: "
            f"alpha{list(bad)} = {alpha[tuple(bad)]:.6g} but varrho_sigma / 2 = {need[tuple(bad[:-1]) + (0,)]:.6g} "
            "(varrho_sigma = lambda_min(Q) / lambda_max(P))"
        )

    a0 = scenario.adaptive_init
    th0 = _check_shape("adaptive_init.theta_hat", a0.theta_hat, (n, 4))
    z0 = _check_shape("adaptive_init.zeta", a0.zeta, (n,))
    g0 = _check_shape("adaptive_init.gamma", a0.gamma, (n,))
    _check_positive("adaptive_init.theta_hat (9f: theta_hat(0) > 0)", th0)
    if not np.all(z0 > eps_bar):
        raise ValueError(f"adaptive_init.zeta violates (9f) zeta(0) > eps_bar: zeta(0) = {z0}, eps_bar = {eps_bar}")
    if not np.all(g0 > eps):
        raise ValueError(f"adaptive_init.gamma violates (9f) gamma(0) > eps: gamma(0) = {g0}, eps = {eps}")

    dist = scenario.disturbance
    for name in ("sine_amplitude", "sine_frequency", "pulse_height"):
        _check_shape(f"disturbance.{name}", getattr(dist, name), (4,))
    _check_shape("disturbance.pulse_start", dist.pulse_start, ())
    width = _check_shape("disturbance.pulse_width", dist.pulse_width, ())
    if not np.all(width >= 0):
        raise ValueError(f"disturbance.pulse_width must be >= 0 (s); got {width}")
    ref = scenario.reference
    for name in ("offset", "amplitude", "frequency"):
        _check_shape(f"reference.{name}", getattr(ref, name), (4,))
    init = scenario.initial
    for name in ("position", "euler", "velocity", "euler_rates"):
        _check_shape(f"initial.{name}", getattr(init, name), (3,))
    euler0 = _arr(init.euler)
    if not np.all(np.abs(euler0[..., :2]) < np.pi / 2):
        raise ValueError(
            f"initial.euler roll and pitch must lie in (-pi/2, pi/2) (M(1,1) = m cos(phi) cos(theta) > 0); got {euler0}"
        )
    validate_schedule(scenario.plant_schedule, n, name="plant_schedule")
    validate_schedule(scenario.controller_schedule, n, name="controller_schedule")


def as_dtype(tree, dtype):
    """Cast every floating leaf of a pytree to ``dtype`` (integer leaves, e.g. schedule ids, kept)."""

    def cast(x):
        x = jnp.asarray(x)
        return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree.map(cast, tree)


def _differs_from_default(group, skip=()) -> list[str]:
    default = type(group)()
    return [f.name for f in dataclasses.fields(group) if f.name not in skip
            and not np.allclose(_arr(getattr(group, f.name)), _arr(getattr(default, f.name)), rtol=1e-6, atol=0.0)]


def validate_options(scenario: Scenario, config: SimConfig) -> None:
    """Check the baseline, sensor, actuator and lateral parameters against the options that read them.

    Raises:
        ValueError: a negative noise scale; sensor, actuator or outer-loop parameters changed from
            their defaults while the option that reads them is off (they would be silently ignored);
            actuator limits below the hover thrust of the heaviest phase; non-positive baseline or
            outer-loop gains or nominal body; a tilt bound outside (0, pi/2).

    Warns:
        UserWarning: q'' noise, bias or delay with the PD or PID baseline, which do not feed back q''.
    """
    s = scenario.sensor
    accel_std = _check_shape("sensor.accel_noise_std", s.accel_noise_std, (4,))
    bias = _check_shape("sensor.accel_bias", s.accel_bias, (4,))
    state_std = _check_shape("sensor.state_noise_std", s.state_noise_std, (12,))
    for name, a in (("sensor.accel_noise_std", accel_std), ("sensor.state_noise_std", state_std)):
        if not np.all(a >= 0):
            raise ValueError(f"{name} (a noise standard deviation) must be >= 0; got min {a.min():.6g}")
    for group, option, off in (("sensor", "sensors", "ideal"), ("actuator", "actuation", "ideal"), ("lateral", "lateral", False)):
        if getattr(config, option) == off:
            changed = _differs_from_default(getattr(scenario, group), skip=("seed",))
            if changed:
                raise ValueError(f"scenario.{group} sets {changed} but SimConfig.{option}={off!r} would ignore them; "
                                 f"turn the option on (or leave scenario.{group} at its defaults)")
    if config.controller in ("pd", "pid"):
        ignored = ([f"accel_delay = {config.accel_delay}"] if config.accel_delay else []) + (
            ["sensor.accel_noise_std / accel_bias"] if config.sensors == "noisy" and (np.any(accel_std) or np.any(bias)) else [])
        if ignored:
            warnings.warn(f"the {config.controller} controller does not feed back the measured q'': {', '.join(ignored)} "
                          "change nothing for it (the state noise still applies)", UserWarning, stacklevel=2)

    weight = float(np.max(_arr(scenario.vehicle.mass) * _arr(scenario.vehicle.gravity)[..., None]))
    a = scenario.actuator
    t_min = _check_shape("actuator.thrust_min", a.thrust_min, ())
    t_max = _check_shape("actuator.thrust_max", a.thrust_max, ())
    torque = _check_shape("actuator.torque_max", a.torque_max, (3,))
    rotor = _check_shape("actuator.rotor_thrust_max", a.rotor_thrust_max, ())
    c = _check_shape("actuator.yaw_coefficient", a.yaw_coefficient, ())
    lag = _check_shape("actuator.motor_time_constant", a.motor_time_constant, ())
    if config.actuation == "limits":
        if not np.all(t_min >= 0):
            raise ValueError(f"actuator.thrust_min must be >= 0 (N); got {t_min}")
        if not np.all(t_max > weight):
            raise ValueError(f"actuator.thrust_max must exceed the hover thrust of the heaviest phase, "
                             f"max(m g) = {weight:.4g} N; got {t_max}")
        if not np.all(t_min < weight):
            raise ValueError(f"actuator.thrust_min must be below the hover thrust max(m g) = {weight:.4g} N; got {t_min}")
        _check_positive("actuator.torque_max (|tau_phi|, |tau_theta| in N, |tau_psi| in N m)", torque)
    if config.actuation == "rotors":
        if not np.all(4.0 * rotor > weight):
            raise ValueError(f"actuator.rotor_thrust_max must let four rotors lift the heaviest phase: 4 x "
                             f"rotor_thrust_max > max(m g) = {weight:.4g} N; got {rotor}")
        _check_positive("actuator.yaw_coefficient (m)", c)
        if not np.all(lag >= 0):
            raise ValueError(f"actuator.motor_time_constant must be >= 0 (s); got {lag}")

    if config.controller in ("pd", "pid"):
        b = scenario.baseline
        _check_positive("baseline.kp", _check_shape("baseline.kp", b.kp, (4,)))
        _check_positive("baseline.kd", _check_shape("baseline.kd", b.kd, (4,)))
        ki = _check_shape("baseline.ki", b.ki, (4,))
        if not np.all(ki >= 0):
            raise ValueError(f"baseline.ki must be >= 0; got {ki}")
        _check_positive("baseline.integral_limit", _check_shape("baseline.integral_limit", b.integral_limit, (4,)))
        _check_positive("baseline.nominal_mass (kg)", _check_shape("baseline.nominal_mass", b.nominal_mass, ()))
        _check_positive("baseline.nominal_inertia (kg m^2)", _check_shape("baseline.nominal_inertia", b.nominal_inertia, (3,)))
    if config.lateral:
        lat = scenario.lateral
        _check_shape("lateral.position_ref", lat.position_ref, (2,))
        _check_positive("lateral.kp", _check_shape("lateral.kp", lat.kp, (2,)))
        _check_positive("lateral.kd", _check_shape("lateral.kd", lat.kd, (2,)))
        tilt = _check_shape("lateral.max_tilt", lat.max_tilt, ())
        if not np.all((tilt > 0) & (tilt < np.pi / 2)):
            raise ValueError(f"lateral.max_tilt must lie in (0, pi/2) rad; got {tilt}")
