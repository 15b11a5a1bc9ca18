"""Sensor model (``SimConfig.sensors = "noisy"``, ``SimConfig.accel_delay``): what the controller sees.

At t_k the controller reads

* the state: truth + white Gaussian noise of std ``sensor.state_noise_std`` (position, Euler angles,
  velocity, Euler rates);
* q'' (the accelerometer/gyro-derived acceleration of Remark 4): the true q'' of ``accel_delay`` + 1
  steps ago (the previous step's, as in the ideal model, when the delay is 0) + ``accel_bias`` +
  white Gaussian noise of std ``accel_noise_std``.

The noise of step k is drawn from ``fold_in(key(sensor.seed), k)``: reproducible, independent of the
batch it runs in, and zero when its std is zero (a noisy run with zero std and bias is bit-identical
to the ideal one: noise is added as ``std * n``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.core.threefry import step_normals
from quadswitch_jax.core.checks import check_shape, leaf, pytree_dataclass, require, zeros
from quadswitch_jax.core.state import PlantState

from quadswitch_jax.registry import SENSORS  # noqa: E402  (the option values, readable without JAX)


@pytree_dataclass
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

    accel_noise_std: jax.Array = dataclasses.field(default_factory=zeros(4))
    accel_bias: jax.Array = dataclasses.field(default_factory=zeros(4))
    state_noise_std: jax.Array = dataclasses.field(default_factory=zeros(12))
    seed: jax.Array = dataclasses.field(default_factory=lambda: leaf(0, np.int32))



def noise_off(sensor: SensorParams) -> bool:
    """Whether the noise is switched off in the program itself: both standard deviations ``None``, nothing
    drawn (the linearisation's frozen scenario, ``quadswitch_jax.analysis.frozen_scenario``: its one-step map
    does not depend on the noise, and its programs compile without the generator). Such a run equals one
    with zero standard deviations; it is not a scenario ``validate`` accepts."""
    return sensor.accel_noise_std is None and sensor.state_noise_std is None


def validate_sensor(sensor: SensorParams) -> tuple[np.ndarray, np.ndarray]:
    """Shapes, finiteness and non-negative noise scales; returns (accel_noise_std, accel_bias) as NumPy."""
    accel_std = check_shape("sensor.accel_noise_std", sensor.accel_noise_std, (4,))
    bias = check_shape("sensor.accel_bias", sensor.accel_bias, (4,))
    state_std = check_shape("sensor.state_noise_std", sensor.state_noise_std, (12,))
    for name, a in (("sensor.accel_noise_std", accel_std), ("sensor.state_noise_std", state_std)):
        require(a >= 0, lambda name=name, a=a: f"{name} (a noise standard deviation) must be >= 0; got min {a.min():.6g}")
    return accel_std, bias



def step_noise(sensor: SensorParams, step, dtype):
    """Standard-normal draws of step ``step``: ``(12,)`` for the state and ``(4,)`` for q''; those of
    ``jax.random.normal`` with the keys ``split(fold_in(key(sensor.seed), step))``, bit for bit, computed by
    :func:`~quadswitch_jax.core.threefry.step_normals` (no loop in the step)."""
    state_n, accel_n = step_normals(sensor.seed, step, (12, 4), dtype)
    return state_n, accel_n


def measure(plant: PlantState, accel, sensor: SensorParams, step) -> tuple[PlantState, jax.Array]:
    """(measured plant state, measured q'') at step ``step`` from the truth and the delayed true q''
    (the bias alone when the noise is switched off, :func:`noise_off`)."""
    if noise_off(sensor):
        return plant, accel + sensor.accel_bias
    dtype = plant.position.dtype
    state_n, accel_n = step_noise(sensor, step, dtype)
    noise = sensor.state_noise_std * state_n
    measured = PlantState(
        position=plant.position + noise[0:3],
        euler=plant.euler + noise[3:6],
        velocity=plant.velocity + noise[6:9],
        euler_rates=plant.euler_rates + noise[9:12],
    )
    return measured, accel + sensor.accel_bias + sensor.accel_noise_std * accel_n


def delayed(history, latest):
    """The q'' the controller uses: the oldest entry of the ``(delay, 4)`` history, or ``latest`` if empty."""
    return history[0] if history.shape[0] else latest


def push(history, latest):
    """Shift the delay line by one step: drop the oldest entry, append ``latest``."""
    if not history.shape[0]:
        return history
    return jnp.concatenate([history[1:], latest[None]], axis=0)
