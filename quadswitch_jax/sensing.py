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

import jax
import jax.numpy as jnp

from quadswitch_jax.params import SensorParams
from quadswitch_jax.state import PlantState


def step_noise(sensor: SensorParams, step, dtype):
    """Standard-normal draws of step ``step``: ``(12,)`` for the state and ``(4,)`` for q''."""
    key = jax.random.fold_in(jax.random.key(sensor.seed), step)
    state_key, accel_key = jax.random.split(key)
    return jax.random.normal(state_key, (12,), dtype), jax.random.normal(accel_key, (4,), dtype)


def measure(plant: PlantState, accel, sensor: SensorParams, step) -> tuple[PlantState, jax.Array]:
    """(measured plant state, measured q'') at step ``step`` from the truth and the delayed true q''."""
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
