"""What a sweep varies, as types (static, hashable): :class:`SweepSpec` (parameter distributions
:class:`Dist`, the physical payload model :class:`PayloadModel`, random schedules :class:`ScheduleSpec`,
the settle band) and :func:`resolve_spec`. Their JSON form is :mod:`quadswitch_jax.sweep.spec_json`; the
checks against a base scenario, before anything is traced, :mod:`quadswitch_jax.sweep.spec_checks`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from quadswitch_jax.core.switching import DEFAULT_CHATTER_BOUND, adt_threshold_numpy
from quadswitch_jax.sim.params import PARAMETER_GROUPS, Scenario

DEFAULT_SETTLE_BAND = (0.005, math.radians(0.5), math.radians(0.5), math.radians(0.5))
"""|e_i - e_i*| <= band_i counts as settled: 5 mm on z, 0.5 deg on the attitudes."""

GROUPS = PARAMETER_GROUPS
DEFAULT_SPEC = {"params": {"vehicle.mass": {"dist": "uniform", "low": 0.8, "high": 1.2, "relative": True},
                           "vehicle.inertia": {"dist": "uniform", "low": 0.8, "high": 1.2, "relative": True}}}
"""The spec used when none is given: masses and inertias of every phase +-20 % of the paper's (the
robustness study of docs/sweeps.md)."""


def hashable(x):
    """A hashable (nested tuple) copy of a number or (nested) list."""
    if x is None:
        return None
    a = np.asarray(x, dtype=np.float64)
    return float(a) if a.ndim == 0 else tuple(hashable(v) for v in a)


@dataclasses.dataclass(frozen=True)
class Dist:
    """One distribution; bounds are numbers or nested tuples that broadcast to the target shape.

    Attributes:
        kind: ``"fixed"``, ``"uniform"``, ``"normal"``, ``"lognormal"`` or ``"choice"``.
        value: fixed value.
        low, high: uniform bounds.
        mean, std: normal.
        median, sigma: lognormal, exp(log(median) + sigma N(0, 1)).
        values: choice (uniform over the listed values).
        relative: multiply the nominal leaf instead of replacing it.
        shared: one draw for the whole leaf (or indexed part) instead of one per entry.
    """

    kind: str
    value: Any = None
    low: Any = None
    high: Any = None
    mean: Any = None
    std: Any = None
    median: Any = None
    sigma: Any = None
    values: Any = None
    relative: bool = False
    shared: bool = False


@dataclasses.dataclass(frozen=True)
class Payload:
    """A payload carried in some phases: a point mass (size 0) or a solid box at an offset.

    Attributes:
        mass: kg.
        offset: ``(3,)`` m, its centre from the airframe's centre of mass, body frame.
        size: ``(3,)`` m, box edge lengths (0: point mass).
        phases: 1-based phases that carry it.
    """

    mass: Dist
    offset: Dist
    size: Dist
    phases: tuple


@dataclasses.dataclass(frozen=True)
class PayloadModel:
    """Physical phases: airframe (mass kg, principal inertia ``(3,)`` kg m^2) plus payloads."""

    airframe_mass: Dist
    airframe_inertia: Dist
    payloads: tuple


@dataclasses.dataclass(frozen=True)
class ScheduleSpec:
    """Random switching signals (the same for plant and controller, up to ``controller_delay``).

    Attributes:
        dwell_time: vartheta (s) of Definition 1 that every schedule satisfies; resolved from
            ``dwell_factor`` x vartheta* of the nominal gains when that is given instead.
        dwell_factor: dwell time as a multiple of vartheta* of (10) for the base gains.
        chatter_bound: N0 of Definition 1.
        max_switches: switch slots K (switches past t_final are padding).
        mean_extra_gap: s, mean of the exponential gap added to the earliest allowed switch time
            (default dwell_time / 2).
        first_mode: 1-based subsystem active from t = 0.
        require_adt: refuse a dwell time that does not exceed vartheta* of (10).
        controller_delay: optional, s >= 0: the controller switches this long after the plant
            (one draw per variant, all switches).
    """

    dwell_time: float | None = None
    dwell_factor: float | None = None
    chatter_bound: float = DEFAULT_CHATTER_BOUND
    max_switches: int = 8
    mean_extra_gap: float | None = None
    first_mode: int = 1
    require_adt: bool = False
    controller_delay: Dist | None = None


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """What varies across variants, and how the metrics are measured (static, hashable).

    Attributes:
        params: ``((path, Dist), ...)`` sorted by path; path ``"group.field"`` or ``"group.field[i, j]"``.
        payload: optional physical payload model (sets ``vehicle.mass`` and ``vehicle.inertia``).
        schedule: optional random schedules (else the base scenario's schedules for every variant).
        settle_band: ``(4,)`` band on |e - e*| (m, rad, rad, rad) that counts as settled.
    """

    params: tuple = ()
    payload: PayloadModel | None = None
    schedule: ScheduleSpec | None = None
    settle_band: tuple = DEFAULT_SETTLE_BAND


def resolve_spec(spec: SweepSpec, base: Scenario) -> SweepSpec:
    """Fill the values that depend on the base scenario (the dwell time from ``dwell_factor``)."""
    s = spec.schedule
    if s is not None and s.dwell_time is None and s.dwell_factor is not None:
        thr = float(adt_threshold_numpy(base.gains).threshold)
        spec = dataclasses.replace(spec, schedule=dataclasses.replace(s, dwell_time=s.dwell_factor * thr))
    return spec


def map_dists(spec: SweepSpec, fn) -> SweepSpec:
    """``spec`` with every :class:`Dist` it holds (parameters, payload model, controller delay) replaced by
    ``fn(dist)``, in one fixed order (:func:`~quadswitch_jax.sweep.sampling.split_spec` numbers them by it)."""
    params = tuple((path, fn(d)) for path, d in spec.params)
    payload = spec.payload
    if payload is not None:
        payload = PayloadModel(fn(payload.airframe_mass), fn(payload.airframe_inertia),
                               tuple(dataclasses.replace(p, mass=fn(p.mass), offset=fn(p.offset), size=fn(p.size))
                                     for p in payload.payloads))
    schedule = spec.schedule
    if schedule is not None and schedule.controller_delay is not None:
        schedule = dataclasses.replace(schedule, controller_delay=fn(schedule.controller_delay))
    return dataclasses.replace(spec, params=params, payload=payload, schedule=schedule)

