"""Validation of a scenario and a config before anything is traced.

Every entry point with concrete values (``simulate``, ``rollout`` outside a trace, sweeps, tuning, the
CLI) runs these in plain NumPy; each raises ``ValueError`` naming the parameter, the rule and the
value. Leaves may carry leading batch axes (a batch of variants): the checks apply to every variant.
The checks of an option group live beside the code that reads it (``validate_sensor``,
``validate_actuator``, ``validate_lateral`` in :mod:`quadswitch_jax.realism`, each controller's
``validate`` in its registry record); :func:`validate_options` calls them.

:func:`validate` runs all three on one scenario (or, with ``batched=True``, a batch of variants whose
batched leaves share one leading batch shape); :func:`check_structure` is its first step (every leaf an
array of numbers, bools refused, of the paper's number of dimensions). Inside ``jit``/``vmap``/``grad``
the values are tracers and cannot be checked: call ``validate(scenario, config)`` first, outside the
trace. :func:`invalid_variants` checks a batch of variants at once and says which ones break a rule.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings

import jax
import numpy as np

from quadswitch_jax.controllers import CONTROLLERS
from quadswitch_jax.controllers.baselines import validate_baseline
from quadswitch_jax.core.checks import (
    InvalidValues,
    arr,
    check_positive,
    check_shape,
    differs_from_default,
    require,
)
from quadswitch_jax.core.integrators import INTEGRATORS
from quadswitch_jax.core.linalg import lyapunov_bounds
from quadswitch_jax.sim.params import (
    ACCEL_MODELS,
    PARAMETER_GROUPS,
    SCHEDULES,
    TIMINGS,
    PhysicalPlausibilityWarning,
    Scenario,
    SimConfig,
    custom_groups,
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


MAX_STEPS = 2 ** 31 - 1
"""The most steps a run may have (step counters are 32-bit)."""
CONFIG_TYPES = {f.name: type(f.default) for f in dataclasses.fields(SimConfig)}
"""SimConfig field -> its type (float, int, str or bool: the type of its default)."""


def config_type_error(name: str, value) -> str | None:
    """Why ``value`` is not of the type of SimConfig field ``name`` (None when it is): floats take any
    real number but a bool, ints an integral number but a bool, bools only True/False, strs a string."""
    kind = CONFIG_TYPES[name]
    if kind is bool:
        ok = isinstance(value, (bool, np.bool_))
    elif isinstance(value, (bool, np.bool_)):
        ok = False
    elif kind is int:
        ok = isinstance(value, (int, np.integer))
    elif kind is float:
        ok = isinstance(value, (int, float, np.integer, np.floating))
    else:
        ok = isinstance(value, kind)
    if ok:
        return None
    what = {bool: "True or False (a JSON boolean)", int: "an integer", float: "a number", str: "a string"}[kind]
    return f"SimConfig.{name} must be {what}; got {value!r} ({type(value).__name__})"


def validate_config(config: SimConfig) -> None:
    """Raise ``ValueError`` for a config that cannot run (first the type of every field, then its range)."""
    if not isinstance(config, SimConfig):
        raise ValueError(f"config must be a SimConfig; got {type(config).__name__}")
    for name in CONFIG_TYPES:
        message = config_type_error(name, getattr(config, name))
        if message:
            raise ValueError(message)
    if not (isinstance(config.dt, (int, float)) and math.isfinite(config.dt) and config.dt > 0):
        raise ValueError(f"SimConfig.dt must be a finite number > 0 (seconds); got {config.dt!r}")
    if not (math.isfinite(config.t_final) and config.t_final > 0):
        raise ValueError(f"SimConfig.t_final must be > 0 (seconds); got {config.t_final!r}")
    if not config.t_final / config.dt < MAX_STEPS:
        raise ValueError(f"SimConfig.t_final / dt must give fewer than 2**31 steps (a 32-bit step count); got "
                         f"t_final={config.t_final!r}, dt={config.dt!r} ({config.t_final / config.dt:.3g} steps)")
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
                          ("controller", tuple(CONTROLLERS)), ("plant", tuple(PLANTS)), ("actuation", tuple(ACTUATIONS)),
                          ("sensors", tuple(SENSORS))):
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
        plain = {"controller": tuple(name for name, c in CONTROLLERS.items() if c.rates is not None), "actuation": ("ideal",),
                 "sensors": ("ideal",), "accel_delay": (0,), "lateral": (False,)}
        for name, allowed in plain.items():
            if getattr(config, name) not in allowed:
                why = ("the controllers whose record gives its law's continuous-time rates, Controller.rates"
                       if name == "controller" else "the realism options are sampled-data models")
                raise ValueError(f"SimConfig.timing='continuous' supports only {name} in {allowed} ({why}); "
                                 f"got {getattr(config, name)!r}")
    if not config.divergence_bound > 0:  # NaN refused; inf allowed (never flag divergence by size)
        raise ValueError(f"SimConfig.divergence_bound must be > 0; got {config.divergence_bound!r}")
    if not (math.isfinite(config.metrics_start) and config.metrics_start >= 0):
        raise ValueError(f"SimConfig.metrics_start must be >= 0 (seconds); got {config.metrics_start!r}")
    if not (math.isfinite(config.gradient_start) and config.gradient_start >= 0):
        raise ValueError(f"SimConfig.gradient_start must be a finite number >= 0 (seconds); got {config.gradient_start!r}")


@functools.cache
def _paper() -> Scenario:
    from quadswitch_jax.sim.scenarios import paper_scenario  # scenarios imports params only

    return paper_scenario()


@functools.cache
def _template() -> dict:
    """(group, field) -> (number of dimensions, dtype kind "f" or "i", shape) of one scenario's leaf (the paper's)."""
    paper = _paper()
    out = {}
    for group in PARAMETER_GROUPS + SCHEDULES:
        obj = getattr(paper, group)
        for f in dataclasses.fields(obj):
            a = np.asarray(getattr(obj, f.name))
            out[group, f.name] = (a.ndim, "i" if np.issubdtype(a.dtype, np.integer) else "f", a.shape)
    return out


PER_SUBSYSTEM = {("vehicle", "inertia"): 2, ("gains", "k1"): 2, ("gains", "k2"): 2, ("gains", "q"): 2, ("gains", "d"): 2,
                 ("gains", "alpha"): 2, ("gains", "eps"): 1, ("gains", "eps_bar"): 1, ("adaptive_init", "theta_hat"): 2,
                 ("adaptive_init", "zeta"): 1, ("adaptive_init", "gamma"): 1}
"""Leaves with one row per subsystem (besides vehicle.mass, which sets N): their number of dimensions."""


def _is_tracer(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def is_concrete(*trees) -> bool:
    """True when no leaf of ``trees`` is a tracer (the values can be checked: outside jit/vmap/grad)."""
    return not any(_is_tracer(x) for t in trees for x in jax.tree.leaves(t))


def check_structure(scenario: Scenario, *, batched: bool = False) -> tuple[int, ...]:
    """Check that every leaf of ``scenario`` is an array of numbers (integers where the paper's is), not a
    bool, with the paper's number of dimensions; one scenario (``batched=False``) has no leading batch axes,
    a batch (``batched=True``) one leading batch shape shared by every batched leaf. Returns that shape.

    Raises:
        ValueError: naming the leaf, its shape or type, and the rule.
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario; got {type(scenario).__name__}")
    template = _template()
    leaves = []  # (value, path, template) of every leaf
    for group in PARAMETER_GROUPS + SCHEDULES:
        obj = getattr(scenario, group)
        fields = [f.name for f in dataclasses.fields(obj)] if dataclasses.is_dataclass(obj) else None
        expected = [name for (g, name) in template if g == group]
        if fields != expected:
            raise ValueError(f"scenario.{group} must be a {type(getattr(_paper(), group)).__name__}; got {obj!r:.80}")
        leaves += [(getattr(obj, name), f"{group}.{name}", template[group, name], "the paper's") for name in fields]
    own = custom_groups()  # registered controllers' own groups: each leaf against its type's default
    if not isinstance(scenario.custom, dict):
        raise ValueError(f"scenario.custom must be a dict {{group name: parameters}}; got {scenario.custom!r:.80}")
    for group, obj in scenario.custom.items():
        if group not in own:
            raise ValueError(f"scenario.custom[{group!r}]: no registered controller reads a group {group!r}; "
                             f"known: {sorted(own)}")
        kind = own[group].gains_type
        if type(obj) is not kind:
            raise ValueError(f"scenario.custom[{group!r}] must be a {kind.__name__}; got {obj!r:.80}")
        default = kind()
        for f in dataclasses.fields(obj):
            a = np.asarray(getattr(default, f.name))
            code = "i" if np.issubdtype(a.dtype, np.integer) else "f"
            leaves.append((getattr(obj, f.name), f"{group}.{f.name}", (a.ndim, code, a.shape), f"{kind.__name__}'s default"))
    batch, where = (), None
    for value, path, (ndim, kind, shape), reference in leaves:
        if _is_tracer(value):
            continue
        if value is None:
            raise ValueError(f"{path} is missing (None); it must be an array")
        try:
            a = np.asarray(jax.device_get(value))
        except (ValueError, TypeError):
            raise ValueError(f"{path} must be an array of numbers; got {value!r:.80}") from None
        if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
            raise ValueError(f"{path} must be {'integers' if kind == 'i' else 'real numbers'}; got dtype {a.dtype}"
                             + (" (booleans are not numbers here)" if a.dtype == bool else ""))
        if kind == "i" and not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"{path} must be integers; got dtype {a.dtype}")
        if a.ndim < ndim:
            raise ValueError(f"{path} must have {ndim} dimension(s) ({reference} has shape {shape}); got shape {a.shape}")
        lead = a.shape[:a.ndim - ndim]
        if lead and not batched:
            raise ValueError(f"{path} has shape {a.shape}, but one scenario's {path} has {ndim} dimension(s) "
                             f"({reference}: shape {shape}); leading batch axes are for a batch of variants "
                             "(rollout_batch, sweeps), not for one run")
        if lead:
            if batch and lead != batch:
                raise ValueError(f"batch axes differ: {where} has batch shape {batch} but {path} has {lead} "
                                 f"(shape {a.shape}); every batched leaf needs the same leading batch shape")
            batch, where = lead, path
    return batch


