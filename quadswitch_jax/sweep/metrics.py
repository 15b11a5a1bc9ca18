"""The sweep's streaming metrics: the :data:`SWEEP` observer (:class:`SweepMetrics`), the settle
reference e*, and :func:`finalize`, which turns one variant's carry into its output columns.

Per variant, no trajectory stored: RMS and max |e| after the transient (``SimConfig.metrics_start``,
default 5 s), the largest |e| between each plant switch and the next, the time to re-settle after
each switch (switches inside the transient window are not scored: their peak and settle time are
NaN), control effort, peak thrust (and the peak commanded thrust after the transient), largest lateral distance, divergence
(``SimConfig.divergence_bound`` on ||xi||; the core freezes a diverged variant), and the fraction of
the run's control steps whose command the actuator saturates (0 with ideal actuation). *Settled* means
|e_i - e_i*| <= ``settle_band_i`` for every i, with e* = (-m g / (D_z K1_z), 0, 0, 0) the static
error of the law (5a) once rho ~ 0 (the PD gravity offset of docs/model.md) for the active plant
mass and controller gains; default bands 5 mm on z and 0.5 deg on the attitudes.

:data:`METRIC_COLUMNS` names the per-variant scalar columns that every sweep writes (name, unit,
label), in output order; :func:`finalize` fills them, ``summarize`` reads which are flags, and
``compare.COLUMNS`` takes its columns and headers from it. A new metric is a row there and its
value in :func:`finalize`.
"""

from __future__ import annotations

import collections
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.controllers import CONTROLLERS
from quadswitch_jax.core.metrics import Metrics, Observer, Sample, init_metrics, update_metrics
from quadswitch_jax.sim.params import Scenario, SimConfig
from quadswitch_jax.core.switching import DEFAULT_CHATTER_BOUND, adt_threshold, average_dwell_time, dwell_time_suffices
from quadswitch_jax.sweep.parameter_paths import scenario_leaf, parse_path

from quadswitch_jax.sweep.spec import DEFAULT_SETTLE_BAND, SweepSpec

COORDS = ("z", "phi", "theta", "psi")
UNITS = ("m", "rad", "rad", "rad")

_EFFORTS = (("T_N2s", "N^2 s"), ("tau_phi_N2s", "N^2 s"), ("tau_theta_N2s", "N^2 s"), ("tau_psi_N2m2s", "N^2 m^2 s"))

METRIC_COLUMNS = (
    *((f"rms_e_{c}_{u}", u, f"RMS e_{c}") for c, u in zip(COORDS, UNITS)),
    *((f"max_e_{c}_{u}", u, f"max |e_{c}|") for c, u in zip(COORDS, UNITS)),
    ("max_e_att_rad", "rad", "max |e_att|"),
    ("switch_peak_e_z_m", "m", "switch peak e_z"),
    ("switch_peak_e_att_rad", "rad", "switch peak e_att"),
    ("settle_time_max_s", "s", "longest re-settle time after a scored switch"),
    ("n_unsettled", "count", "segments still outside the settle band at the end"),
    ("settle_time_initial_s", "s", "settle time of the initial transient"),
    *((f"effort_{name}", unit, f"control effort of {name.rsplit('_', 1)[0]}") for name, unit in _EFFORTS),
    ("max_thrust_N", "N", "peak thrust"),
    ("max_thrust_settled_N", "N", "peak commanded thrust after the transient window"),
    ("max_lateral_m", "m", "max lateral"),
    ("saturation_fraction", "fraction", "fraction of control steps whose command the actuator saturates (whole run)"),
    ("diverged", "flag", "diverged"),
    ("diverged_time_s", "s", "divergence time"),
    ("n_switches", "count", "plant switches before t_final"),
    ("n_switches_scored", "count", "plant switches after the transient window"),
    ("schedule_adt_s", "s", "average dwell time of the plant schedule (N0)"),
    ("adt_threshold_s", "s", "vartheta* of (10) for the variant's gains"),
    ("adt_ok", "flag", "schedule ADT above vartheta*"),
)
"""The per-variant scalar columns of every sweep, in output order: (name, unit, label). Angles
are in rad, efforts are the integrals of tau_i^2 dt. After them :func:`finalize` appends the
spec-dependent columns: ``mass_<k>_kg`` and ``inertia_<axis>_<k>_kgm2`` of each phase, every
sampled parameter (``group.field[i]``) and ``controller_delay_s`` when the spec draws one."""

