"""The paper's Section 5 scenario as a named default, and every value it leaves open.

Values from the paper (Sec. 5): masses and inertias of the three phases; K1 = 120, 150, 200 I;
K2 = 100, 120, 140 I; Q = 2 I; kappa = 0.9 varrho; D = diag(2, 1e-4, 1e-4, 1e-4); alpha = 0.6;
eps = eps_bar = 0.005; theta_hat(0) = (1.2, 1.3, 1.4, 1.5), zeta(0) = gamma(0) = 1; z_d = 2 + sin(0.1 t);
x(0) = y(0) = 0.1, z(0) = 0, phi(0) = theta(0) = psi(0) = 0.1 rad; d = (0.05 sin(0.5 t), 0, 0, d_p).

Values the paper leaves open, chosen here (each is a field a user may override; docs/model.md):

* arm length l = 0.2 m, g = 9.81 m/s^2;
* boundary layer varpi = 0.1 (the step and robustness studies in ``benchmarks/step_study.py``;
  varpi = 0.01 diverges for about one in ten +-20 % payload variants);
* the switching signal of Fig. 3: 1 -> 2 -> 3 -> 2 -> 1 (lift two payloads, drop them) with switches at
  8, 11, 30 and 45 s: two fast switches (3 s apart, below vartheta* = 6.76 s) compensated by slow
  ones; with chatter bound N0 = 2 its average dwell time is 18.5 s > vartheta*;
* the yaw pulse d_p of Fig. 4: 2e-4 N m on [20, 25) s (the yaw authority with D_psi = 1e-4 is small:
  1e-2 N m already gives tens of degrees);
* horizon 60 s; step and integrator in :class:`~quadswitch_jax.sim.params.SimConfig` (RK2, 1 ms: docs/step_study.md).

Beside it, the ``vertical_operation`` preset (:func:`vertical_operation_scenario`, a pick-and-place
mission with reference and disturbance profiles, docs/missions.md; the same as the scenario file
``quadswitch_jax/presets/vertical_operation.json``), and :data:`PRESETS`, name -> (Scenario, SimConfig).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.sim.params import (
    DisturbanceParams,
    GainParams,
    ReferenceParams,
    Scenario,
    SimConfig,
    VehicleParams,
)
from quadswitch_jax.core.profiles import SEGMENT_KINDS, gust_grid, mission_schedule
from quadswitch_jax.core.checks import leaf
from quadswitch_jax.core.state import AdaptiveState, PlantState
from quadswitch_jax.core.switching import make_schedule
from quadswitch_jax.realism.sensing import SensorParams

PAPER_SWITCH_TIMES = (8.0, 11.0, 30.0, 45.0)
PAPER_SUBSYSTEMS = (1, 2, 3, 2, 1)


def paper_vehicle(arm: float = 0.2, gravity: float = 9.81) -> VehicleParams:
    return VehicleParams(
        mass=leaf([1.5, 1.6, 1.7]),
        inertia=leaf([[1.69e-5, 1.69e-5, 3.38e-5], [0.011, 0.010, 1.27e-4], [0.032, 0.030, 2.20e-4]]),
        arm=leaf(arm),
        gravity=leaf(gravity),
    )


def paper_gains(boundary_layer: float = 0.1) -> GainParams:
    n = 3
    ones4 = np.ones((n, 4))
    return GainParams(
        k1=leaf(np.array([120.0, 150.0, 200.0])[:, None] * ones4),
        k2=leaf(np.array([100.0, 120.0, 140.0])[:, None] * ones4),
        q=leaf(2.0 * np.ones((n, 8))),
        d=leaf(np.tile([2.0, 1e-4, 1e-4, 1e-4], (n, 1))),
        alpha=leaf(0.6 * ones4),
        eps=leaf(np.full(n, 0.005)),
        eps_bar=leaf(np.full(n, 0.005)),
        boundary_layer=leaf(boundary_layer),
        kappa_fraction=leaf(0.9),
    )


def paper_adaptive_init() -> AdaptiveState:
    return AdaptiveState(
        theta_hat=leaf(np.tile([1.2, 1.3, 1.4, 1.5], (3, 1))),
        zeta=leaf(np.ones(3)),
        gamma=leaf(np.ones(3)),
    )


def paper_disturbance(pulse_height: float = 2e-4, pulse_start: float = 20.0, pulse_width: float = 5.0) -> DisturbanceParams:
    return DisturbanceParams(
        sine_amplitude=leaf([0.05, 0.0, 0.0, 0.0]),
        sine_frequency=leaf([0.5, 0.0, 0.0, 0.0]),
        pulse_height=leaf([0.0, 0.0, 0.0, pulse_height]),
        pulse_start=leaf(pulse_start),
        pulse_width=leaf(pulse_width),
    )


def paper_reference() -> ReferenceParams:
    return ReferenceParams(
        offset=leaf([2.0, 0.0, 0.0, 0.0]),
        amplitude=leaf([1.0, 0.0, 0.0, 0.0]),
        frequency=leaf([0.1, 0.0, 0.0, 0.0]),
    )


def paper_initial() -> PlantState:
    return PlantState(
        position=leaf([0.1, 0.1, 0.0]),
        euler=leaf([0.1, 0.1, 0.1]),
        velocity=leaf(np.zeros(3)),
        euler_rates=leaf(np.zeros(3)),
    )


def strongly_typed(tree):
    """``tree`` with every weakly typed leaf (a Python number put through ``jnp.asarray``) made strongly typed, same
    dtype and value. A compiled program's signature holds each argument's weak type, so a preset whose scalars are
    weak and the same values read from a file, sampled or tuned (always strong) would compile twice."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype=x.dtype) if getattr(x, "weak_type", False) else x, tree)


