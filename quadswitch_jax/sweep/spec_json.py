"""The JSON form of a sweep spec: :func:`spec_from_dict` (refusing unknown keys and values of the wrong
type, naming them), :func:`spec_to_dict` (its inverse) and :func:`load_spec`."""

from __future__ import annotations

import dataclasses

import numpy as np

from quadswitch_jax import outdir
from quadswitch_jax.sim.scenario_files import describe, json_array, json_bool, json_int, json_number, load_json
from quadswitch_jax.sweep.distributions import KINDS
from quadswitch_jax.sweep.spec import DEFAULT_SETTLE_BAND, Dist, Payload, PayloadModel, ScheduleSpec, SweepSpec, hashable


def _dist_from(value, where: str) -> Dist:
    if not isinstance(value, dict):
        return Dist("fixed", value=hashable(json_array(value, f"{where} (a fixed value, or a distribution object)")))
    kind = value.get("dist", "fixed" if "value" in value else None)
    if not isinstance(kind, str) or kind not in KINDS:
        raise ValueError(f"{where}.dist must be one of {sorted(KINDS)}; got {describe(kind)}")
    allowed = set(KINDS[kind]) | {"dist", "relative", "shared"}
    unknown = set(value) - allowed
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)} for dist {kind!r}; allowed {sorted(allowed)}")
    missing = [k for k in KINDS[kind] if k not in value]
    if missing:
        raise ValueError(f"{where}: dist {kind!r} needs {missing}")
    fields = {k: hashable(json_array(value[k], f"{where}.{k}")) for k in KINDS[kind]}
    flags = {k: json_bool(value[k], f"{where}.{k}") for k in ("relative", "shared") if k in value}
    return Dist(kind, **flags, **fields)


def _object(value, where: str, what: str) -> dict:
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be a JSON object ({what}); got {describe(value)}")
    return value


def _dist_to(d: Dist) -> dict:
    out = {"dist": d.kind, **{k: getattr(d, k) for k in KINDS[d.kind]}}
    if d.relative:
        out["relative"] = True
    if d.shared:
        out["shared"] = True
    return out


def spec_from_dict(data: dict) -> SweepSpec:
    """The :class:`SweepSpec` of a JSON-style dict (the format: :mod:`quadswitch_jax.sweep`, docs/sweeps.md); unknown keys and values of the wrong
    type (a string for a number, ``"false"`` for a boolean, 2.7 for an integer) raise ``ValueError``."""
    data = outdir.from_json(data)  # "inf" as the package writes it is a number
    if not isinstance(data, dict):
        raise ValueError(f"a sweep spec must be a JSON object; got {describe(data)}")
    unknown = set(data) - {"params", "payload", "schedule", "settle_band"}
    if unknown:
        raise ValueError(f"unknown sweep spec section(s) {sorted(unknown)}; known: params, payload, schedule, settle_band")
    params = _object(data.get("params", {}) or {}, "sweep spec 'params'", "parameter paths mapped to distributions")
    entries = tuple(sorted((str(k), _dist_from(v, f"params[{k!r}]")) for k, v in params.items()))
    payload = None
    if data.get("payload") is not None:
        p = _object(data["payload"], "payload", "airframe_mass, airframe_inertia, payloads")
        bad = set(p) - {"airframe_mass", "airframe_inertia", "payloads"}
        if bad:
            raise ValueError(f"unknown payload key(s) {sorted(bad)}; known: airframe_mass, airframe_inertia, payloads")
        for key in ("airframe_mass", "airframe_inertia"):
            if key not in p:
                raise ValueError(f"payload needs {key!r}")
        items = p.get("payloads", [])
        if not isinstance(items, list):
            raise ValueError(f"payload.payloads must be a list of payload objects; got {describe(items)}")
        loads = []
        for i, item in enumerate(items):
            item = _object(item, f"payload.payloads[{i}]", "mass, phases, optional offset and size")
            bad = set(item) - {"mass", "offset", "size", "phases"}
            if bad or "mass" not in item or "phases" not in item:
                raise ValueError(f"payload.payloads[{i}] needs 'mass' and 'phases' (optional 'offset', 'size'); got keys {sorted(item)}")
            phases = json_array(item["phases"], f"payload.payloads[{i}].phases", integer=True)
            if phases.ndim != 1:
                raise ValueError(f"payload.payloads[{i}].phases must be a list of 1-based ids; got {describe(item['phases'])}")
            loads.append(Payload(
                mass=_dist_from(item["mass"], f"payload.payloads[{i}].mass"),
                offset=_dist_from(item.get("offset", [0.0, 0.0, 0.0]), f"payload.payloads[{i}].offset"),
                size=_dist_from(item.get("size", [0.0, 0.0, 0.0]), f"payload.payloads[{i}].size"),
                phases=tuple(int(x) for x in phases),
            ))
        payload = PayloadModel(_dist_from(p["airframe_mass"], "payload.airframe_mass"),
                               _dist_from(p["airframe_inertia"], "payload.airframe_inertia"), tuple(loads))
    schedule = None
    if data.get("schedule") is not None:
        s = dict(_object(data["schedule"], "schedule", "dwell_time or dwell_factor, chatter_bound, max_switches, ..."))
        names = {f.name for f in dataclasses.fields(ScheduleSpec)}
        bad = set(s) - names
        if bad:
            raise ValueError(f"unknown schedule key(s) {sorted(bad)}; known: {sorted(names)}")
        if s.get("controller_delay") is not None:
            s["controller_delay"] = _dist_from(s["controller_delay"], "schedule.controller_delay")
        for k in ("dwell_time", "dwell_factor", "chatter_bound", "mean_extra_gap"):
            if s.get(k) is not None:
                s[k] = json_number(s[k], f"schedule.{k}")
        for k in ("max_switches", "first_mode"):
            if k in s:
                s[k] = json_int(s[k], f"schedule.{k}")
        if "require_adt" in s:
            s["require_adt"] = json_bool(s["require_adt"], "schedule.require_adt")
        schedule = ScheduleSpec(**s)
    band = json_array(data.get("settle_band", list(DEFAULT_SETTLE_BAND)), "settle_band")
    try:
        band = tuple(np.broadcast_to(band, (4,)).tolist())
    except ValueError:
        raise ValueError(f"settle_band must be 4 numbers > 0 (m, rad, rad, rad) or one for all; got shape {band.shape}") from None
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
    """Read a JSON sweep spec (``ValueError`` for a missing, unreadable or malformed file, naming it)."""
    return spec_from_dict(load_json(path, "spec file"))
