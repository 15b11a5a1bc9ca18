"""Reference and disturbance profiles as data: knot tables, sums of sinusoids, pulse windows, a gust.

Every profile is a **table**: a leaf whose leading axis counts its terms (knots, sinusoids, windows,
gust sources) and whose last axis, where there is one, is the channel q = (z, phi, theta, psi). A
table with no rows is off and adds no operations (its length is a static shape). The tables are
ordinary pytree leaves of :class:`~quadswitch_jax.sim.params.ReferenceParams` and
:class:`~quadswitch_jax.sim.params.DisturbanceParams`: batched, swept and differentiated like every
other parameter. The profile language with JSON examples: docs/missions.md.

* **Knot profile** ``knot_time (K,)``, ``knot_value (K, 4)``, ``segment_kind (K-1,)`` (int): segment
  k runs over [t_k, t_{k+1}) from the value reached at t_k to ``knot_value[k+1]``, as

  - ``HOLD`` (0): constant; it keeps the value reached at t_k, and ``knot_value[k+1]`` is *not read*
    (so moving one knot moves the hover that follows it, and no table can make q_d jump);
  - ``LINEAR`` (1): a ramp (q_d' steps at its ends, q_d'' = 0 inside);
  - ``QUINTIC`` (2): the minimum-jerk rest-to-rest move 10 s^3 - 15 s^4 + 6 s^5, s = (t - t_k) / (t_{k+1} - t_k),
    with zero velocity and acceleration at both ends (C2 against any hold or quintic neighbour).

  Before t_0 and after t_{K-1} the profile holds its end values. q_d, q_d', q_d'' are exact (closed
  form) and differentiable in the knot times and values.
* **Sum of sinusoids** ``harmonic_amplitude``, ``harmonic_frequency`` (rad/s), ``harmonic_phase`` (rad),
  each ``(S, 4)``: sum_s A sin(w t + phase) (with its exact derivatives in a reference).
* **Pulse windows** ``window_start (P,)``, ``window_width (P,)``, ``window_height (P, 4)``: sum_p
  height_p on [start_p, start_p + width_p).
* **Gust** ``gust_std (M, 4)``, ``gust_time_scale (M,)``, ``gust_seed (M,)`` (int), ``gust_frequency (G,)``:
  M independent sources, each a stateless sum of G cosines on the frequency grid w_k,
  sum_k a_{m,k,i} cos(w_k t + phi_{m,k,i}). The amplitudes follow the Dryden (first-order) spectrum
  shape S_m(w) = 1 / (1 + (tau_m w)^2), tau = L / V the gust time scale, sampled on the grid and
  normalised so that sum_k a^2 / 2 = gust_std^2 exactly (the variance of the truncated spectrum is
  rescaled to the stated one); the phases are an integer hash of (seed, source row, k, channel): a
  function of t only, reproducible from the seed on any device and in either float width, differentiable in
  ``gust_std``, ``gust_time_scale`` and ``gust_frequency``.

:func:`validate_reference_profile` and :func:`validate_disturbance_profile` check the tables before
tracing (``validate_scenario`` calls them); :func:`mission_schedule` builds a switching schedule
whose switches fall on knot times.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from quadswitch_jax.core.checks import arr, check_shape, require
from quadswitch_jax.core.switching import Schedule, make_schedule

HOLD, LINEAR, QUINTIC = 0, 1, 2
SEGMENT_KINDS = {"hold": HOLD, "linear": LINEAR, "quintic": QUINTIC}
"""Names of the segment kinds and their integer codes in ``segment_kind``."""


def rows(table) -> int:
    """The number of terms of a profile table (its leading axis; static)."""
    return int(jnp.shape(table)[0])


# --------------------------------------------------------------------------- evaluation (jnp, traced)


def carried_values(knot_value, segment_kind):
    """The value q_d reaches at each knot, ``(K, 4)``: ``knot_value`` with the end of every hold
    replaced by the value the hold keeps (a running forward fill; gathers, so gradients flow to the
    knots that are read and not to those that are not)."""
    k = knot_value.shape[0]
    read = jnp.concatenate([jnp.ones(1, bool), segment_kind != HOLD])
    source = lax.cummax(jnp.where(read, jnp.arange(k), 0))
    return knot_value[source]


def knot_profile(knot_time, knot_value, segment_kind, t):
    """(q, q', q'') of the knot profile at time t, each ``(4,)`` (see the module docstring)."""
    if rows(knot_time) == 1:
        zero = jnp.zeros_like(knot_value[0])
        return knot_value[0], zero, zero
    values = carried_values(knot_value, segment_kind)
    k = jnp.clip(jnp.sum(knot_time <= t) - 1, 0, rows(knot_time) - 2)
    t0, t1 = knot_time[k], knot_time[k + 1]
    v0, v1 = values[k], values[k + 1]
    h = t1 - t0
    s = jnp.clip((t - t0) / h, 0.0, 1.0)
    inside = ((t >= t0) & (t < t1)).astype(h.dtype)  # the ends hold: no rate outside [t_0, t_{K-1})
    quintic = segment_kind[k] == QUINTIC
    b = jnp.where(quintic, s * s * s * (10.0 + s * (-15.0 + 6.0 * s)), s)
    b1 = jnp.where(quintic, 30.0 * s * s * (1.0 - s) * (1.0 - s), 1.0) / h
    b2 = jnp.where(quintic, 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s), 0.0) / (h * h)
    dv = v1 - v0  # zero on a hold (its end value is the carried one)
    return v0 + dv * b, dv * (b1 * inside), dv * (b2 * inside)


