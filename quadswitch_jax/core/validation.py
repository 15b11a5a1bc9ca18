"""Validation of a scenario and a config before anything is traced.

Every entry point with concrete values (``simulate``, ``rollout`` outside a trace, sweeps, tuning, the
CLI) runs these in plain NumPy; each raises ``ValueError`` naming the parameter, the rule and the
value. Leaves may carry leading batch axes (a batch of variants): the checks apply to every variant.
The checks of an option group live beside the code that reads it (``validate_sensor``,
``validate_actuator``, ``validate_lateral`` in :mod:`quadswitch_jax.realism`, each controller's
``validate`` in its registry record); :func:`validate_options` calls them.
"""

from __future__ import annotations

import math
import warnings

import jax
import numpy as np

from quadswitch_jax.controllers import CONTROLLERS
from quadswitch_jax.core.checks import (
    arr,
    check_positive,
    check_shape,
    differs_from_default,
)
from quadswitch_jax.core.integrators import INTEGRATORS
from quadswitch_jax.core.linalg import lyapunov_bounds
from quadswitch_jax.core.params import (
    ACCEL_MODELS,
    TIMINGS,
    PhysicalPlausibilityWarning,
    Scenario,
    SimConfig,
)
from quadswitch_jax.core.profiles import (
    validate_disturbance_profile,
    validate_reference_profile,
)
from quadswitch_jax.core.switching import validate_schedule
from quadswitch_jax.plants import PLANTS
from quadswitch_jax.realism.actuation import ACTUATIONS, validate_actuator
from quadswitch_jax.realism.lateral import validate_lateral
from quadswitch_jax.realism.sensing import SENSORS, validate_sensor

# The sign rules of the leaves, one table: the checks below and the sweep's check of a distribution's
# support (a leaf that must stay > 0 cannot be drawn from a normal) both read it; a test checks that
# every listed leaf is refused by the validators at a value that breaks its rule.
POSITIVE_LEAVES = frozenset({
    "vehicle.mass", "vehicle.inertia", "vehicle.arm", "gains.k1", "gains.k2", "gains.q", "gains.d", "gains.alpha",
    "gains.eps", "gains.eps_bar", "gains.boundary_layer", "gains.kappa_fraction", "adaptive_init.theta_hat",
    "adaptive_init.zeta", "adaptive_init.gamma", "baseline.kp", "baseline.kd", "baseline.integral_limit",
    "actuator.torque_max", "actuator.yaw_coefficient", "lateral.kp", "lateral.kd", "lateral.max_tilt",
    "disturbance.gust_frequency"})
"""Leaves that must stay > 0."""
NONNEGATIVE_LEAVES = frozenset({
    "vehicle.gravity", "disturbance.pulse_width", "sensor.accel_noise_std", "sensor.state_noise_std",
    "actuator.motor_time_constant", "baseline.ki", "disturbance.window_width", "disturbance.gust_std",
    "disturbance.gust_time_scale"})
"""Leaves that must stay >= 0."""