METRIC_NAMES = tuple(name for name, _, _ in METRIC_COLUMNS)
"""The names of :data:`METRIC_COLUMNS`, in output order."""


def metric_names(*names: str) -> tuple[str, ...]:
    """``names``, each checked to be a column of :data:`METRIC_COLUMNS` (``ValueError`` naming the others):
    how the tuner's objective, the verdict and the figures name the columns they read (the comparison table
    takes its headers from :data:`METRIC_COLUMNS` by name, which fails as early),
    so that a renamed or mistyped metric fails when their module is imported, not in a summary lookup."""
    unknown = [n for n in names if n not in METRIC_NAMES]
    if unknown:
        raise ValueError(f"not sweep metrics: {unknown}; the columns are {list(METRIC_NAMES)}")
    return tuple(names)


FLAG_COLUMNS = tuple(name for name, unit, _ in METRIC_COLUMNS if unit == "flag")
"""The boolean columns (no statistics in the summary)."""


class SweepMetrics(NamedTuple):
    """Running metrics of one variant (the :data:`SWEEP` observer's carry): the standard
    :class:`~quadswitch_jax.core.metrics.Metrics` and the sweep's own per-segment fields. Segment s
    is the interval from plant switch s (s = 0: t = 0) to the next; K switch slots give K + 1 segments.

    The standard fields read through: ``m.sum_sq_error``, ``m.n_samples``, ``m.max_abs_error``,
    ``m.sum_sq_control``, ``m.max_thrust``, ``m.diverged``, ``m.diverged_step`` (see ``Metrics``).

    Attributes:
        standard: the standard metrics (post-transient sums and maxima, effort, divergence).
        segment_peak: ``(K+1, 4)`` max |e_i| in each segment (segment 0 from t = 0, the others after
            the transient window only).
        segment_last_out: ``(K+1,)`` s, last sample time in the segment outside the settle band (-1: none).
        segment_out_now: ``(K+1,)`` bool, the segment's latest sample was outside the band.
        max_lateral: ``()`` m, max horizontal distance from ``lateral.position_ref`` ((0, 0) by default).
        saturated_steps: ``()`` int32, live steps whose command the actuator saturates (``Sample.saturated``).
        max_command_thrust: ``()`` N, largest commanded thrust T (``Sample.command``) after the transient window.
    """

    standard: Metrics
    segment_peak: jax.Array
    segment_last_out: jax.Array
    segment_out_now: jax.Array
    max_lateral: jax.Array
    saturated_steps: jax.Array
    max_command_thrust: jax.Array

    @property
    def sum_sq_error(self):
        return self.standard.sum_sq_error

    @property
    def n_samples(self):
        return self.standard.n_samples

    @property
    def max_abs_error(self):
        return self.standard.max_abs_error

    @property
    def sum_sq_control(self):
        return self.standard.sum_sq_control

    @property
    def max_thrust(self):
        return self.standard.max_thrust

    @property
    def diverged(self):
        return self.standard.diverged

    @property
    def diverged_step(self):
        return self.standard.diverged_step


def _init(scenario, config) -> SweepMetrics:
    dtype = jnp.asarray(scenario.initial.position).dtype
    k = jnp.shape(scenario.plant_schedule.switch_times)[-1]
    return SweepMetrics(
        standard=init_metrics(scenario, config),
        segment_peak=jnp.zeros((k + 1, 4), dtype),
        segment_last_out=jnp.full((k + 1,), -1.0, dtype),
        segment_out_now=jnp.zeros((k + 1,), bool),
        max_lateral=jnp.zeros((), dtype),
        saturated_steps=jnp.zeros((), jnp.int32),
        max_command_thrust=jnp.zeros((), dtype),
    )


def settle_reference(scenario: Scenario, plant_mode, controller_mode, controller: str = "switched_adaptive") -> jax.Array:
    """e* = (e_z*, 0, 0, 0), the static error the controller settles to under a constant payload
    (``Controller.static_error``: -m g / (D_z K1_z) for the adaptive law, g (1 - m / m_1) / Kp for the PD,
    0 or the clamped integral's remainder for the PID)."""
    ez = CONTROLLERS[controller].static_error(scenario, plant_mode, controller_mode)
    return jnp.concatenate([ez[None], jnp.zeros(3, ez.dtype)])  # no scatter: batch-last has no rule for one