def harmonics(amplitude, frequency, phase, t):
    """(q, q', q'') of sum_s A sin(w t + phase) over the rows of ``(S, 4)`` tables, each ``(4,)``."""
    arg = frequency * t + phase
    s, c = jnp.sin(arg), jnp.cos(arg)
    return (jnp.sum(amplitude * s, axis=0), jnp.sum(amplitude * frequency * c, axis=0),
            -jnp.sum(amplitude * frequency * frequency * s, axis=0))


def windows(start, width, height, t):
    """sum_p height_p on [start_p, start_p + width_p), ``(4,)``."""
    on = (t >= start) & (t < start + width)
    return jnp.sum(jnp.where(on[:, None], height, 0.0), axis=0)


def _hash_phase(seed, source, k, channel, dtype):
    """A uniform phase in [0, 2 pi) from the integers (seed, source row, k, channel): a 32-bit integer
    hash (the 'lowbias32' finaliser), its top 24 bits scaled, so float32 and float64 agree to rounding."""
    u = jnp.uint32
    x = (seed.astype(u) * u(0x9E3779B1) + source.astype(u) * u(0x27D4EB2F) + k.astype(u) * u(0x85EBCA77)
         + channel.astype(u) * u(0xC2B2AE3D))
    x = x ^ (x >> u(16))
    x = x * u(0x7FEB352D)
    x = x ^ (x >> u(15))
    x = x * u(0x846CA68B)
    x = x ^ (x >> u(16))
    return (x >> u(8)).astype(dtype) * (2.0 * np.pi / 2.0**24)


def gust_components(std, time_scale, seed, frequency):
    """Amplitudes and phases of the gust's cosines, each ``(M, G, 4)`` (see the module docstring)."""
    g = rows(frequency)
    if g == 1:
        width = jnp.ones_like(frequency)
    else:  # cell widths of the grid: half the distance to each neighbour, a full step at the ends
        step = jnp.diff(frequency)
        width = 0.5 * (jnp.concatenate([step[:1], step]) + jnp.concatenate([step, step[-1:]]))
    shape = 1.0 / (1.0 + (time_scale[:, None] * frequency[None, :]) ** 2)  # (M, G) Dryden, up to a constant
    weight = shape * width
    weight = weight / jnp.sum(weight, axis=1, keepdims=True)
    amplitude = std[:, None, :] * jnp.sqrt(2.0 * weight)[:, :, None]
    phase = _hash_phase(seed[:, None, None], jnp.arange(rows(seed))[:, None, None], jnp.arange(g)[None, :, None],
                        jnp.arange(4)[None, None, :], frequency.dtype)
    return amplitude, phase


def gust(std, time_scale, seed, frequency, t):
    """The gust disturbance at time t, ``(4,)``: sum over sources m and grid frequencies k of
    a_{m,k} cos(w_k t + phi_{m,k})."""
    amplitude, phase = gust_components(std, time_scale, seed, frequency)
    return jnp.sum(amplitude * jnp.cos(frequency[None, :, None] * t + phase), axis=(0, 1))


def gust_grid(n: int = 32, low: float = 0.05, high: float = 20.0) -> np.ndarray:
    """A log-spaced frequency grid (rad/s) for ``gust_frequency``: ``n`` points from ``low`` to ``high``."""
    return np.geomspace(low, high, n)


# --------------------------------------------------------------------------- schedules tied to a mission


def mission_schedule(knot_time, segment_phase, *, controller_delay: float = 0.0) -> tuple[Schedule, Schedule]:
    """(plant schedule, controller schedule) that switch at the knot times where the phase changes.

    Args:
        knot_time: the profile's ``(K,)`` knot times (s).
        segment_phase: the **1-based** payload phase of each of the K-1 segments; the first holds from
            t = 0, the last after the last knot; a switch falls on t_{k+1} wherever phase k+1 differs
            from phase k.
        controller_delay: s >= 0, the controller switches this long after the plant (a detection delay).

    The schedule is built once, from concrete knots: a sweep that varies a knot time does not move
    the switch (give the schedule apart, or in the sweep's ``schedule`` section, to vary it).
    """
    times = np.asarray(jax.device_get(knot_time), dtype=np.float64).reshape(-1)
    phases = np.asarray(segment_phase).reshape(-1)
    if phases.size != max(times.size - 1, 0) or phases.size == 0:
        raise ValueError(f"mission_schedule needs one phase per segment (K - 1 = {max(times.size - 1, 0)}); "
                         f"got {phases.size} phases for {times.size} knots")
    if not controller_delay >= 0:
        raise ValueError(f"mission_schedule: controller_delay must be >= 0 (s); got {controller_delay}")
    change = np.nonzero(phases[1:] != phases[:-1])[0]
    switch_times, ids = times[change + 1], [int(phases[0])] + [int(p) for p in phases[change + 1]]
    return make_schedule(switch_times, ids), make_schedule(switch_times + controller_delay, ids)