def paper_scenario(boundary_layer: float = 0.1) -> Scenario:
    """The Section 5 scenario with this project's choices for the open values (module docstring).

    Leaves take the default float dtype (float32, or float64 under ``jax_enable_x64``), strongly typed.
    """
    schedule = make_schedule(PAPER_SWITCH_TIMES, PAPER_SUBSYSTEMS)
    return strongly_typed(Scenario(
        vehicle=paper_vehicle(),
        gains=paper_gains(boundary_layer),
        adaptive_init=paper_adaptive_init(),
        disturbance=paper_disturbance(),
        reference=paper_reference(),
        initial=paper_initial(),
        plant_schedule=schedule,
        controller_schedule=schedule,
    ))


def paper_config(**overrides) -> SimConfig:
    """The default ``SimConfig`` (60 s, RK2 at 1 ms, zero-order hold), with keyword overrides."""
    return SimConfig(**overrides)


def realistic_sensors(seed: int = 0) -> SensorParams:
    """A small-quadrotor sensor suite (a stated choice, not from the paper), for ``sensors = "noisy"``.

    Per control step: q'' noise 0.05 m/s^2 on z and 0.05 rad/s^2 on the angles (gyro-differentiated
    angular acceleration), a bias of (0.02 m/s^2, 0.005 rad/s^2 each); state noise 1 cm on position,
    0.1 deg on attitude, 2 cm/s on velocity, 0.3 deg/s on the Euler rates.
    """
    return SensorParams(
        accel_noise_std=leaf(np.full(4, 0.05)),
        accel_bias=leaf([0.02, 0.005, 0.005, 0.005]),
        state_noise_std=leaf([0.01] * 3 + [np.radians(0.1)] * 3 + [0.02] * 3 + [np.radians(0.3)] * 3),
        seed=leaf(seed, np.int32),
    )


# --------------------------------------------------------------------------- the vertical-operation preset

VERTICAL_OPERATION_KNOTS = (
    # (t in s, height in m, kind of the segment that starts here, 1-based phase on it)
    (0.0, 0.0, "hold", 1),      # on the ground, at rest
    (2.0, 0.0, "quintic", 1),   # take-off: climb to the pick-up height
    (8.0, 1.5, "hold", 1),      # hover at the pick-up height
    (10.0, 1.5, "hold", 2),     # attach payload 1 (phase 1 -> 2)
    (14.0, 1.5, "hold", 3),     # attach payload 2 (phase 2 -> 3)
    (18.0, 1.5, "quintic", 3),  # carry: climb to the transit height
    (23.0, 2.5, "hold", 3),     # carry at 2.5 m
    (30.0, 2.5, "quintic", 3),  # descend to the drop-off height
    (35.0, 1.0, "hold", 3),     # hover at the drop-off height
    (38.0, 1.0, "hold", 2),     # release payload 2 (phase 3 -> 2)
    (42.0, 1.0, "hold", 1),     # release payload 1 (phase 2 -> 1)
    (44.0, 1.0, "quintic", 1),  # land
    (50.0, 0.0, "hold", 1),     # on the ground (the last knot: held to the end)
)
"""The mission of :func:`vertical_operation_scenario`, one row per knot: z_d at the knot is the height
(``GROUND_OFFSET`` on the ground); the last row's kind and phase are those after the last knot (the
profile holds, the phase stays)."""