def _check_subsystem_count(scenario: Scenario, n: int) -> None:
    """Every per-subsystem leaf has the N rows that vehicle.mass sets (one clear message, not a shape error)."""
    for (group, name), ndim in PER_SUBSYSTEM.items():
        shape = np.shape(getattr(getattr(scenario, group), name))
        if len(shape) >= ndim and shape[len(shape) - ndim] != n:
            raise ValueError(
                f"vehicle.mass gives N = {n} subsystem(s) (one mass per payload phase) but {group}.{name} has "
                f"{shape[len(shape) - ndim]} row(s) (shape {shape}); every per-subsystem leaf needs N rows: vehicle.inertia "
                "(N, 3), gains.k1, k2, d, alpha (N, 4), gains.q (N, 8), gains.eps, eps_bar (N,), adaptive_init.theta_hat "
                "(N, 4), zeta, gamma (N,): give them all, or N masses")


def validate_scenario(scenario: Scenario, *, batched: bool = False) -> None:
    """Check a scenario (or, with ``batched=True``, a batch of them) before tracing; warn on non-physical inertias.

    Raises:
        ValueError: naming the parameter and the broken constraint: a leaf that is not an array of numbers
            or has the wrong number of dimensions (:func:`check_structure`), per-subsystem leaves whose
            number of rows differs from vehicle.mass's, non-positive mass or inertia,
            non-positive-definite K1, K2, Q, D, alpha violating (9e), initial gains violating (9f),
            boundary layer <= 0, kappa fraction outside (0, 1), a malformed schedule, a malformed
            reference or disturbance profile table (:mod:`quadswitch_jax.core.profiles`). A broken value
            rule raises :class:`~quadswitch_jax.core.checks.InvalidValues`, whose ``bad`` mask marks the
            offending entries.
    """
    check_structure(scenario, batched=batched)
    v, g = scenario.vehicle, scenario.gains
    n = int(np.shape(v.mass)[-1]) if np.ndim(v.mass) >= 1 else 0
    if n < 1:
        raise ValueError(f"vehicle.mass must have shape (N,) with N >= 1 subsystems; got shape {np.shape(v.mass)}")
    _check_subsystem_count(scenario, n)
    mass = check_shape("vehicle.mass", v.mass, (n,))
    inertia = check_shape("vehicle.inertia", v.inertia, (n, 3))
    check_positive("vehicle.mass (kg)", mass)
    check_positive("vehicle.inertia (Ixx, Iyy, Izz in kg m^2)", inertia)
    arm = check_shape("vehicle.arm", v.arm, ())
    check_positive("vehicle.arm (m)", arm)
    gravity = check_shape("vehicle.gravity", v.gravity, ())
    require(gravity >= 0, lambda: f"vehicle.gravity must be >= 0 (m/s^2); got {gravity}")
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
    require((kf > 0) & (kf < 1), lambda: f"gains.kappa_fraction (kappa / varrho in (10)) must lie in (0, 1); got {kf}")

    bounds = lyapunov_bounds(np.asarray(k1), np.asarray(k2), np.asarray(qq), np)  # NumPy: nothing to compile
    varrho_sigma = bounds.varrho_sigma  # (..., N)
    need = varrho_sigma[..., None] / 2.0

    def alpha_message():  # alpha and the gains that set varrho may be batched differently: index their broadcast
        shape = np.broadcast_shapes(alpha.shape, need.shape)
        a, h = np.broadcast_to(alpha, shape), np.broadcast_to(need, shape)
        bad = tuple(int(i) for i in np.argwhere(~(a > h))[0])
        return ("gains.alpha violates (9e) alpha_i > varrho_sigma / 2: "
                f"alpha{list(bad)} = {a[bad]:.6g} but varrho_sigma / 2 = {h[bad]:.6g} "
                "(varrho_sigma = lambda_min(Q) / lambda_max(P))")

    require(alpha > need, alpha_message)

    a0 = scenario.adaptive_init
    th0 = check_shape("adaptive_init.theta_hat", a0.theta_hat, (n, 4))
    z0 = check_shape("adaptive_init.zeta", a0.zeta, (n,))
    g0 = check_shape("adaptive_init.gamma", a0.gamma, (n,))
    check_positive("adaptive_init.theta_hat (9f: theta_hat(0) > 0)", th0)
    require(z0 > eps_bar, lambda: f"adaptive_init.zeta violates (9f) zeta(0) > eps_bar: zeta(0) = {z0}, eps_bar = {eps_bar}")
    require(g0 > eps, lambda: f"adaptive_init.gamma violates (9f) gamma(0) > eps: gamma(0) = {g0}, eps = {eps}")

    dist = scenario.disturbance
    for name in ("sine_amplitude", "sine_frequency", "pulse_height"):
        check_shape(f"disturbance.{name}", getattr(dist, name), (4,))
    check_shape("disturbance.pulse_start", dist.pulse_start, ())
    width = check_shape("disturbance.pulse_width", dist.pulse_width, ())
    require(width >= 0, lambda: f"disturbance.pulse_width must be >= 0 (s); got {width}")
    validate_disturbance_profile(dist)
    ref = scenario.reference
    for name in ("offset", "amplitude", "frequency"):
        check_shape(f"reference.{name}", getattr(ref, name), (4,))
    validate_reference_profile(ref)
    init = scenario.initial
    for name in ("position", "euler", "velocity", "euler_rates"):
        check_shape(f"initial.{name}", getattr(init, name), (3,))
    euler0 = arr(init.euler)
    require(np.abs(euler0[..., :2]) < np.pi / 2, lambda: (
        f"initial.euler roll and pitch must lie in (-pi/2, pi/2) (M(1,1) = m cos(phi) cos(theta) > 0); got {euler0}"))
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
    weight = np.max(arr(scenario.vehicle.mass) * arr(scenario.vehicle.gravity)[..., None], axis=-1)  # per variant
    validate_actuator(scenario.actuator, config.actuation, weight)
    controller.validate(scenario, config)
    if controller.gains_group != "baseline":  # unread by this controller, but its values must still be valid
        validate_baseline(scenario, config)
    owners = custom_groups()
    for group in scenario.custom:  # another controller's own group, unread by this one: valid values too
        if group in owners and group != controller.gains_group:
            owners[group].validate(scenario, config)
    if config.lateral:
        validate_lateral(scenario.lateral)