# --------------------------------------------------------------------------- validation (NumPy, before tracing)


def _table(name, value, trailing):
    """``check_shape`` for a table whose row count is read from the value: trailing (rows,) + trailing."""
    a = arr(value)
    n = a.shape[a.ndim - 1 - len(trailing)] if a.ndim > len(trailing) else -1
    if n < 0:
        raise ValueError(f"{name} must be a table of shape (rows,) + {trailing} (with optional batch axes); got {a.shape}")
    return check_shape(name, a, (n, *trailing)), n


def _same_rows(group, names, counts):
    if len(set(counts)) > 1:
        raise ValueError(f"{group}: {', '.join(names)} must have the same number of rows; got {list(counts)}")


def _integers(name, value):
    a = np.asarray(jax.device_get(value))
    if not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"{name} must be integers; got dtype {a.dtype}")
    return a


def _harmonic_tables(group, p):
    names = [f"{group}.harmonic_{x}" for x in ("amplitude", "frequency", "phase")]
    counts = [_table(n, getattr(p, n.split(".")[1]), (4,))[1] for n in names]
    _same_rows(group, names, counts)


def _strictly_increasing(name, a, why):
    if a.shape[-1] > 1:
        require(np.diff(a, axis=-1) > 0, lambda: f"{name} must be strictly increasing ({why}); got {a}")


def validate_reference_profile(ref) -> None:
    """Raise ``ValueError`` naming the parameter for a malformed knot table or sum of sinusoids.

    Rules: every table finite and of consistent row counts; ``knot_time`` strictly increasing (two
    knots at one time would make q_d jump, and a segment needs a positive length); ``segment_kind``
    integers in ``SEGMENT_KINDS``, one per segment. q_d is then continuous by construction (every
    segment starts from the value the one before reached; a hold's end knot is not read).
    """
    _harmonic_tables("reference", ref)
    times, k = _table("reference.knot_time", ref.knot_time, ())
    _, kv = _table("reference.knot_value", ref.knot_value, (4,))
    kinds = _integers("reference.segment_kind", ref.segment_kind)
    if kv != k:
        raise ValueError(f"reference.knot_value must have one row per knot ({k} in knot_time); got {kv}")
    if kinds.ndim < 1 or kinds.shape[-1] != max(k - 1, 0):
        raise ValueError(f"reference.segment_kind must have one entry per segment (K - 1 = {max(k - 1, 0)}); "
                         f"got shape {kinds.shape}")
    require(np.isin(kinds, list(SEGMENT_KINDS.values())), lambda: f"reference.segment_kind must be one of {SEGMENT_KINDS}; got {kinds}")
    _strictly_increasing("reference.knot_time (s)", times, "a zero-length segment would make q_d jump")


def validate_disturbance_profile(dist) -> None:
    """Raise ``ValueError`` naming the parameter for malformed harmonic, window or gust tables.

    Rules: finite, consistent row counts; ``window_width`` >= 0; ``gust_std`` >= 0,
    ``gust_time_scale`` >= 0, ``gust_seed`` integers; ``gust_frequency`` > 0 and strictly increasing,
    and not empty when a gust source is given.
    """
    _harmonic_tables("disturbance", dist)
    _, p0 = _table("disturbance.window_start", dist.window_start, ())
    width, p1 = _table("disturbance.window_width", dist.window_width, ())
    _, p2 = _table("disturbance.window_height", dist.window_height, (4,))
    _same_rows("disturbance", ["window_start", "window_width", "window_height"], (p0, p1, p2))
    require(width >= 0, lambda: f"disturbance.window_width must be >= 0 (s); got {width}")
    std, m0 = _table("disturbance.gust_std", dist.gust_std, (4,))
    scale, m1 = _table("disturbance.gust_time_scale", dist.gust_time_scale, ())
    seed = _integers("disturbance.gust_seed", dist.gust_seed)
    _same_rows("disturbance", ["gust_std", "gust_time_scale", "gust_seed"], (m0, m1, seed.shape[-1] if seed.ndim else -1))
    require(std >= 0, lambda: f"disturbance.gust_std must be >= 0 (channel units); got {std}")
    require(scale >= 0, lambda: f"disturbance.gust_time_scale must be >= 0 (s, L / V of the Dryden spectrum); got {scale}")
    freq, g = _table("disturbance.gust_frequency", dist.gust_frequency, ())
    if m0 and not g:
        raise ValueError("disturbance.gust_frequency is empty but gust_std gives gust sources: give the grid "
                         "(rad/s, e.g. quadswitch_jax.core.profiles.gust_grid())")
    require(freq > 0, lambda: f"disturbance.gust_frequency must be > 0 (rad/s); got {freq}")
    _strictly_increasing("disturbance.gust_frequency (rad/s)", freq, "each grid cell needs a positive width")
