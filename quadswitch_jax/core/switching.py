"""Switching signal sigma(t), the ADT switching law (10) and Definition 1.

A :class:`Schedule` is data: switch times ``(K,)`` and the subsystem of each interval ``(K+1,)``
(0-based). sigma(t) = modes[#{k : switch_times[k] <= t}], so a switch at t_k takes effect at t_k.
Schedules of different lengths are padded with ``+inf`` switch times so that they stack and vmap.
Gradients with respect to switch times are zero (the signal is piecewise constant).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.core.checks import leaf, require
from quadswitch_jax.core.linalg import lyapunov_bounds

DEFAULT_CHATTER_BOUND = 2.0
"""Default N0 of Definition 1: two switches in quick succession are tolerated (the paper's
Fig. 3 has fast switches early that later slow switches compensate; with N0 = 1 every pair of
consecutive switches would have to be vartheta apart)."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Schedule:
    """Piecewise-constant switching signal.

    Attributes:
        switch_times: ``(K,)`` s, strictly increasing; trailing ``+inf`` entries are padding.
        modes: ``(K+1,)`` int32 0-based subsystem of each interval; modes[0] holds from t = 0.
    """

    switch_times: jax.Array
    modes: jax.Array


def make_schedule(switch_times, subsystems, *, pad_to: int | None = None) -> Schedule:
    """Build a schedule from switch times and the paper's **1-based** subsystem ids.

    Args:
        switch_times: the K switch instants (s).
        subsystems: the K+1 subsystem ids (1..N) active on [0, t_1), [t_1, t_2), ...
        pad_to: pad to this many switch slots with +inf (so schedules of different length stack).
    """
    times = np.asarray(switch_times, dtype=np.float64).reshape(-1)
    ids = np.asarray(subsystems).reshape(-1)
    if ids.size != times.size + 1:
        raise ValueError(
            f"schedule needs one more subsystem id than switch times; got {times.size} times and {ids.size} ids"
        )
    if not np.all(np.equal(np.mod(ids, 1), 0)) or np.any(ids < 1):
        raise ValueError(f"schedule subsystem ids are 1-based integers >= 1; got {ids.tolist()}")
    modes = ids.astype(np.int32) - 1
    if pad_to is not None:
        if pad_to < times.size:
            raise ValueError(f"pad_to={pad_to} is smaller than the number of switches {times.size}")
        extra = pad_to - times.size
        times = np.concatenate([times, np.full(extra, np.inf)])
        modes = np.concatenate([modes, np.full(extra, modes[-1], dtype=np.int32)])
    return Schedule(leaf(times), leaf(modes, np.int32))


def validate_schedule(schedule: Schedule, n_subsystems: int, name: str = "schedule") -> None:
    """Raise ``ValueError`` for unknown subsystem ids, negative or decreasing switch times."""
    times = np.asarray(jax.device_get(schedule.switch_times), dtype=np.float64)
    modes = np.asarray(jax.device_get(schedule.modes))
    if times.ndim < 1 or modes.shape[:-1] != times.shape[:-1] or modes.shape[-1] != times.shape[-1] + 1:
        raise ValueError(
            f"{name}: modes must have one more entry than switch_times; got shapes {modes.shape} and {times.shape}"
        )
    if not np.issubdtype(modes.dtype, np.integer):
        raise ValueError(f"{name}.modes must be integers (0-based inside, 1-based in files); got dtype {modes.dtype}")
    if np.any(modes < 0) or np.any(modes >= n_subsystems):
        bad = sorted(set((modes[(modes < 0) | (modes >= n_subsystems)] + 1).tolist()))
        raise ValueError(f"{name} uses unknown subsystem id(s) {bad}; valid ids are 1..{n_subsystems}")
    require(~np.isnan(times) & (times >= 0), lambda: f"{name}.switch_times must be >= 0 (or +inf padding); got {times}")
    finite = np.isfinite(times)
    with np.errstate(invalid="ignore"):  # inf - inf between padding slots
        steps = np.diff(times, axis=-1)
    require(~(finite[..., 1:] & (steps <= 0)), lambda: f"{name}.switch_times must be strictly increasing; got {times}")
    require(~(~finite[..., :-1] & finite[..., 1:]),
            lambda: f"{name}.switch_times: +inf padding must come after every finite switch time; got {times}")
    require(~(finite & (modes[..., 1:] == modes[..., :-1])),
            lambda: f"{name}: a switch must change the subsystem (consecutive equal ids); got ids {modes + 1}")


def active_mode(schedule: Schedule, t) -> jax.Array:
    """sigma(t), 0-based, inside jit: the mode of the last switch at or before t.

    The index is the count #{k : switch_times[k] <= t}, written as a compare and a sum (one fused
    elementwise kernel) rather than ``searchsorted``, whose binary search lowers to a while loop of
    small kernels in every step; K is a handful of switches, so the O(K) count costs nothing.
    """
    idx = jnp.sum(schedule.switch_times <= t, axis=-1)
    return schedule.modes[idx]


class AdtThreshold(NamedTuple):
    """The switching law (10): vartheta* = ln(mu) / kappa, with its ingredients (scalars)."""

    threshold: jax.Array
    mu: jax.Array
    varrho: jax.Array
    kappa: jax.Array


