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
* horizon 60 s; step and integrator in :class:`~quadswitch_jax.core.params.SimConfig` (RK2, 1 ms: docs/step_study.md).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from quadswitch_jax.core.params import (
    DisturbanceParams,
    GainParams,
    ReferenceParams,
    Scenario,
    SimConfig,
    VehicleParams,
)
from quadswitch_jax.core.state import AdaptiveState, PlantState
from quadswitch_jax.core.switching import make_schedule
from quadswitch_jax.realism.sensing import SensorParams

PAPER_SWITCH_TIMES = (8.0, 11.0, 30.0, 45.0)
PAPER_SUBSYSTEMS = (1, 2, 3, 2, 1)


def paper_vehicle(arm: float = 0.2, gravity: float = 9.81) -> VehicleParams:
    return VehicleParams(
        mass=jnp.asarray([1.5, 1.6, 1.7]),
        inertia=jnp.asarray([[1.69e-5, 1.69e-5, 3.38e-5], [0.011, 0.010, 1.27e-4], [0.032, 0.030, 2.20e-4]]),
        arm=jnp.asarray(arm),
        gravity=jnp.asarray(gravity),
    )


def paper_gains(boundary_layer: float = 0.1) -> GainParams:
    n = 3
    ones4 = np.ones((n, 4))
    return GainParams(
        k1=jnp.asarray(np.array([120.0, 150.0, 200.0])[:, None] * ones4),
        k2=jnp.asarray(np.array([100.0, 120.0, 140.0])[:, None] * ones4),
        q=jnp.asarray(2.0 * np.ones((n, 8))),
        d=jnp.asarray(np.tile([2.0, 1e-4, 1e-4, 1e-4], (n, 1))),
        alpha=jnp.asarray(0.6 * ones4),
        eps=jnp.asarray(np.full(n, 0.005)),
        eps_bar=jnp.asarray(np.full(n, 0.005)),
        boundary_layer=jnp.asarray(boundary_layer),
        kappa_fraction=jnp.asarray(0.9),
    )


def paper_adaptive_init() -> AdaptiveState:
    return AdaptiveState(
        theta_hat=jnp.asarray(np.tile([1.2, 1.3, 1.4, 1.5], (3, 1))),
        zeta=jnp.ones(3),
        gamma=jnp.ones(3),
    )


def paper_disturbance(pulse_height: float = 2e-4, pulse_start: float = 20.0, pulse_width: float = 5.0) -> DisturbanceParams:
    return DisturbanceParams(
        sine_amplitude=jnp.asarray([0.05, 0.0, 0.0, 0.0]),
        sine_frequency=jnp.asarray([0.5, 0.0, 0.0, 0.0]),
        pulse_height=jnp.asarray([0.0, 0.0, 0.0, pulse_height]),
        pulse_start=jnp.asarray(pulse_start),
        pulse_width=jnp.asarray(pulse_width),
    )


def paper_reference() -> ReferenceParams:
    return ReferenceParams(
        offset=jnp.asarray([2.0, 0.0, 0.0, 0.0]),
        amplitude=jnp.asarray([1.0, 0.0, 0.0, 0.0]),
        frequency=jnp.asarray([0.1, 0.0, 0.0, 0.0]),
    )


def paper_initial() -> PlantState:
    return PlantState(
        position=jnp.asarray([0.1, 0.1, 0.0]),
        euler=jnp.asarray([0.1, 0.1, 0.1]),
        velocity=jnp.zeros(3),
        euler_rates=jnp.zeros(3),
    )


def paper_scenario(boundary_layer: float = 0.1) -> Scenario:
    """The Section 5 scenario with this project's choices for the open values (module docstring).

    Leaves take the default float dtype (float32, or float64 under ``jax_enable_x64``).
    """
    schedule = make_schedule(PAPER_SWITCH_TIMES, PAPER_SUBSYSTEMS)
    return Scenario(
        vehicle=paper_vehicle(),
        gains=paper_gains(boundary_layer),
        adaptive_init=paper_adaptive_init(),
        disturbance=paper_disturbance(),
        reference=paper_reference(),
        initial=paper_initial(),
        plant_schedule=schedule,
        controller_schedule=schedule,
    )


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
        accel_noise_std=jnp.full(4, 0.05),
        accel_bias=jnp.asarray([0.02, 0.005, 0.005, 0.005]),
        state_noise_std=jnp.asarray([0.01] * 3 + [np.radians(0.1)] * 3 + [0.02] * 3 + [np.radians(0.3)] * 3),
        seed=jnp.asarray(seed, jnp.int32),
    )