def validate(scenario: Scenario, config: SimConfig, *, batched: bool = False, notes: list | None = None) -> None:
    """Everything a run checks before tracing: :func:`validate_config`, :func:`validate_scenario` and
    :func:`validate_options`. ``simulate``, the CLI, sweeps, the tuner, and ``rollout``/``rollout_batch``
    called with concrete values run it; inside ``jit``/``vmap``/``grad`` call it first, outside the trace.

    Args:
        scenario: one scenario, or with ``batched=True`` a batch of variants (batched leaves share one
            leading batch shape; the rules apply to every variant).
        config: the static config.
        notes: a list: each :class:`PhysicalPlausibilityWarning` (parameters no rigid body has, accepted,
            e.g. the paper's inertias) is appended to it as its message instead of being warned (pass a
            list and drop it to silence them); None: warned.

    Raises:
        ValueError: naming the parameter, the value and the rule.
    """
    validate_config(config)
    if notes is None:
        validate_scenario(scenario, batched=batched)
        validate_options(scenario, config)
        return
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PhysicalPlausibilityWarning)
        validate_scenario(scenario, batched=batched)
        validate_options(scenario, config)
    for w in caught:
        if issubclass(w.category, PhysicalPlausibilityWarning):
            notes.append(str(w.message))
        else:  # any other warning goes on as it came
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def invalid_variants(batch: Scenario, config: SimConfig, *, rows: int | None = None) -> tuple[np.ndarray, list[dict]]:
    """Which variants of a batch (every leaf with the same leading axis of B variants, e.g. a sweep's
    sampled draws) break a rule of :func:`validate`, found with a few vectorised passes: each pass
    checks the variants still standing, and a broken rule's mask removes the variants it names.
    ``rows``: only the first ``rows`` variants count (the rest pad the batch to a compiled shape).

    Returns:
        ``(bad, rules)``: ``bad`` a ``(B,)`` bool mask; ``rules`` one dict per broken rule, in the order
        found, with ``message`` (the first offending variant's error), ``count`` and ``example`` (an index).

    Raises:
        ValueError: an error that is not a per-variant value rule (a structural one, e.g. a shape or an
            option the config would ignore), which holds for the whole batch.
    """
    leaves = jax.tree.leaves(batch)
    n = int(np.shape(leaves[0])[0]) if leaves and np.ndim(leaves[0]) else 0
    if any(np.ndim(x) == 0 or np.shape(x)[0] != n for x in leaves):
        raise ValueError("invalid_variants needs every leaf of the batch with the same leading axis (variants)")
    host = jax.tree.map(lambda x: np.asarray(jax.device_get(x)), batch)
    bad = np.zeros(n, bool)
    rules: list[dict] = []
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", PhysicalPlausibilityWarning)
        warnings.simplefilter("ignore", UserWarning)
        while not bad.all():
            alive = np.nonzero(~bad)[0]
            rows_ = np.concatenate([alive, np.full(n - alive.size, alive[0])])  # padded: one shape for every pass
            sub = host if alive.size == n else jax.tree.map(lambda x, rows_=rows_: x[rows_], host)
            try:
                validate(sub, config, batched=True)
                break
            except InvalidValues as err:
                mask = err.bad
                if mask is None or mask.ndim == 0 or mask.shape[0] != n:
                    raise
                hit = mask.reshape(n, -1).any(axis=1)[: alive.size]
                if not hit.any():
                    raise
                bad[alive[hit]] = True
                real = alive[hit][alive[hit] < (n if rows is None else rows)]
                if not real.size:
                    continue
                first = int(real[0])
                one = jax.tree.map(lambda x, first=first: x[first : first + 1], host)
                try:  # the message of one offending variant, not of the whole batch
                    validate(one, config, batched=True)
                    message = str(err)
                except ValueError as one_err:
                    message = str(one_err)
                rules.append({"message": message, "count": int(real.size), "example": first})
    return bad, rules