def adt_threshold(gains, xp=jnp) -> AdtThreshold:
    """vartheta* of (10) from the gains, as printed: mu = max_sigma lambda_max(P_sigma) /
    min_sigma lambda_min(P_sigma), varrho = min_sigma lambda_min(Q_sigma)/lambda_max(P_sigma),
    kappa = kappa_fraction * varrho. Differentiable in K1, K2, Q. ``xp``: the array namespace
    (``numpy`` for concrete gains: :func:`adt_threshold_numpy`).

    For the paper's gains this gives 6.7597 s; the paper prints 6.57 s (docs/model.md).
    """
    b = lyapunov_bounds(gains.k1, gains.k2, gains.q, xp)
    mu = xp.max(b.lam_max_p, axis=-1) / xp.min(b.lam_min_p, axis=-1)
    varrho = xp.min(b.varrho_sigma, axis=-1)
    kappa = gains.kappa_fraction * varrho
    return AdtThreshold(xp.log(mu) / kappa, mu, varrho, kappa)


def adt_threshold_numpy(gains) -> AdtThreshold:
    """:func:`adt_threshold` of concrete gains in NumPy, in their own dtype (no program to compile: jitted it
    compiled one, ~0.15 s with a cold cache, before every command's work)."""
    return adt_threshold(jax.tree.map(np.asarray, jax.device_get(gains)), np)


def finite_switch_times(schedule: Schedule, t_final: float | None = None) -> np.ndarray:
    """The switch times of one (unbatched) schedule that fall before ``t_final`` (NumPy)."""
    times = np.asarray(jax.device_get(schedule.switch_times), dtype=np.float64).reshape(-1)
    times = times[np.isfinite(times)]
    if t_final is not None:
        times = times[times < t_final]
    return times


def schedule_average_dwell_time(switch_times, chatter_bound: float = DEFAULT_CHATTER_BOUND,
                                t_final: float | None = None) -> float:
    """The largest vartheta for which Definition 1 holds with chatter bound N0.

    N(t1, t2) <= N0 + (t2 - t1)/vartheta for all t2 >= t1 is tightest on intervals that start at a
    switch t_i and end just after a switch t_j, which hold j - i + 1 switches. Hence
    vartheta = min over i <= j with j - i + 1 > N0 of (t_j - t_i) / (j - i + 1 - N0), and +inf when no
    interval holds more than N0 switches.

    Args:
        switch_times: switch instants (s); +inf padding is ignored. A ``Schedule`` is accepted too.
        chatter_bound: N0 >= 1.
        t_final: when given, only the switches before it count.
    """
    if isinstance(switch_times, Schedule):
        switch_times = switch_times.switch_times
    if not (chatter_bound >= 1):
        raise ValueError(f"chatter_bound N0 must be >= 1; got {chatter_bound}")
    t = np.asarray(jax.device_get(switch_times), dtype=np.float64).reshape(-1)
    t = np.sort(t[np.isfinite(t)])
    if t_final is not None:
        t = t[t < t_final]
    best = math.inf
    for i in range(t.size):
        for j in range(i, t.size):
            count = j - i + 1
            if count > chatter_bound:
                best = min(best, (t[j] - t[i]) / (count - chatter_bound))
    return best


def dwell_time_suffices(schedule_adt, threshold):
    """Theorem 1's switching condition (10): the schedule's average dwell time exceeds vartheta*; a schedule
    with no interval of more than N0 switches (ADT +inf) satisfies it whatever vartheta*. The one rule of
    ``simulate``'s summary, the design report, a sweep's ``adt_ok`` column (traced: arrays in, array out) and
    the tuner's ADT verdict."""
    return (schedule_adt > threshold) | (schedule_adt == math.inf)


class AdtCheck(NamedTuple):
    """Switching condition (10) of one scenario's gains and plant schedule (Python floats and a bool).

    Attributes:
        threshold, mu, varrho, kappa: vartheta* of (10) and its ingredients (:func:`adt_threshold`).
        chatter_bound: N0 of Definition 1, as given.
        schedule_adt: the plant schedule's average dwell time (switches before t_final; +inf when no
            interval holds more than N0 switches).
        satisfied: :func:`dwell_time_suffices`.
    """

    threshold: float
    mu: float
    varrho: float
    kappa: float
    chatter_bound: float
    schedule_adt: float
    satisfied: bool


def check_adt(gains, schedule: Schedule, t_final: float, chatter_bound: float = DEFAULT_CHATTER_BOUND) -> AdtCheck:
    """(10) for one unbatched scenario: vartheta* of ``gains`` against the ADT of ``schedule``'s switches before
    ``t_final`` with chatter bound N0 (NumPy, outside any trace)."""
    th = adt_threshold_numpy(gains)
    adt = schedule_average_dwell_time(finite_switch_times(schedule, t_final), chatter_bound)
    return AdtCheck(float(th.threshold), float(th.mu), float(th.varrho), float(th.kappa), chatter_bound, adt,
                    bool(dwell_time_suffices(adt, float(th.threshold))))


def satisfies_definition1(switch_times, dwell_time: float, chatter_bound: float = DEFAULT_CHATTER_BOUND) -> bool:
    """Whether the schedule has average dwell time ``dwell_time`` with chatter bound N0 (Definition 1)."""
    return schedule_average_dwell_time(switch_times, chatter_bound) >= dwell_time


def average_dwell_time(switch_times, chatter_bound: float) -> jax.Array:
    """The average dwell time of :func:`schedule_average_dwell_time` in JAX, for one ``(K,)`` array of
    sorted switch times (+inf padding ignored; vmap it over schedules). ``chatter_bound`` is static."""
    t = switch_times
    k = t.shape[-1]
    i, j = np.triu_indices(k)
    count = (j - i + 1).astype(np.float64)
    ok = count > chatter_bound
    if not ok.any():
        return jnp.full((), jnp.inf, t.dtype)
    i, j, count = i[ok], j[ok], count[ok]
    ti, tj = t[i], t[j]
    val = jnp.where(jnp.isfinite(tj), (tj - ti) / (count - chatter_bound), jnp.inf)
    return jnp.min(val)