GROUND_OFFSET = 1.5 * 9.81 / (2.0 * 120.0)
"""m_1 g / (D_z K1_z) of the paper's phase 1 (0.0613125 m): the law (5a) has no gravity term and holds
phase 1 this far below q_d, so a reference this far above the ground holds the vehicle on it at hover thrust."""

VERTICAL_OPERATION_GUST_GRID = tuple(float(f"{w:.3g}") for w in gust_grid(32, 0.05, 20.0))
"""The preset gust's 32 frequencies (rad/s): log-spaced on 0.05-20 rad/s, rounded to 3 digits."""


def vertical_operation_scenario(gust_std: float = 0.05, gust_seed: int = 0, ground_offset: bool = True) -> Scenario:
    """Pick and place: take off from the ground, climb, hover, attach two payloads, carry, descend,
    release them, land (docs/missions.md); run it with :func:`vertical_operation_config` (rotors, 60 s).

    The paper's vehicle, gains and payload phases 1 -> 2 -> 3 -> 2 -> 1, the switches at knot times
    (10, 14, 38, 42 s, built by :func:`~quadswitch_jax.core.profiles.mission_schedule`: average dwell
    time 16 s with N0 = 2, above vartheta* = 6.76 s). Every move is a quintic (minimum-jerk) segment.
    The vehicle starts on the ground (z = 0), level and at rest, and the reference starts on the
    ground too: with ``ground_offset`` (the default) the ground knots sit ``GROUND_OFFSET`` (6.13 cm)
    above z = 0, where the law, which has no gravity term, holds phase 1 at hover thrust, so the
    rotors (which start at hover) take off without a transient; without it q_d(0) = z(0) exactly,
    the law commands T = 0 at t = 0 (e = 0) and the vehicle first sinks 6 cm (the model has no ground
    contact). The disturbance is a Dryden-shaped vertical gust (``gust_std`` N on z, time scale 2 s,
    the 32 frequencies of ``VERTICAL_OPERATION_GUST_GRID``, ``gust_seed``); the paper's sinusoid and
    yaw pulse are off.
    """
    times = np.array([k[0] for k in VERTICAL_OPERATION_KNOTS])
    values = np.zeros((times.size, 4))
    values[:, 0] = [k[1] for k in VERTICAL_OPERATION_KNOTS]
    if ground_offset:  # the ground as the law holds it: q_d = z + m_1 g / (D_z K1_z) on the ground knots
        values[values[:, 0] == 0.0, 0] = GROUND_OFFSET
    kinds = np.array([SEGMENT_KINDS[k[2]] for k in VERTICAL_OPERATION_KNOTS[:-1]], np.int32)
    plant, controller = mission_schedule(times, [k[3] for k in VERTICAL_OPERATION_KNOTS[:-1]])
    zero4 = leaf(np.zeros(4))
    reference = ReferenceParams(offset=zero4, amplitude=zero4, frequency=zero4, knot_time=leaf(times),
                                knot_value=leaf(values), segment_kind=leaf(kinds, np.int32))
    disturbance = DisturbanceParams(
        sine_amplitude=zero4, sine_frequency=zero4, pulse_height=zero4, pulse_start=leaf(0.0),
        pulse_width=leaf(0.0), gust_std=leaf([[gust_std, 0.0, 0.0, 0.0]]),
        gust_time_scale=leaf([2.0]), gust_seed=leaf([gust_seed], np.int32),
        gust_frequency=leaf(VERTICAL_OPERATION_GUST_GRID))
    initial = PlantState(position=leaf(np.zeros(3)), euler=leaf(np.zeros(3)), velocity=leaf(np.zeros(3)), euler_rates=leaf(np.zeros(3)))
    return strongly_typed(Scenario(vehicle=paper_vehicle(), gains=paper_gains(), adaptive_init=paper_adaptive_init(),
                                   disturbance=disturbance, reference=reference, initial=initial,
                                   plant_schedule=plant, controller_schedule=controller))


def vertical_operation_config(**overrides) -> SimConfig:
    """The preset's ``SimConfig``: rotors (per-rotor saturation, motor lag), 60 s, RK2 at 1 ms."""
    return SimConfig(**{"actuation": "rotors", "t_final": 60.0, **overrides})


def paper_preset() -> tuple[Scenario, SimConfig]:
    """The paper's Section 5 scenario (60 s, ideal actuation)."""
    return paper_scenario(), paper_config()


def vertical_operation_preset() -> tuple[Scenario, SimConfig]:
    """Pick and place with two payloads, rotors, a vertical gust (60 s; docs/missions.md)."""
    return vertical_operation_scenario(), vertical_operation_config()


from quadswitch_jax.registry import PRESETS  # noqa: E402  (name -> one of the callables above)