OPTION_GROUPS = (("sensor", "sensors", "ideal"), ("actuator", "actuation", "ideal"), ("lateral", "lateral", False))
"""(Scenario group, the SimConfig option that reads it, the option's value that leaves it unread)."""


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
    for name, allowed in (("integrator", tuple(INTEGRATORS)), ("timing", TIMINGS), ("accel", ACCEL_MODELS),
                          ("controller", tuple(CONTROLLERS)), ("plant", tuple(PLANTS)), ("actuation", ACTUATIONS),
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
        plain = {"controller": tuple(name for name, c in CONTROLLERS.items() if c.adaptive), "actuation": ("ideal",),
                 "sensors": ("ideal",), "accel_delay": (0,), "lateral": (False,)}
        for name, allowed in plain.items():
            if getattr(config, name) not in allowed:
                raise ValueError(f"SimConfig.timing='continuous' supports only {name} in {allowed} "
                                 f"(the realism options are sampled-data models); got {getattr(config, name)!r}")
    if not config.divergence_bound > 0:
        raise ValueError(f"SimConfig.divergence_bound must be > 0; got {config.divergence_bound!r}")
    if not (math.isfinite(config.metrics_start) and config.metrics_start >= 0):
        raise ValueError(f"SimConfig.metrics_start must be >= 0 (seconds); got {config.metrics_start!r}")


def validate_scenario(scenario: Scenario) -> None:
    """Check a scenario (or a batch of them) before tracing; warn on non-physical inertias.

    Raises:
        ValueError: naming the parameter and the broken constraint: non-positive mass or inertia,
            non-positive-definite K1, K2, Q, D, alpha violating (9e), initial gains violating (9f),
            boundary layer <= 0, kappa fraction outside (0, 1), a malformed schedule, a malformed
            reference or disturbance profile table (:mod:`quadswitch_jax.core.profiles`).
    """
    v, g = scenario.vehicle, scenario.gains
    n = int(np.shape(v.mass)[-1]) if np.ndim(v.mass) >= 1 else 0
    if n < 1:
        raise ValueError(f"vehicle.mass must have shape (N,) with N >= 1 subsystems; got shape {np.shape(v.mass)}")
    mass = check_shape("vehicle.mass", v.mass, (n,))
    inertia = check_shape("vehicle.inertia", v.inertia, (n, 3))
    check_positive("vehicle.mass (kg)", mass)
    check_positive("vehicle.inertia (Ixx, Iyy, Izz in kg m^2)", inertia)
    arm = check_shape("vehicle.arm", v.arm, ())
    check_positive("vehicle.arm (m)", arm)
    gravity = check_shape("vehicle.gravity", v.gravity, ())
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

    k1 = check_shape("gains.k1", g.k1, (n, 4))
    k2 = check_shape("gains.k2", g.k2, (n, 4))
    qq = check_shape("gains.q", g.q, (n, 8))
    dd = check_shape("gains.d", g.d, (n, 4))
    check_positive("gains.k1 (diagonal of K1, positive definite)", k1)
    check_positive("gains.k2 (diagonal of K2, positive definite)", k2)
    check_positive("gains.q (diagonal of Q, positive definite)", qq)
    check_positive("gains.d (diagonal of D, positive definite)", dd)
    alpha = check_shape("gains.alpha", g.alpha, (n, 4))
    eps = check_shape("gains.eps", g.eps, (n,))
    eps_bar = check_shape("gains.eps_bar", g.eps_bar, (n,))
    check_positive("gains.eps (epsilon of (9d))", eps)
    check_positive("gains.eps_bar (epsilon-bar of (9c))", eps_bar)
    varpi = check_shape("gains.boundary_layer", g.boundary_layer, ())
    check_positive("gains.boundary_layer (varpi of (5b))", varpi)
    kf = check_shape("gains.kappa_fraction", g.kappa_fraction, ())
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
    th0 = check_shape("adaptive_init.theta_hat", a0.theta_hat, (n, 4))
    z0 = check_shape("adaptive_init.zeta", a0.zeta, (n,))
    g0 = check_shape("adaptive_init.gamma", a0.gamma, (n,))
    check_positive("adaptive_init.theta_hat (9f: theta_hat(0) > 0)", th0)
    if not np.all(z0 > eps_bar):
        raise ValueError(f"adaptive_init.zeta violates (9f) zeta(0) > eps_bar: zeta(0) = {z0}, eps_bar = {eps_bar}")
    if not np.all(g0 > eps):
        raise ValueError(f"adaptive_init.gamma violates (9f) gamma(0) > eps: gamma(0) = {g0}, eps = {eps}")

    dist = scenario.disturbance
    for name in ("sine_amplitude", "sine_frequency", "pulse_height"):
        check_shape(f"disturbance.{name}", getattr(dist, name), (4,))
    check_shape("disturbance.pulse_start", dist.pulse_start, ())
    width = check_shape("disturbance.pulse_width", dist.pulse_width, ())
    if not np.all(width >= 0):
        raise ValueError(f"disturbance.pulse_width must be >= 0 (s); got {width}")
    validate_disturbance_profile(dist)
    ref = scenario.reference
    for name in ("offset", "amplitude", "frequency"):
        check_shape(f"reference.{name}", getattr(ref, name), (4,))
    validate_reference_profile(ref)
    init = scenario.initial
    for name in ("position", "euler", "velocity", "euler_rates"):
        check_shape(f"initial.{name}", getattr(init, name), (3,))
    euler0 = arr(init.euler)
    if not np.all(np.abs(euler0[..., :2]) < np.pi / 2):
        raise ValueError(
            f"initial.euler roll and pitch must lie in (-pi/2, pi/2) (M(1,1) = m cos(phi) cos(theta) > 0); got {euler0}"
        )
    validate_schedule(scenario.plant_schedule, n, name="plant_schedule")
    validate_schedule(scenario.controller_schedule, n, name="controller_schedule")


def validate_options(scenario: Scenario, config: SimConfig) -> None:
    """Check the baseline, sensor, actuator and lateral parameters against the options that read them.

    Raises:
        ValueError: a negative noise scale; sensor, actuator or outer-loop parameters changed from
            their defaults while the option that reads them is off (they would be silently ignored);
            actuator limits below the hover thrust of the heaviest phase; non-positive baseline or
            outer-loop gains or nominal body; a tilt bound outside (0, pi/2).

    Warns:
        UserWarning: q'' noise, bias or delay with a controller that does not feed back q'' (the baselines).
    """
    accel_std, bias = validate_sensor(scenario.sensor)
    for group, option, off in OPTION_GROUPS:
        if getattr(config, option) == off:
            changed = differs_from_default(getattr(scenario, group), skip=("seed",))
            if changed:
                raise ValueError(f"scenario.{group} sets {changed} but SimConfig.{option}={off!r} would ignore them; "
                                 f"turn the option on (or leave scenario.{group} at its defaults)")
    controller = CONTROLLERS[config.controller]
    if not controller.feeds_back_accel:
        ignored = ([f"accel_delay = {config.accel_delay}"] if config.accel_delay else []) + (
            ["sensor.accel_noise_std / accel_bias"] if config.sensors == "noisy" and (np.any(accel_std) or np.any(bias)) else [])
        if ignored:
            warnings.warn(f"the {config.controller} controller does not feed back the measured q'': {', '.join(ignored)} "
                          "change nothing for it (the state noise still applies)", UserWarning, stacklevel=2)
    weight = float(np.max(arr(scenario.vehicle.mass) * arr(scenario.vehicle.gravity)[..., None]))
    validate_actuator(scenario.actuator, config.actuation, weight)
    controller.validate(scenario, config)
    if config.lateral:
        validate_lateral(scenario.lateral)