@functools.lru_cache(maxsize=None)
def make_observer(settle_band: tuple = DEFAULT_SETTLE_BAND) -> Observer:
    """The sweep's :class:`~quadswitch_jax.core.metrics.Observer` for a settle band (m, rad, rad, rad).

    Cached: equal bands return the same object, so the jit cache (observer is static) is reused.
    """
    band = tuple(float(b) for b in settle_band)

    def update(c: SweepMetrics, s: Sample, scenario, config) -> SweepMetrics:
        live = s.live
        use = live & (s.t >= config.metrics_start)
        e, ae = s.error, jnp.abs(s.error)
        times = scenario.plant_schedule.switch_times
        seg = jnp.sum(times <= s.t)  # searchsorted(side="right") on the sorted times, as a compare and a sum
        # segment 0 (the initial transient) counts from t = 0, later segments only after the transient window
        here = (jnp.arange(times.shape[-1] + 1) == seg) & live & (use | (seg == 0))
        dev = jnp.abs(e - settle_reference(scenario, s.plant_mode, s.controller_mode, config.controller))
        out = jnp.any(dev > jnp.asarray(band, dev.dtype))
        lateral = jnp.sqrt(jnp.sum((s.position[:2] - scenario.lateral.position_ref) ** 2))
        return SweepMetrics(
            standard=update_metrics(c.standard, s, scenario, config),
            segment_peak=jnp.where(here[:, None], jnp.maximum(c.segment_peak, ae), c.segment_peak),
            segment_last_out=jnp.where(here & out, s.t, c.segment_last_out),
            segment_out_now=jnp.where(here, out, c.segment_out_now),
            max_lateral=jnp.where(live, jnp.maximum(c.max_lateral, lateral), c.max_lateral),
            saturated_steps=c.saturated_steps + (live & s.saturated).astype(jnp.int32),
            max_command_thrust=jnp.where(use, jnp.maximum(c.max_command_thrust, s.command[0]), c.max_command_thrust),
        )

    return Observer(_init, update)


SWEEP = make_observer()
"""The sweep observer with the default settle band."""


