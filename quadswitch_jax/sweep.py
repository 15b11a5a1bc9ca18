"""Monte Carlo robustness sweeps: variant specs, sampling from a key, streaming metrics, chunking,
sharding over devices, resume.

A sweep runs ``n`` *variants* of a base scenario (the paper's by default). Variant ``i`` is drawn
from ``jax.random.fold_in(jax.random.key(seed), i)``, so the same seed gives the same variants on
any device count and chunk size. A :class:`SweepSpec` says what is drawn; it is static (hashable,
no arrays) and has a JSON form (:func:`spec_from_dict`, :func:`spec_to_dict`)::

    {
      "params": {                               # any leaf of the Scenario, "group.field[index]"
        "vehicle.mass":   {"dist": "uniform", "low": 0.8, "high": 1.2, "relative": true},
        "gains.boundary_layer": {"dist": "choice", "values": [0.03, 0.1]},
        "disturbance.pulse_height[3]": {"dist": "uniform", "low": 0, "high": 1e-3},
        "initial.euler":  {"dist": "normal", "mean": 0.1, "std": 0.02}
      },
      "payload": {                              # physical bodies: sets vehicle.mass and .inertia
        "airframe_mass": 1.5, "airframe_inertia": [1.69e-5, 1.69e-5, 3.38e-5],
        "payloads": [{"mass": {"dist": "uniform", "low": 0.05, "high": 0.15},
                      "offset": [0, 0, -0.1], "size": [0.05, 0.05, 0.05], "phases": [2, 3]}]
      },
      "schedule": {"dwell_factor": 1.2, "chatter_bound": 2, "max_switches": 8, "require_adt": true},
      "settle_band": [0.005, 0.0087, 0.0087, 0.0087]
    }

Distributions (:class:`Dist`): ``fixed`` (value), ``uniform`` (low, high), ``normal`` (mean, std),
``lognormal`` (median, sigma of the log), ``choice`` (values). ``relative: true`` multiplies the
nominal leaf instead of replacing it; ``shared: true`` draws one number for the whole (indexed) leaf
instead of one per entry. Bounds broadcast to the leaf's shape.

The physical payload model (:class:`PayloadModel`) builds each phase as the airframe plus the
payloads it carries (point masses or solid boxes at an offset from the airframe's centre of mass);
the inertia about the combined centre of mass follows from the parallel-axis theorem. Products of
inertia are dropped (the plant (A1) takes a diagonal inertia); the diagonal of a sum of physical
bodies still satisfies the triangle inequality, so every sampled phase is a possible rigid body.

Random schedules (:class:`ScheduleSpec`) satisfy Definition 1 with ADT ``dwell_time`` and chatter
bound N0 by construction (:func:`sample_schedule`); a ``dwell_time`` below vartheta* of (10) gives schedules that violate the switching law
(useful to show what the ADT buys), and ``require_adt`` turns that into an error.

Streaming metrics (:data:`SWEEP` observer, see :class:`SweepMetrics`), per variant, no trajectory
stored: RMS and max |e| after the transient (``SimConfig.metrics_start``, default 5 s), the largest
|e| between each plant switch and the next, the time to re-settle after each switch (switches inside
the transient window are not scored: their peak and settle time are NaN), control effort,
peak thrust, largest lateral distance, divergence (``SimConfig.divergence_bound`` on ||xi||; the
core freezes a diverged variant). *Settled* means |e_i - e_i*| <= ``settle_band_i`` for every i,
with e* = (-m g / (D_z K1_z), 0, 0, 0) the static error of the law (5a) once rho ~ 0 (the PD gravity
offset of PAPER_NOTES) for the active plant mass and controller gains; default bands 5 mm on z and
0.5 deg on the attitudes.

Scale: :func:`run_sweep` runs the variants in chunks whose size comes from a memory budget
(:func:`chunk_size_for_budget`), each chunk sharded over a 1-D mesh of all JAX devices on the
variant axis. Finished chunks are written to ``out/chunks/`` and a later ``resume=True`` run skips
them; the manifest records spec, seed, n, config, base scenario, dtype and versions, and a resume
that asks for anything else is refused.

Multi-host: start every process with ``jax.distributed.initialize()`` (coordinator address, number
of processes and process id from the launcher or arguments), then call :func:`run_sweep` with the
same arguments on every process: the mesh spans ``jax.devices()`` of all hosts, each host feeds its
addressable shards, results are gathered with ``multihost_utils.process_allgather`` and only
process 0 writes files. The output directory must be on a shared file system for resume.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
import math
import os
import platform
import re
import sys
import time
import zlib
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.controllers import CONTROLLERS
from quadswitch_jax.core.metrics import Observer, Sample
from quadswitch_jax.core.params import PARAMETER_GROUPS, Scenario, SimConfig
from quadswitch_jax.core.rollout import rollout
from quadswitch_jax.core.switching import (
    DEFAULT_CHATTER_BOUND,
    Schedule,
    adt_threshold,
    average_dwell_time,
)
from quadswitch_jax.core.validation import (
    NONNEGATIVE_LEAVES,
    POSITIVE_LEAVES,
    validate_config,
    validate_options,
    validate_scenario,
)
from quadswitch_jax.progress import Progress

MANIFEST = "sweep_manifest.json"
FORMAT_VERSION = 1
GROUPS = PARAMETER_GROUPS
COORDS = ("z", "phi", "theta", "psi")
UNITS = ("m", "rad", "rad", "rad")
DEFAULT_SETTLE_BAND = (0.005, math.radians(0.5), math.radians(0.5), math.radians(0.5))
DEFAULT_SPEC = {"params": {"vehicle.mass": {"dist": "uniform", "low": 0.8, "high": 1.2, "relative": True},
                           "vehicle.inertia": {"dist": "uniform", "low": 0.8, "high": 1.2, "relative": True}}}
"""The spec used when none is given: masses and inertias of every phase +-20 % of the paper's (the
robustness study of PAPER_NOTES)."""


# --------------------------------------------------------------------------------------------- spec


def _tup(x):
    """A hashable (nested tuple) copy of a number or (nested) list."""
    if x is None:
        return None
    a = np.asarray(x, dtype=np.float64)
    return float(a) if a.ndim == 0 else tuple(_tup(v) for v in a)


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

    def support(self) -> tuple[np.ndarray, np.ndarray]:
        """(lowest, highest) value the distribution can draw (normal: mean -/+ 6 std)."""
        k = self.kind
        if k == "fixed":
            v = np.asarray(self.value, float)
            return v, v
        if k == "uniform":
            return np.asarray(self.low, float), np.asarray(self.high, float)
        if k == "normal":
            m, s = np.asarray(self.mean, float), np.asarray(self.std, float)
            return m - 6 * s, m + 6 * s
        if k == "lognormal":
            m = np.asarray(self.median, float)
            return np.zeros_like(m) + 1e-300, np.full_like(m, np.inf)
        v = np.asarray(self.values, float)
        return v.min(axis=0), v.max(axis=0)


KINDS = {"fixed": ("value",), "uniform": ("low", "high"), "normal": ("mean", "std"), "lognormal": ("median", "sigma"),
         "choice": ("values",)}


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


def _dist_from(value, where: str) -> Dist:
    if not isinstance(value, dict):
        try:
            return Dist("fixed", value=_tup(value))
        except (TypeError, ValueError):
            raise ValueError(f"{where} must be a number, a list, or a distribution object; got {value!r}") from None
    kind = value.get("dist", "fixed" if "value" in value else None)
    if kind not in KINDS:
        raise ValueError(f"{where}.dist must be one of {sorted(KINDS)}; got {kind!r}")
    allowed = set(KINDS[kind]) | {"dist", "relative", "shared"}
    unknown = set(value) - allowed
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)} for dist {kind!r}; allowed {sorted(allowed)}")
    missing = [k for k in KINDS[kind] if k not in value]
    if missing:
        raise ValueError(f"{where}: dist {kind!r} needs {missing}")
    try:
        fields = {k: _tup(value[k]) for k in KINDS[kind]}
    except (TypeError, ValueError):
        raise ValueError(f"{where}: parameters of dist {kind!r} must be numbers or lists; got {value!r}") from None
    return Dist(kind, relative=bool(value.get("relative", False)), shared=bool(value.get("shared", False)), **fields)


def _dist_to(d: Dist) -> dict:
    out = {"dist": d.kind, **{k: getattr(d, k) for k in KINDS[d.kind]}}
    if d.relative:
        out["relative"] = True
    if d.shared:
        out["shared"] = True
    return out


def spec_from_dict(data: dict) -> SweepSpec:
    """The :class:`SweepSpec` of a JSON-style dict (module docstring); unknown keys raise ``ValueError``."""
    if not isinstance(data, dict):
        raise ValueError(f"a sweep spec must be a JSON object; got {type(data).__name__}")
    unknown = set(data) - {"params", "payload", "schedule", "settle_band"}
    if unknown:
        raise ValueError(f"unknown sweep spec section(s) {sorted(unknown)}; known: params, payload, schedule, settle_band")
    params = data.get("params", {}) or {}
    if not isinstance(params, dict):
        raise ValueError("sweep spec 'params' must map parameter paths to distributions")
    entries = tuple(sorted((str(k), _dist_from(v, f"params[{k!r}]")) for k, v in params.items()))
    payload = None
    if data.get("payload") is not None:
        p = data["payload"]
        bad = set(p) - {"airframe_mass", "airframe_inertia", "payloads"}
        if bad:
            raise ValueError(f"unknown payload key(s) {sorted(bad)}; known: airframe_mass, airframe_inertia, payloads")
        for key in ("airframe_mass", "airframe_inertia"):
            if key not in p:
                raise ValueError(f"payload needs {key!r}")
        loads = []
        for i, item in enumerate(p.get("payloads", [])):
            bad = set(item) - {"mass", "offset", "size", "phases"}
            if bad or "mass" not in item or "phases" not in item:
                raise ValueError(f"payload.payloads[{i}] needs 'mass' and 'phases' (optional 'offset', 'size'); got keys {sorted(item)}")
            loads.append(Payload(
                mass=_dist_from(item["mass"], f"payload.payloads[{i}].mass"),
                offset=_dist_from(item.get("offset", [0.0, 0.0, 0.0]), f"payload.payloads[{i}].offset"),
                size=_dist_from(item.get("size", [0.0, 0.0, 0.0]), f"payload.payloads[{i}].size"),
                phases=tuple(int(x) for x in item["phases"]),
            ))
        payload = PayloadModel(_dist_from(p["airframe_mass"], "payload.airframe_mass"),
                               _dist_from(p["airframe_inertia"], "payload.airframe_inertia"), tuple(loads))
    schedule = None
    if data.get("schedule") is not None:
        s = dict(data["schedule"])
        names = {f.name for f in dataclasses.fields(ScheduleSpec)}
        bad = set(s) - names
        if bad:
            raise ValueError(f"unknown schedule key(s) {sorted(bad)}; known: {sorted(names)}")
        if s.get("controller_delay") is not None:
            s["controller_delay"] = _dist_from(s["controller_delay"], "schedule.controller_delay")
        for k in ("dwell_time", "dwell_factor", "chatter_bound", "mean_extra_gap"):
            if s.get(k) is not None:
                s[k] = float(s[k])
        for k in ("max_switches", "first_mode"):
            if k in s:
                s[k] = int(s[k])
        schedule = ScheduleSpec(**s)
    band = _tup(data.get("settle_band", DEFAULT_SETTLE_BAND))
    band = tuple(np.broadcast_to(np.asarray(band, float), (4,)).tolist())
    return SweepSpec(entries, payload, schedule, band)


def spec_to_dict(spec: SweepSpec) -> dict:
    """The JSON form of a spec (inverse of :func:`spec_from_dict`)."""
    out: dict = {"params": {k: _dist_to(d) for k, d in spec.params}, "settle_band": list(spec.settle_band)}
    if spec.payload is not None:
        p = spec.payload
        out["payload"] = {"airframe_mass": _dist_to(p.airframe_mass), "airframe_inertia": _dist_to(p.airframe_inertia),
                          "payloads": [{"mass": _dist_to(x.mass), "offset": _dist_to(x.offset), "size": _dist_to(x.size),
                                        "phases": list(x.phases)} for x in p.payloads]}
    if spec.schedule is not None:
        s = dataclasses.asdict(spec.schedule)
        s["controller_delay"] = None if spec.schedule.controller_delay is None else _dist_to(spec.schedule.controller_delay)
        out["schedule"] = s
    return out


def load_spec(path) -> SweepSpec:
    """Read a JSON sweep spec."""
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON: {err}") from None
    return spec_from_dict(data)


_PATH = re.compile(r"^([a-z_]+)\.([a-z_0-9]+)(?:\[([0-9:, ]+)\])?$")


def _parse_path(path: str):
    m = _PATH.match(path.strip())
    if not m:
        raise ValueError(f"parameter path {path!r} must read 'group.field' or 'group.field[i, j]'")
    group, field, index = m.groups()
    idx = None
    if index is not None:
        parts = [p.strip() for p in index.split(",")]
        idx = tuple(slice(None) if p == ":" else int(p) for p in parts)
    return group, field, idx


def _leaf(scenario: Scenario, group: str, field: str):
    return getattr(getattr(scenario, group), field)


def resolve_spec(spec: SweepSpec, base: Scenario) -> SweepSpec:
    """Fill the values that depend on the base scenario (the dwell time from ``dwell_factor``)."""
    s = spec.schedule
    if s is not None and s.dwell_time is None and s.dwell_factor is not None:
        thr = float(adt_threshold(base.gains).threshold)
        spec = dataclasses.replace(spec, schedule=dataclasses.replace(s, dwell_time=s.dwell_factor * thr))
    return spec


def _check_dist(d: Dist, where: str, shape, positive=False, nonnegative=False, nominal=None):
    k = d.kind
    try:
        lo, hi = d.support()
        if k == "choice":
            np.broadcast_to(np.asarray(d.values, float)[0], shape)
        else:
            for name in KINDS[k]:
                np.broadcast_to(np.asarray(getattr(d, name), float), shape)
    except ValueError:
        raise ValueError(f"{where}: distribution parameters do not broadcast to the target shape {tuple(shape)}") from None
    for name in KINDS[k]:
        if not np.all(np.isfinite(np.asarray(getattr(d, name), float))):
            raise ValueError(f"{where}: {name} must be finite; got {getattr(d, name)}")
    if k == "uniform" and np.any(np.asarray(d.low, float) > np.asarray(d.high, float)):
        raise ValueError(f"{where}: uniform low must be <= high; got low={d.low}, high={d.high}")
    if k == "normal" and np.any(np.asarray(d.std, float) < 0):
        raise ValueError(f"{where}: normal std must be >= 0; got {d.std}")
    if k == "lognormal":
        if np.any(np.asarray(d.median, float) <= 0) or np.any(np.asarray(d.sigma, float) < 0):
            raise ValueError(f"{where}: lognormal needs median > 0 and sigma >= 0; got median={d.median}, sigma={d.sigma}")
    if k == "choice" and np.asarray(d.values, float).shape[0] < 1:
        raise ValueError(f"{where}: choice needs at least one value")
    if positive or nonnegative:
        lo_val = lo * (np.min(np.asarray(nominal, float)) if (d.relative and nominal is not None) else 1.0)
        if d.relative and nominal is not None and np.any(np.asarray(nominal, float) <= 0):
            lo_val = np.minimum(lo_val, 0.0)
        bad = np.any(lo_val <= 0) if positive else np.any(lo_val < 0)
        if bad:
            rel = " (a relative factor)" if d.relative else ""
            need = "> 0" if positive else ">= 0"
            hint = " (normal: mean - 6 std must stay in range; use lognormal or uniform)" if k == "normal" else ""
            raise ValueError(f"{where} must stay {need}: its {k} distribution{rel} reaches {np.min(lo):.6g}{hint}")


def validate_spec(spec: SweepSpec, base: Scenario, config: SimConfig, *, probe: int = 8) -> SweepSpec:
    """Check a spec against the base scenario before anything runs; return it resolved.

    Raises:
        ValueError: unknown parameter path or index, a distribution that can leave a parameter's
            range (e.g. a negative mass), malformed payloads or schedules, a dwell time not above
            vartheta* of (10) when ``require_adt`` is set; then, on ``probe`` sampled variants, any
            error of :func:`quadswitch_jax.validate_scenario` (e.g. (9e), (9f)).
    """
    validate_config(config)
    if config.metrics_start >= config.t_final:
        raise ValueError(
            f"the transient window (SimConfig.metrics_start = {config.metrics_start:g} s, --transient) covers the whole "
            f"horizon (t_final = {config.t_final:g} s): every post-transient metric would be empty; "
            "lower the transient or lengthen the run"
        )
    validate_scenario(base)
    validate_options(base, config)
    n_sub = base.n_subsystems
    seen = set()
    for path, d in spec.params:
        group, field, idx = _parse_path(path)
        if group not in GROUPS:
            if group in ("plant_schedule", "controller_schedule"):
                raise ValueError(f"parameter {path!r}: schedules are sampled by the 'schedule' section, not 'params'")
            raise ValueError(f"unknown parameter {path!r}: group {group!r} is not one of {list(GROUPS)}")
        names = [f.name for f in dataclasses.fields(getattr(base, group))]
        if field not in names:
            raise ValueError(f"unknown parameter {path!r}: {group} has fields {names}")
        leaf = np.asarray(_leaf(base, group, field))
        try:
            target = leaf[idx] if idx is not None else leaf
        except IndexError:
            raise ValueError(f"parameter {path!r}: index out of range for shape {leaf.shape}") from None
        key = f"{group}.{field}"
        if key == "sensor.seed":
            raise ValueError("parameter 'sensor.seed' cannot be sampled: each variant's noise seed is drawn from the "
                             "base scenario's sensor.seed and the variant index; set sensor.seed in the base scenario")
        if key in seen and idx is None:
            raise ValueError(f"parameter {key!r} is given twice")
        seen.add(key)
        if spec.payload is not None and key in ("vehicle.mass", "vehicle.inertia"):
            raise ValueError(f"parameter {path!r} conflicts with the payload model, which sets vehicle.mass and vehicle.inertia")
        _check_dist(d, f"parameter {path!r}", np.shape(target), positive=key in POSITIVE_LEAVES, nonnegative=key in NONNEGATIVE_LEAVES,
                    nominal=target)
    if spec.payload is not None:
        p = spec.payload
        _check_dist(p.airframe_mass, "payload.airframe_mass (kg)", (), positive=True)
        _check_dist(p.airframe_inertia, "payload.airframe_inertia (kg m^2)", (3,), positive=True)
        for i, x in enumerate(p.payloads):
            _check_dist(x.mass, f"payload.payloads[{i}].mass (kg)", (), positive=True)
            _check_dist(x.offset, f"payload.payloads[{i}].offset (m)", (3,))
            _check_dist(x.size, f"payload.payloads[{i}].size (m)", (3,), nonnegative=True)
            if not x.phases or any(not (1 <= ph <= n_sub) for ph in x.phases):
                raise ValueError(f"payload.payloads[{i}].phases must be 1-based ids in 1..{n_sub}; got {list(x.phases)}")
            for j, name in ((x.mass, "mass"), (x.offset, "offset"), (x.size, "size"), (p.airframe_mass, "airframe_mass"),
                            (p.airframe_inertia, "airframe_inertia")):
                if j.relative:
                    raise ValueError(f"payload.{name}: relative distributions have no nominal value in the payload model")
    if len(spec.settle_band) != 4 or not all(b > 0 for b in spec.settle_band):
        raise ValueError(f"settle_band must be 4 numbers > 0 (m, rad, rad, rad); got {list(spec.settle_band)}")
    spec = resolve_spec(spec, base)
    s = spec.schedule
    if s is not None:
        if s.dwell_time is None:
            raise ValueError("schedule needs 'dwell_time' (s) or 'dwell_factor' (multiple of vartheta* of (10))")
        if not (math.isfinite(s.dwell_time) and s.dwell_time > 0):
            raise ValueError(f"schedule.dwell_time must be > 0 (s); got {s.dwell_time}")
        if not s.chatter_bound >= 1:
            raise ValueError(f"schedule.chatter_bound N0 must be >= 1; got {s.chatter_bound}")
        if not (isinstance(s.max_switches, int) and s.max_switches >= 1):
            raise ValueError(f"schedule.max_switches must be an integer >= 1; got {s.max_switches}")
        if s.mean_extra_gap is not None and not s.mean_extra_gap >= 0:
            raise ValueError(f"schedule.mean_extra_gap must be >= 0 (s); got {s.mean_extra_gap}")
        if not 1 <= s.first_mode <= n_sub:
            raise ValueError(f"schedule.first_mode must be a 1-based id in 1..{n_sub}; got {s.first_mode}")
        if n_sub < 2:
            raise ValueError("schedule: random schedules need at least 2 subsystems")
        if s.controller_delay is not None:
            _check_dist(s.controller_delay, "schedule.controller_delay (s)", (), nonnegative=True)
        thr = float(adt_threshold(base.gains).threshold)
        if s.require_adt and not s.dwell_time > thr:
            raise ValueError(
                f"schedule.dwell_time = {s.dwell_time:.6g} s does not exceed the ADT threshold vartheta* = {thr:.4f} s "
                "of (10) for the base gains, and schedule.require_adt is set (raise dwell_time, or unset require_adt "
                "to study ADT-violating schedules)")
        if s.require_adt and any(p.split(".")[0] == "gains" and p.split(".")[1].split("[")[0] in ("k1", "k2", "q", "kappa_fraction")
                                 for p, _ in spec.params):
            raise ValueError("schedule.require_adt with sampled k1, k2, q or kappa_fraction: vartheta* varies per variant; "
                             "unset require_adt and read the per-variant 'adt_ok' column instead")
    if probe:
        import warnings

        from quadswitch_jax.core.params import PhysicalPlausibilityWarning

        batch = sample_variants(spec, base, jax.random.key(0), jnp.arange(probe))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", PhysicalPlausibilityWarning)
                validate_scenario(batch)
                validate_options(batch, config)
        except ValueError as err:
            raise ValueError(f"sampled variants are invalid: {err}") from None
    return spec


# --------------------------------------------------------------------------------------------- sampling


def _stable_id(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def _draw(d: Dist, key, shape, dtype, nominal=None):
    """One draw of ``d`` with the target ``shape`` (``relative``: times ``nominal``)."""
    dshape = () if d.shared else tuple(shape)
    f = lambda x: jnp.asarray(np.asarray(x, np.float64), dtype)  # noqa: E731
    k = d.kind
    if k == "fixed":
        x = jnp.broadcast_to(f(d.value), shape)
    elif k == "uniform":
        x = f(d.low) + (f(d.high) - f(d.low)) * jax.random.uniform(key, dshape, dtype)
    elif k == "normal":
        x = f(d.mean) + f(d.std) * jax.random.normal(key, dshape, dtype)
    elif k == "lognormal":
        x = jnp.exp(jnp.log(f(d.median)) + f(d.sigma) * jax.random.normal(key, dshape, dtype))
    else:
        values = f(d.values)
        if values.ndim == 1:
            x = values[jax.random.randint(key, dshape, 0, values.shape[0])]
        else:  # each listed value is a whole (indexed) leaf
            x = values[jax.random.randint(key, (), 0, values.shape[0])]
    x = jnp.broadcast_to(x, shape).astype(dtype)
    return x * nominal if d.relative else x


def _box_inertia(mass, size):
    sx, sy, sz = size[0] ** 2, size[1] ** 2, size[2] ** 2
    return mass / 12.0 * jnp.stack([sy + sz, sx + sz, sx + sy])


def _parallel_axis(mass, r):
    """Diagonal of m (|r|^2 I - r r^T)."""
    return mass * (jnp.sum(r * r) - r * r)


def payload_bodies(model: PayloadModel, key, n_subsystems: int, dtype):
    """Masses ``(N,)`` and diagonal inertias ``(N, 3)`` of the phases built from ``model`` (one draw)."""
    k_m, k_i = jax.random.fold_in(key, 1), jax.random.fold_in(key, 2)
    m0 = _draw(model.airframe_mass, k_m, (), dtype)
    i0 = _draw(model.airframe_inertia, k_i, (3,), dtype)
    loads = []
    for j, p in enumerate(model.payloads):
        kj = jax.random.fold_in(key, 100 + j)
        loads.append((_draw(p.mass, jax.random.fold_in(kj, 0), (), dtype), _draw(p.offset, jax.random.fold_in(kj, 1), (3,), dtype),
                      _draw(p.size, jax.random.fold_in(kj, 2), (3,), dtype), p.phases))
    masses, inertias = [], []
    for phase in range(1, n_subsystems + 1):
        carried = [(m, r, s) for m, r, s, ph in loads if phase in ph]
        total = m0 + sum((m for m, _, _ in carried), jnp.zeros((), dtype))
        com = sum((m * r for m, r, _ in carried), jnp.zeros(3, dtype)) / total
        inertia = i0 + _parallel_axis(m0, -com)
        for m, r, s in carried:
            inertia = inertia + _box_inertia(m, s) + _parallel_axis(m, r - com)
        masses.append(total)
        inertias.append(inertia)
    return jnp.stack(masses), jnp.stack(inertias)


def sample_schedule(spec: ScheduleSpec, key, n_subsystems: int, t_final: float, dtype) -> Schedule:
    """A random schedule satisfying Definition 1 with ADT ``spec.dwell_time`` and N0 (JAX; one draw).

    Switch j is placed at the earliest time Definition 1 allows given the earlier switches,
    max_i (t_i + (j - i + 1 - N0) vartheta), plus an exponential gap; the next subsystem is uniform
    over the others. Switches at or after ``t_final`` become +inf padding.
    """
    vt, n0 = float(spec.dwell_time), float(spec.chatter_bound)
    gap = vt / 2 if spec.mean_extra_gap is None else float(spec.mean_extra_gap)
    k_t, k_m = jax.random.split(key)
    gaps = gap * jax.random.exponential(k_t, (spec.max_switches,), dtype)
    hops = jax.random.randint(k_m, (spec.max_switches,), 1, n_subsystems)
    times = []
    for j in range(spec.max_switches):
        earliest = jnp.zeros((), dtype)
        for i in range(j):
            count = j - i + 1
            if count > n0:
                earliest = jnp.maximum(earliest, times[i] + (count - n0) * vt)
        if j:
            earliest = jnp.maximum(earliest, times[-1])
        times.append(earliest + gaps[j] + 1e-9)
    t = jnp.stack(times)
    t = jnp.where(t < t_final, t, jnp.inf).astype(dtype)
    modes = jnp.mod(spec.first_mode - 1 + jnp.concatenate([jnp.zeros(1, jnp.int32), jnp.cumsum(hops)]), n_subsystems)
    return Schedule(t, modes.astype(jnp.int32))


def sample_variant(spec: SweepSpec, base: Scenario, key, index) -> Scenario:
    """Variant ``index`` of the sweep: its draws use ``fold_in(key, index)`` only (one variant, jittable)."""
    vkey = jax.random.fold_in(key, index)
    scn = base
    for path, d in spec.params:
        group, field, idx = _parse_path(path)
        leaf = jnp.asarray(_leaf(scn, group, field))
        target = leaf[idx] if idx is not None else leaf
        value = _draw(d, jax.random.fold_in(vkey, _stable_id(path)), target.shape, leaf.dtype, nominal=target)
        new = leaf.at[idx].set(value) if idx is not None else value
        scn = dataclasses.replace(scn, **{group: dataclasses.replace(getattr(scn, group), **{field: new})})
    if spec.payload is not None:
        dtype = jnp.asarray(base.vehicle.mass).dtype
        mass, inertia = payload_bodies(spec.payload, jax.random.fold_in(vkey, _stable_id("payload")), base.n_subsystems, dtype)
        scn = dataclasses.replace(scn, vehicle=dataclasses.replace(scn.vehicle, mass=mass, inertia=inertia))
    if spec.schedule is not None:
        s = spec.schedule
        dtype = jnp.asarray(base.plant_schedule.switch_times).dtype
        # t_final is not part of the spec: the sampler pads at the schedule's own horizon (1e9 s), the
        # rollout never reaches later switches, and the metrics count only switches before t_final.
        plant = sample_schedule(s, jax.random.fold_in(vkey, _stable_id("schedule")), base.n_subsystems, 1e9, dtype)
        ctrl = plant
        if s.controller_delay is not None:
            delay = _draw(s.controller_delay, jax.random.fold_in(vkey, _stable_id("controller_delay")), (), dtype)
            ctrl = Schedule(plant.switch_times + delay, plant.modes)
        scn = dataclasses.replace(scn, plant_schedule=plant, controller_schedule=ctrl)
    # Each variant its own sensor-noise realisation (read only when config.sensors == "noisy"), drawn
    # from the base scenario's sensor.seed and the variant index: another base seed, other noise.
    seed = jax.random.randint(jax.random.fold_in(jax.random.key(base.sensor.seed), index), (), 0, jnp.iinfo(jnp.int32).max)
    scn = dataclasses.replace(scn, sensor=dataclasses.replace(scn.sensor, seed=seed.astype(jnp.int32)))
    return scn


@functools.partial(jax.jit, static_argnames="spec")
def sample_variants(spec: SweepSpec, base: Scenario, key, indices) -> Scenario:
    """Variants ``indices`` as one batched Scenario (every leaf with a leading axis)."""
    return jax.vmap(lambda i: sample_variant(spec, base, key, i))(indices)


# --------------------------------------------------------------------------------------------- metrics


class SweepMetrics(NamedTuple):
    """Running metrics of one variant (the :data:`SWEEP` observer's carry). Segment s is the
    interval from plant switch s (s = 0: t = 0) to the next; K switch slots give K + 1 segments.

    Attributes:
        sum_sq_error: ``(4,)`` sum of e_i^2 after the transient.
        n_samples: ``()`` post-transient samples.
        max_abs_error: ``(4,)`` max |e_i| after the transient.
        segment_peak: ``(K+1, 4)`` max |e_i| in each segment (segment 0 from t = 0, the others after
            the transient window only).
        segment_last_out: ``(K+1,)`` s, last sample time in the segment outside the settle band (-1: none).
        segment_out_now: ``(K+1,)`` bool, the segment's latest sample was outside the band.
        sum_sq_control: ``(4,)`` sum of tau_i^2 (times dt: the effort integral).
        max_thrust: ``()`` N.
        max_lateral: ``()`` m, max horizontal distance from ``lateral.position_ref`` ((0, 0) by default).
        diverged: ``()`` bool.
        diverged_step: ``()`` int32, -1 if none.
    """

    sum_sq_error: jax.Array
    n_samples: jax.Array
    max_abs_error: jax.Array
    segment_peak: jax.Array
    segment_last_out: jax.Array
    segment_out_now: jax.Array
    sum_sq_control: jax.Array
    max_thrust: jax.Array
    max_lateral: jax.Array
    diverged: jax.Array
    diverged_step: jax.Array


def _init(scenario, config) -> SweepMetrics:
    del config
    dtype = jnp.asarray(scenario.initial.position).dtype
    k = jnp.shape(scenario.plant_schedule.switch_times)[-1]
    z4 = jnp.zeros(4, dtype)
    return SweepMetrics(z4, jnp.zeros((), jnp.int32), z4, jnp.zeros((k + 1, 4), dtype), jnp.full((k + 1,), -1.0, dtype),
                        jnp.zeros((k + 1,), bool), z4, jnp.zeros((), dtype), jnp.zeros((), dtype), jnp.zeros((), bool),
                        jnp.full((), -1, jnp.int32))


def settle_reference(scenario: Scenario, plant_mode, controller_mode, controller: str = "switched_adaptive") -> jax.Array:
    """e* = (e_z*, 0, 0, 0), the static error the controller settles to under a constant payload
    (``Controller.static_error``: -m g / (D_z K1_z) for the adaptive law, g (1 - m / m_1) / Kp for the PD,
    0 or the clamped integral's remainder for the PID)."""
    ez = CONTROLLERS[controller].static_error(scenario, plant_mode, controller_mode)
    return jnp.zeros(4, ez.dtype).at[0].set(ez)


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
        seg = jnp.searchsorted(times, s.t, side="right")
        # segment 0 (the initial transient) counts from t = 0, later segments only after the transient window
        here = (jnp.arange(times.shape[-1] + 1) == seg) & live & (use | (seg == 0))
        dev = jnp.abs(e - settle_reference(scenario, s.plant_mode, s.controller_mode, config.controller))
        out = jnp.any(dev > jnp.asarray(band, dev.dtype))
        lateral = jnp.sqrt(jnp.sum((s.position[:2] - scenario.lateral.position_ref) ** 2))
        return SweepMetrics(
            sum_sq_error=c.sum_sq_error + jnp.where(use, e * e, 0.0),
            n_samples=c.n_samples + use.astype(jnp.int32),
            max_abs_error=jnp.where(use, jnp.maximum(c.max_abs_error, ae), c.max_abs_error),
            segment_peak=jnp.where(here[:, None], jnp.maximum(c.segment_peak, ae), c.segment_peak),
            segment_last_out=jnp.where(here & out, s.t, c.segment_last_out),
            segment_out_now=jnp.where(here, out, c.segment_out_now),
            sum_sq_control=c.sum_sq_control + jnp.where(live, s.control * s.control, 0.0),
            max_thrust=jnp.where(live, jnp.maximum(c.max_thrust, s.control[0]), c.max_thrust),
            max_lateral=jnp.where(live, jnp.maximum(c.max_lateral, lateral), c.max_lateral),
            diverged=c.diverged | s.diverged_now,
            diverged_step=jnp.where(s.diverged_now, s.step, c.diverged_step),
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
    cols = collections.OrderedDict()  # keeps the column order through vmap
    max_e = jnp.where(m.n_samples > 0, m.max_abs_error, jnp.nan)
    for i, (c, u) in enumerate(zip(COORDS, UNITS)):
        cols[f"rms_e_{c}_{u}"] = rms[i]
    for i, (c, u) in enumerate(zip(COORDS, UNITS)):
        cols[f"max_e_{c}_{u}"] = max_e[i]
    cols["max_e_att_rad"] = jnp.max(max_e[1:])
    cols["switch_peak_e_z_m"] = peak_max[0]
    cols["switch_peak_e_att_rad"] = jnp.max(peak_max[1:])
    cols["settle_time_max_s"] = settle_max
    cols["n_unsettled"] = jnp.sum(jnp.isinf(settle)).astype(jnp.int32)
    cols["settle_time_initial_s"] = settle[0]
    for i, name in enumerate(("T_N2s", "tau_phi_N2s", "tau_theta_N2s", "tau_psi_N2m2s")):
        cols[f"effort_{name}"] = effort[i]
    cols["max_thrust_N"] = m.max_thrust
    cols["max_lateral_m"] = m.max_lateral
    cols["diverged"] = m.diverged
    cols["diverged_time_s"] = jnp.where(m.diverged, m.diverged_step.astype(dtype) * dt, jnp.nan)
    cols["n_switches"] = jnp.sum(occurred).astype(jnp.int32)
    cols["n_switches_scored"] = jnp.sum(scored).astype(jnp.int32)
    cols["schedule_adt_s"] = adt
    cols["adt_threshold_s"] = thr.astype(dtype)
    cols["adt_ok"] = adt > thr
    v = scenario.vehicle
    for k in range(v.mass.shape[-1]):
        cols[f"mass_{k + 1}_kg"] = v.mass[k]
        for a, axis in enumerate(("xx", "yy", "zz")):
            cols[f"inertia_{axis}_{k + 1}_kgm2"] = v.inertia[k, a]
    for path, _ in spec.params:
        group, field, idx = _parse_path(path)
        if f"{group}.{field}" in ("vehicle.mass", "vehicle.inertia"):
            continue
        leaf = jnp.asarray(_leaf(scenario, group, field))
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


# --------------------------------------------------------------------------------------------- running


def sweep_config(config: SimConfig) -> SimConfig:
    """The config a sweep runs: ``save_every = n_steps`` (a sweep keeps metrics, not trajectories)."""
    return dataclasses.replace(config, save_every=config.n_steps)


def _variant_outputs(spec, config, base, key, index):
    scn = sample_variant(spec, base, key, index)
    res = rollout(scn, config, make_observer(spec.settle_band))
    return finalize(res.metrics, scn, config, spec)


_COMPILED: dict = {}
_EXECUTABLES: dict = {}  # compiled chunk executables, by spec, config, devices, batch and base signature


def _chunk_fn(spec: SweepSpec, config: SimConfig, devices: tuple):
    """The jitted chunk function for (spec, config, devices), sharded on the variant axis."""
    key = (spec, config, devices)
    if key not in _COMPILED:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(np.asarray(devices), ("variants",))
        rep, shard = NamedSharding(mesh, PartitionSpec()), NamedSharding(mesh, PartitionSpec("variants"))

        def run(base, key_, indices):
            return jax.vmap(lambda i: _variant_outputs(spec, config, base, key_, i))(indices)

        _COMPILED[key] = (jax.jit(run, in_shardings=(rep, rep, shard), out_shardings=shard), mesh, rep, shard)
    return _COMPILED[key]


def _floats_in(tree) -> int:
    return sum(int(np.prod(np.shape(x))) for x in jax.tree.leaves(tree))


def bytes_per_variant(base: Scenario, spec: SweepSpec) -> int:
    """Estimated device memory of one variant in flight: scenario, state, metric carry and the step's
    temporaries (x 32, measured on CPU with ``benchmarks/sweep.py``), plus its row of outputs."""
    itemsize = jnp.asarray(base.vehicle.mass).dtype.itemsize
    k = spec.schedule.max_switches if spec.schedule is not None else int(np.shape(base.plant_schedule.switch_times)[-1])
    carry = 12 + 6 * base.n_subsystems + 8 + 8 * (k + 1) + 16
    return itemsize * (32 * (_floats_in(base) + carry) + 64 + 8 * k)


def available_memory_bytes(device=None) -> int:
    """Free memory to size chunks by: the device's limit for accelerators, MemAvailable on CPU."""
    device = device or jax.devices()[0]
    if device.platform != "cpu":
        try:
            stats = device.memory_stats() or {}
            if "bytes_limit" in stats:
                return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
        except Exception:  # noqa: BLE001 -- backends without memory stats
            pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 4 << 30


def chunk_size_for_budget(base: Scenario, spec: SweepSpec, n_devices: int, memory_budget: int | None = None, *,
                          max_per_device: int = 16384) -> int:
    """Variants per chunk: the memory budget (bytes, over all devices; default half of the free
    memory) divided by :func:`bytes_per_variant`, capped at ``max_per_device`` per device (so progress
    and resume stay fine-grained) and rounded down to a multiple of ``n_devices``."""
    budget = memory_budget if memory_budget is not None else available_memory_bytes() // 2
    per_device = max(1, min(max_per_device, int(budget // n_devices // bytes_per_variant(base, spec))))
    return per_device * n_devices


def _versions() -> dict:
    import quadswitch_jax

    return {"quadswitch_jax": getattr(quadswitch_jax, "__version__", "unknown"), "jax": jax.__version__,
            "numpy": np.__version__, "format": FORMAT_VERSION}


def _manifest(spec, seed, n, config, base, chunk_size) -> dict:
    from quadswitch_jax import io

    return {"spec": spec_to_dict(spec), "seed": int(seed), "n_variants": int(n), "config": dataclasses.asdict(config),
            "base_scenario": io.scenario_to_dict(base), "dtype": str(jnp.asarray(base.vehicle.mass).dtype),
            "versions": _versions(), "chunk_size": int(chunk_size)}


def _json_roundtrip(x):
    return json.loads(json.dumps(x))


def _check_resume(recorded: dict, asked: dict, out: Path) -> None:
    diffs = [k for k in ("spec", "seed", "n_variants", "config", "base_scenario", "dtype", "versions")
             if _json_roundtrip(recorded.get(k)) != _json_roundtrip(asked[k])]
    if diffs:
        detail = "; ".join(f"{k}: recorded {json.dumps(recorded.get(k))[:200]} vs asked {json.dumps(asked[k])[:200]}"
                           for k in diffs)
        raise ValueError(f"cannot resume {out}: its recorded {', '.join(diffs)} differ(s) from this sweep ({detail}). "
                         "Use a new --out directory, or ask for the recorded sweep.")


class SweepResult(NamedTuple):
    """Outputs of :func:`run_sweep`.

    Attributes:
        columns: per-variant scalar columns (name -> ``(n,)`` NumPy array), in variant order.
        arrays: per-variant per-switch arrays (``switch_times_s (n, K)``, ``switch_peak_abs_e (n, K, 4)``,
            ``switch_settle_time_s (n, K)``, ``switch_subsystem (n, K+1)``).
        summary: the ``summary.json`` content.
    """

    columns: dict
    arrays: dict
    summary: dict


def _gather(tree):
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree.map(np.asarray, jax.device_get(tree))


def run_sweep(spec: SweepSpec, n: int, seed: int, config: SimConfig, base: Scenario | None = None, *,
              out: str | os.PathLike | None = None, chunk_size: int | None = None, memory_budget: int | None = None,
              resume: bool = False, progress: bool = True, devices=None) -> SweepResult:
    """Run ``n`` variants of ``base`` drawn from ``spec`` with ``seed``, chunked and sharded.

    Args:
        spec: what varies (validated here, before anything runs).
        n: number of variants.
        seed: PRNG seed; variant i uses ``fold_in(key(seed), i)``.
        config: the simulation config (its ``save_every`` is ignored: no trajectories are kept).
        base: the base scenario (default :func:`quadswitch_jax.paper_scenario`).
        out: directory for the manifest and finished chunks (enables resume); None keeps all in memory.
        chunk_size: variants per chunk (rounded up to a multiple of the device count); default from
            ``memory_budget`` (:func:`chunk_size_for_budget`).
        memory_budget: bytes for the chunks in flight, over all devices.
        resume: continue the sweep recorded in ``out``; refused if anything recorded differs.
        progress: progress bar on stderr.
        devices: the devices to shard over (default all of ``jax.devices()``).

    Returns:
        :class:`SweepResult`; diverged variants are flagged in ``columns["diverged"]`` (their other
        metrics are frozen at the last good step and left out of the summary statistics).
    """
    from quadswitch_jax.scenarios import paper_scenario

    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n (number of variants) must be an integer >= 1; got {n!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0; got {seed!r}")
    base = paper_scenario() if base is None else base
    config = sweep_config(config)
    spec = validate_spec(spec, base, config)
    devices = tuple(jax.devices() if devices is None else devices)
    nd = len(devices)
    if chunk_size is not None and not (isinstance(chunk_size, (int, np.integer)) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be an integer >= 1; got {chunk_size!r}")
    auto = chunk_size is None
    cs = chunk_size_for_budget(base, spec, nd, memory_budget) if auto else int(chunk_size)
    cs = min(cs, -(-n // nd) * nd)  # never compile a batch larger than the (device-rounded) sweep
    out_dir = Path(out) if out is not None else None
    writer = jax.process_index() == 0
    done_chunks: dict[int, Path] = {}
    if out_dir is not None:
        mpath = out_dir / MANIFEST
        if mpath.exists():
            if not resume:
                raise ValueError(f"{out_dir} already holds a sweep ({MANIFEST}); pass resume=True (--resume) to continue it "
                                 "or choose another output directory")
            recorded = json.loads(mpath.read_text())
            _check_resume(recorded, _manifest(spec, seed, n, config, base, cs), out_dir)
            if not auto and cs != recorded["chunk_size"]:
                raise ValueError(f"cannot resume {out_dir} with chunk_size {chunk_size}: it was recorded with "
                                 f"{recorded['chunk_size']} (leave --chunk-size out to reuse it)")
            cs = int(recorded["chunk_size"])
            for p in sorted((out_dir / "chunks").glob("chunk_*.npz")):
                done_chunks[int(p.stem.split("_")[1])] = p
        elif writer:
            (out_dir / "chunks").mkdir(parents=True, exist_ok=True)
            mpath.write_text(json.dumps(_manifest(spec, seed, n, config, base, cs), indent=1))
    padded = -(-cs // nd) * nd  # the compiled batch: a multiple of the device count
    n_chunks = -(-n // cs)
    fn, mesh, rep, shard = _chunk_fn(spec, config, devices)
    key = jax.random.key(seed)
    base_rep = jax.device_put(base, rep)
    key_rep = jax.device_put(key, rep)

    bar = Progress(n, "variants", done=sum(min(cs, n - c * cs) for c in done_chunks if c < n_chunks), enabled=progress)
    results: list = [None] * n_chunks
    t0 = time.perf_counter()
    compile_s = None
    ran = 0
    for c in range(n_chunks):
        start, stop = c * cs, min((c + 1) * cs, n)
        if c in done_chunks:
            continue
        idx = np.arange(start, start + padded, dtype=np.int32)
        idx = np.minimum(idx, stop - 1)  # pad the last chunk with copies of its last variant
        idx_arr = jax.make_array_from_callback(idx.shape, shard, lambda s, idx=idx: idx[s])
        if compile_s is None:
            tc = time.perf_counter()
            sig = (spec, config, devices, padded, jax.tree.structure(base),
                   tuple((np.shape(x), str(jnp.asarray(x).dtype)) for x in jax.tree.leaves(base)))
            if sig not in _EXECUTABLES:
                _EXECUTABLES[sig] = fn.lower(base_rep, key_rep, idx_arr).compile()
            compiled = _EXECUTABLES[sig]
            compile_s = time.perf_counter() - tc
            bar.t0 = time.perf_counter()  # the rate and ETA count running, not compiling
        res = _gather(compiled(base_rep, key_rep, idx_arr))
        res = jax.tree.map(lambda x: x[: stop - start], res)
        results[c] = res
        ran += stop - start
        if out_dir is not None and writer:
            flat = {f"c/{k}": v for k, v in res["columns"].items()} | {f"a/{k}": v for k, v in res["arrays"].items()}
            tmp = out_dir / "chunks" / f".tmp_{c:06d}.npz"
            with open(tmp, "wb") as f:
                np.savez(f, **flat)
            os.replace(tmp, out_dir / "chunks" / f"chunk_{c:06d}.npz")
        bar.update(sum(min(cs, n - i * cs) for i in range(n_chunks) if results[i] is not None or i in done_chunks), force=True)
    bar.close()
    wall = time.perf_counter() - t0
    for c, p in done_chunks.items():
        if c < n_chunks:
            with np.load(p) as z:
                results[c] = {"columns": {k[2:]: z[k] for k in z.files if k.startswith("c/")},
                              "arrays": {k[2:]: z[k] for k in z.files if k.startswith("a/")}}
    columns = {k: np.concatenate([r["columns"][k] for r in results]) for k in results[0]["columns"]}
    arrays = {k: np.concatenate([r["arrays"][k] for r in results]) for k in results[0]["arrays"]}
    summary = summarize(columns)
    run_s = wall - (compile_s or 0.0)
    summary.update({
        "wall_time_s": wall, "compile_time_s": compile_s, "variants_run": ran, "variants_resumed": n - ran,
        "variants_per_s": ran / run_s if ran and run_s > 0 else None,
        "chunk_size": cs, "chunk_size_source": "memory_budget" if auto else "explicit",
        "bytes_per_variant_estimate": bytes_per_variant(base, spec), "n_chunks": n_chunks,
        "devices": [str(d) for d in devices], "process_count": jax.process_count(),
        "t_final_s": config.t_final, "dt_s": config.dt, "steps": config.n_steps,
        "transient_window_s": [0.0, config.metrics_start], "divergence_bound_xi": config.divergence_bound,
        "settle_band": {"z_m": spec.settle_band[0], "phi_rad": spec.settle_band[1], "theta_rad": spec.settle_band[2],
                        "psi_rad": spec.settle_band[3], "reference": "e* = (e_z*, 0, 0, 0), e_z* the controller's static height error (sweep.settle_reference)"},
        "adt_threshold_base_s": float(adt_threshold(base.gains).threshold),
        "provenance": {**_manifest(spec, seed, n, config, base, cs), "python": platform.python_version(),
                       "platform": platform.platform(), "backend": jax.default_backend()},
    })
    return SweepResult(columns, arrays, summary)


# --------------------------------------------------------------------------------------------- statistics


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n (default 95 %)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


QUANTILES = (0.05, 0.5, 0.95, 0.99)


def summarize(columns: dict) -> dict:
    """n, divergences with a Wilson 95 % interval, and quantiles 5/50/95/99 of every numeric column
    over the non-diverged variants (non-finite values, e.g. an unsettled switch's +inf, are counted
    apart and left out of the quantiles)."""
    div = np.asarray(columns["diverged"], bool)
    n, k = int(div.size), int(div.sum())
    lo, hi = wilson_interval(k, n)
    stats = {}
    for name, v in columns.items():
        v = np.asarray(v)
        if name in ("diverged", "adt_ok") or v.dtype == bool:
            continue
        x = v[~div].astype(np.float64)
        fin = x[np.isfinite(x)]
        entry = {"n_finite": int(fin.size), "n_nonfinite": int(x.size - fin.size)}
        if fin.size:
            entry.update({f"q{int(q * 100):02d}": float(np.quantile(fin, q)) for q in QUANTILES})
            entry.update({"mean": float(fin.mean()), "min": float(fin.min()), "max": float(fin.max())})
        stats[name] = entry
    adt_ok = np.asarray(columns.get("adt_ok", np.ones(n, bool)), bool)
    by_adt = {}
    for label, mask in (("adt_ok", adt_ok), ("adt_violated", ~adt_ok)):
        m = int(mask.sum())
        if m:
            kk = int((div & mask).sum())
            by_adt[label] = {"n_variants": m, "n_diverged": kk, "failure_rate": kk / m, "failure_rate_ci95": list(wilson_interval(kk, m))}
    return {"n_variants": n, "n_diverged": k, "failure_rate": k / n if n else 0.0, "failure_rate_ci95": [lo, hi],
            "failure_rate_ci_method": "Wilson score, 95 %", "by_schedule_adt": by_adt, "metrics": stats}


# --------------------------------------------------------------------------------------------- files


def write_outputs(result: SweepResult, out) -> list[Path]:
    """Write ``metrics.npz`` (columns and per-switch arrays), ``metrics.csv`` and ``summary.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cols = result.columns
    np.savez_compressed(out / "metrics.npz", variant=np.arange(len(cols["diverged"])), **cols, **result.arrays)
    names = list(cols)
    n = len(cols["diverged"])
    with open(out / "metrics.csv", "w") as f:
        f.write(",".join(["variant"] + names) + "\n")
        mats = [np.asarray(cols[k]) for k in names]
        for i in range(n):
            f.write(",".join([str(i)] + [_fmt(m[i]) for m in mats]) + "\n")
    (out / "summary.json").write_text(json.dumps(_jsonable(result.summary), indent=1))
    return [out / "metrics.npz", out / "metrics.csv", out / "summary.json"]


def _fmt(x) -> str:
    if isinstance(x, (np.bool_, bool)):
        return "1" if x else "0"
    if np.issubdtype(np.asarray(x).dtype, np.integer):
        return str(int(x))
    return repr(float(x))


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None if math.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return _jsonable(x.item())
    return x


def load_metrics(out) -> dict:
    """Read ``metrics.npz`` back as a dict of arrays."""
    with np.load(Path(out) / "metrics.npz") as z:
        return {k: z[k] for k in z.files}


def resimulate(spec: SweepSpec, seed: int, index: int, config: SimConfig, base: Scenario | None = None, observer=None):
    """Re-run variant ``index`` of a sweep with its trajectory saved (``config.save_every``), via
    :func:`quadswitch_jax.core.rollout`: returns ``(scenario, RolloutResult)``."""
    from quadswitch_jax.core.rollout import rollout_jit
    from quadswitch_jax.scenarios import paper_scenario

    base = paper_scenario() if base is None else base
    spec = resolve_spec(spec, base)
    batch = sample_variants(spec, base, jax.random.key(seed), jnp.asarray([index], jnp.int32))
    scn = jax.tree.map(lambda x: x[0], batch)
    return scn, rollout_jit(scn, config, observer or make_observer(spec.settle_band))


def worst_variants(columns: dict, metric: str = "max_e_z_m", k: int = 3, include_diverged: bool = True) -> list[int]:
    """Indices of the ``k`` worst variants: diverged ones first (earliest divergence first), then
    by ``metric`` descending."""
    div = np.asarray(columns["diverged"], bool)
    order = []
    if include_diverged:
        t = np.asarray(columns["diverged_time_s"], float)
        order += [int(i) for i in np.argsort(np.where(div, t, np.inf))[: int(div.sum())]]
    v = np.where(div, -np.inf, np.nan_to_num(np.asarray(columns[metric], float), nan=-np.inf))
    order += [int(i) for i in np.argsort(-v, kind="stable") if not div[i]]
    return order[:k]
