"""The external disturbance d(t) of (1) (Sec. 5: a sinusoid on z and a pulse on yaw, Fig. 4) and the
desired trajectory q_d(t)."""

from __future__ import annotations

import jax.numpy as jnp


def disturbance(params, t):
    """d(t), ``(4,)``: sine_amplitude * sin(sine_frequency t) + pulse_height on [start, start + width)."""
    sine = params.sine_amplitude * jnp.sin(params.sine_frequency * t)
    on = (t >= params.pulse_start) & (t < params.pulse_start + params.pulse_width)
    return sine + jnp.where(on, params.pulse_height, 0.0)


def reference(params, t):
    """q_d, q_d', q_d'' at time t, each ``(4,)``, for q_d = offset + amplitude sin(frequency t)."""
    w = params.frequency
    s, c = jnp.sin(w * t), jnp.cos(w * t)
    a = params.amplitude
    return params.offset + a * s, a * w * c, -a * w * w * s