def finalize(m: SweepMetrics, scenario: Scenario, config: SimConfig, spec: SweepSpec) -> dict:
    """Per-variant outputs of one variant: scalar columns and per-switch arrays (dict of arrays)."""
    dt, t_end = config.dt, (config.n_steps - 1) * config.dt
    times = scenario.plant_schedule.switch_times
    dtype = times.dtype
    occurred = times <= t_end
    scored = occurred & (times >= config.metrics_start)  # switches inside the transient window are not scored
    times_used = jnp.where(occurred, times, jnp.inf)
    starts = jnp.concatenate([jnp.zeros(1, dtype), times])
    ever_out = m.segment_last_out >= 0
    settle = jnp.where(ever_out, m.segment_last_out + dt - starts, 0.0)
    settle = jnp.where(m.segment_out_now, jnp.inf, settle)
    seg_on = jnp.concatenate([jnp.ones(1, bool), scored])
    settle = jnp.where(seg_on, settle, jnp.nan)
    peaks = jnp.where(seg_on[:, None], m.segment_peak, jnp.nan)
    sw_peak, sw_settle = peaks[1:], settle[1:]
    any_sw = jnp.any(scored)
    peak_max = jnp.where(any_sw, jnp.max(jnp.where(scored[:, None], sw_peak, -jnp.inf), axis=0), jnp.nan)
    settle_max = jnp.where(any_sw, jnp.max(jnp.where(scored, sw_settle, -jnp.inf)), jnp.nan)
    rms = jnp.sqrt(m.sum_sq_error / jnp.maximum(m.n_samples, 1))
    rms = jnp.where(m.n_samples > 0, rms, jnp.nan)
    n0 = spec.schedule.chatter_bound if spec.schedule is not None else DEFAULT_CHATTER_BOUND
    adt = average_dwell_time(times_used, n0)
    thr = adt_threshold(scenario.gains).threshold
    effort = m.sum_sq_control * dt
    fixed = {}  # the values of METRIC_COLUMNS, by name
    max_e = jnp.where(m.n_samples > 0, m.max_abs_error, jnp.nan)
    for i, (c, u) in enumerate(zip(COORDS, UNITS)):
        fixed[f"rms_e_{c}_{u}"] = rms[i]
        fixed[f"max_e_{c}_{u}"] = max_e[i]
    fixed["max_e_att_rad"] = jnp.max(max_e[1:])
    fixed["switch_peak_e_z_m"] = peak_max[0]
    fixed["switch_peak_e_att_rad"] = jnp.max(peak_max[1:])
    fixed["settle_time_max_s"] = settle_max
    fixed["n_unsettled"] = jnp.sum(jnp.isinf(settle)).astype(jnp.int32)
    fixed["settle_time_initial_s"] = settle[0]
    for i, (name, _) in enumerate(_EFFORTS):
        fixed[f"effort_{name}"] = effort[i]
    fixed["max_thrust_N"] = m.max_thrust
    fixed["max_thrust_settled_N"] = jnp.where(m.n_samples > 0, m.max_command_thrust, jnp.nan)
    fixed["max_lateral_m"] = m.max_lateral
    live_steps = jnp.where(m.diverged, m.diverged_step, config.n_steps)  # the flagged step is not live
    fixed["saturation_fraction"] = m.saturated_steps.astype(dtype) / jnp.maximum(live_steps, 1).astype(dtype)
    fixed["diverged"] = m.diverged
    fixed["diverged_time_s"] = jnp.where(m.diverged, m.diverged_step.astype(dtype) * dt, jnp.nan)
    fixed["n_switches"] = jnp.sum(occurred).astype(jnp.int32)
    fixed["n_switches_scored"] = jnp.sum(scored).astype(jnp.int32)
    fixed["schedule_adt_s"] = adt
    fixed["adt_threshold_s"] = thr.astype(dtype)
    fixed["adt_ok"] = dwell_time_suffices(adt, thr)
    if sorted(fixed) != sorted(METRIC_NAMES):
        raise AssertionError(f"finalize fills {sorted(fixed)}, METRIC_COLUMNS lists {sorted(METRIC_NAMES)}")
    cols = collections.OrderedDict((name, fixed[name]) for name in METRIC_NAMES)  # keeps the order through vmap
    v = scenario.vehicle
    for k in range(v.mass.shape[-1]):
        cols[f"mass_{k + 1}_kg"] = v.mass[k]
        for a, axis in enumerate(("xx", "yy", "zz")):
            cols[f"inertia_{axis}_{k + 1}_kgm2"] = v.inertia[k, a]
    for path, _ in spec.params:
        group, field, idx = parse_path(path)
        if f"{group}.{field}" in ("vehicle.mass", "vehicle.inertia"):
            continue
        leaf = jnp.asarray(scenario_leaf(scenario, group, field))
        val = (leaf[idx] if idx is not None else leaf).reshape(-1)
        ids = np.arange(int(np.prod(leaf.shape))).reshape(leaf.shape)
        ids = (ids[idx] if idx is not None else ids).reshape(-1)
        for n_, j in enumerate(ids):
            sub = np.unravel_index(int(j), leaf.shape)
            cols[f"{group}.{field}" + (f"[{','.join(map(str, sub))}]" if leaf.ndim else "")] = val[n_]
    if spec.schedule is not None and spec.schedule.controller_delay is not None:
        cols["controller_delay_s"] = scenario.controller_schedule.switch_times[0] - times[0]
    arrays = collections.OrderedDict({"switch_times_s": times_used, "switch_peak_abs_e": sw_peak, "switch_settle_time_s": sw_settle,
              "switch_subsystem": scenario.plant_schedule.modes + 1})
    return {"columns": cols, "arrays": arrays}


def column_names(spec: SweepSpec, base: Scenario, config: SimConfig) -> tuple[str, ...]:
    """The scalar columns a sweep of ``spec`` over ``base`` writes, in order (:func:`finalize` traced
    abstractly: nothing is compiled or run), e.g. to check a ``--worst-metric`` before the sweep."""
    observer = make_observer(spec.settle_band)
    out = jax.eval_shape(lambda s: finalize(observer.init(s, config), s, config, spec), base)
    return tuple(out["columns"])
