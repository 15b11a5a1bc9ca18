"""The external disturbance d(t) of (1) (Sec. 5: a sinusoid on z and a pulse on yaw, Fig. 4) and the
desired trajectory q_d(t), each with the profile tables of :mod:`quadswitch_jax.core.profiles`
(empty tables are skipped statically: a scenario without them runs exactly the paper's operations)."""

from __future__ import annotations

import jax.numpy as jnp

from quadswitch_jax.core.profiles import gust, harmonics, knot_profile, rows, windows


def disturbance(params, t):
    """d(t), ``(4,)``: sine_amplitude * sin(sine_frequency t) + pulse_height on [start, start + width),
    plus the sum of sinusoids, the pulse windows and the gust when their tables have rows."""
    sine = params.sine_amplitude * jnp.sin(params.sine_frequency * t)
    on = (t >= params.pulse_start) & (t < params.pulse_start + params.pulse_width)
    d = sine + jnp.where(on, params.pulse_height, 0.0)
    if rows(params.harmonic_amplitude):
        d = d + harmonics(params.harmonic_amplitude, params.harmonic_frequency, params.harmonic_phase, t)[0]
    if rows(params.window_start):
        d = d + windows(params.window_start, params.window_width, params.window_height, t)
    if rows(params.gust_std) and rows(params.gust_frequency):
        d = d + gust(params.gust_std, params.gust_time_scale, params.gust_seed, params.gust_frequency, t)
    return d


def reference(params, t):
    """q_d, q_d', q_d'' at time t, each ``(4,)``, for q_d = offset + amplitude sin(frequency t), plus the
    sum of sinusoids and the knot profile when their tables have rows."""
    w = params.frequency
    s, c = jnp.sin(w * t), jnp.cos(w * t)
    a = params.amplitude
    q, q1, q2 = params.offset + a * s, a * w * c, -a * w * w * s
    terms = []
    if rows(params.harmonic_amplitude):
        terms.append(harmonics(params.harmonic_amplitude, params.harmonic_frequency, params.harmonic_phase, t))
    if rows(params.knot_time):
        terms.append(knot_profile(params.knot_time, params.knot_value, params.segment_kind, t))
    for p, p1, p2 in terms:
        q, q1, q2 = q + p, q1 + p1, q2 + p2
    return q, q1, q2
