"""JSON round-trips of scenarios, configs and gains; ``.npz`` of trajectories.

The JSON form mirrors the pytrees: ``{"vehicle": {"mass": [...], ...}, "gains": {...},
"adaptive_init": {...}, "disturbance": {...}, "reference": {...}, "initial": {...},
"plant_schedule": {"switch_times": [...], "subsystems": [1, 2, ...]}, "controller_schedule": ...,
"config": {"dt": ..., ...}}``. Subsystem ids are 1-based here, as in the paper. Any subset may be
given as an override of a base scenario; a value that broadcasts to the base leaf's shape is
broadcast (``"alpha": 0.7`` sets every alpha), except a profile table (``knot_time``, ``window_height``,
..., see docs/missions.md), which takes the file's shape: the file gives its rows, ``[]`` empties it.
Empty profile tables are left out of :func:`scenario_to_dict`. When ``plant_schedule`` is overridden and
``controller_schedule`` is not, the controller follows the new plant schedule.

Every value is parsed by type before it is used (:func:`json_array`, :func:`json_bool`,
:func:`json_int`, :func:`json_number`): a leaf takes a number or a rectangular (nested) list of numbers
(integers where the leaf is an integer one: seeds, subsystem ids, segment kinds), never a boolean, a
string or null; a config field takes its own type (booleans only ``true``/``false``, integers integral).
Errors are ``ValueError`` naming the parameter, the value and the rule.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax import outdir
from quadswitch_jax.sim.params import (
    PARAMETER_GROUPS,
    SCHEDULES,
    GainParams,
    Scenario,
    SimConfig,
    custom_groups,
    parameter_group,
    table_fields,
    with_parameter_group,
)
from quadswitch_jax.core.switching import Schedule, finite_switch_times, make_schedule


MAX_JSON_DEPTH = 8
"""Deepest nesting of lists a JSON value may have (profile tables are 2-D; batches do not come from files)."""


def describe(value) -> str:
    """A JSON value as a message shows it: ``true``, ``null``, ``the string '5'``, ``an object``, ``2.7``."""
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if value is None:
        return "null"
    if isinstance(value, str):
        return f"the string {value[:40]!r}"
    if isinstance(value, dict):
        return f"an object {json.dumps(value)[:60]}"
    if isinstance(value, (list, tuple)):
        return f"a list {json.dumps(value, default=str)[:60]}"
    return repr(value)[:60]


def _shape_of(value, where: str, depth: int = 0) -> tuple:
    if isinstance(value, (np.ndarray, np.generic)):  # from Python callers: numbers of a numeric dtype
        if value.dtype == bool or not (np.issubdtype(value.dtype, np.integer) or np.issubdtype(value.dtype, np.floating)):
            raise ValueError(f"{where} must be a number or a (nested) list of numbers; got an array of dtype {value.dtype}")
        return value.shape
    if isinstance(value, bool) or not isinstance(value, (int, float, list, tuple)):
        raise ValueError(f"{where} must be a number or a (nested) list of numbers; got {describe(value)}")
    if not isinstance(value, (list, tuple)):
        return ()
    if depth >= MAX_JSON_DEPTH:
        raise ValueError(f"{where} is nested more than {MAX_JSON_DEPTH} lists deep; give a number or a list of numbers")
    shapes = {_shape_of(v, where, depth + 1) for v in value}
    if len(shapes) > 1:
        raise ValueError(f"{where} must be a rectangular (nested) list of numbers; its rows differ in shape "
                         f"(lengths {sorted(len(s) and s[0] for s in shapes)}): {describe(value)}")
    return (len(value),) + (shapes.pop() if shapes else ())


def json_array(value, where: str, *, integer: bool = False) -> np.ndarray:
    """A JSON number or rectangular (nested) list of numbers as float64 NumPy (``integer``: int64 of integral
    numbers); booleans, strings, null, objects, ragged or too deeply nested lists raise ``ValueError`` naming ``where``."""
    _shape_of(value, where)
    try:
        a = np.array(value, dtype=np.float64)
    except OverflowError:
        raise ValueError(f"{where}: a number is too large for a float; got {describe(value)}") from None
    if integer:
        if not np.all(np.isfinite(a) & (a == np.round(a))):
            raise ValueError(f"{where} must be integers; got {describe(value)}")
        if a.size and np.max(np.abs(a)) >= 2.0 ** 63:
            raise ValueError(f"{where}: an integer is too large; got {describe(value)}")
        a = a.astype(np.int64)
    return a


def json_bool(value, where: str) -> bool:
    """A JSON boolean (``true``/``false``); anything else (``"false"``, 0, 1) raises ``ValueError``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{where} must be true or false (a JSON boolean); got {describe(value)}")
    return bool(value)


def json_number(value, where: str) -> float:
    """A JSON number (not a boolean) as a float."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{where} must be a number; got {describe(value)}")
    try:
        return float(value)
    except OverflowError:
        raise ValueError(f"{where}: the number is too large; got {describe(value)}") from None


def json_int(value, where: str) -> int:
    """A JSON integer (an integral number, not a boolean: 2 or 2.0, not 2.7 or true) as an int."""
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        return int(value)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{where} must be an integer; got {describe(value)}")
    return int(value)


def _override_group(obj, values: dict, where: str):
    if not isinstance(values, dict):
        raise ValueError(f"{where} must be a JSON object of fields; got {describe(values)}")
    names = {f.name for f in dataclasses.fields(obj)}
    tables = table_fields(obj)
    changes = {}
    for key, value in values.items():
        if key not in names:
            raise ValueError(f"unknown parameter {where}.{key}; known: {sorted(names)}")
        base = np.asarray(getattr(obj, key))
        integer = bool(np.issubdtype(base.dtype, np.integer))
        new = json_array(value, f"{where}.{key}", integer=integer)
        if integer:
            info = np.iinfo(base.dtype)
            if new.size and (new.min() < info.min or new.max() > info.max):
                raise ValueError(f"{where}.{key} must be integers in [{info.min}, {info.max}] ({base.dtype}); "
                                 f"got {describe(value)}")
        if key in tables:  # a profile table: the file gives its rows (never broadcast); [] empties it
            changes[key] = jnp.asarray(new.reshape((0,) + base.shape[1:]) if new.size == 0 else new, dtype=base.dtype)
            continue
        try:
            new = np.broadcast_to(new, base.shape) if new.shape != base.shape else new
        except ValueError:
            pass  # a new shape (e.g. another N): validation checks consistency
        changes[key] = jnp.asarray(new, dtype=base.dtype)
    return dataclasses.replace(obj, **changes)


def _schedule_from(values, where: str) -> Schedule:
    if not isinstance(values, dict) or set(values) - {"switch_times", "subsystems"}:
        raise ValueError(f"{where} must be {{'switch_times': [...], 'subsystems': [1-based ids]}}; got {describe(values)}")
    for key in ("switch_times", "subsystems"):
        if key not in values:
            raise ValueError(f"{where} needs the key {key!r}")
    times = json_array(values["switch_times"], f"{where}.switch_times")
    ids = json_array(values["subsystems"], f"{where}.subsystems", integer=True)
    for key, a in (("switch_times", times), ("subsystems", ids)):
        if a.ndim > 1:
            raise ValueError(f"{where}.{key} must be a flat list; got shape {a.shape}")
    if ids.size and not (ids.min() >= 1 and ids.max() < 2 ** 31):
        raise ValueError(f"{where}.subsystems are 1-based ids (integers >= 1); got {ids.tolist()}")
    return make_schedule(times, ids)


def _config_from(config: SimConfig, values) -> SimConfig:
    """``config`` with the fields of a scenario file's ``config`` object, each parsed by its type."""
    from quadswitch_jax.sim.validation import CONFIG_TYPES, config_type_error

    if not isinstance(values, dict):
        raise ValueError(f"config must be a JSON object of SimConfig fields; got {describe(values)}")
    bad = set(values) - set(CONFIG_TYPES)
    if bad:
        raise ValueError(f"unknown config field(s) {sorted(bad)}; known: {sorted(CONFIG_TYPES)}")
    changes = {}
    for name, value in values.items():
        if CONFIG_TYPES[name] is int and isinstance(value, float) and value.is_integer():
            value = int(value)
        message = config_type_error(name, value)
        if message:
            raise ValueError(f"config.{name}: {message}")
        changes[name] = value
    return dataclasses.replace(config, **changes)


def apply_overrides(scenario: Scenario, config: SimConfig, overrides: dict) -> tuple[Scenario, SimConfig]:
    """Apply a (possibly partial) JSON-style dict to a scenario and config; unknown names and values of
    the wrong type raise ``ValueError`` naming the parameter."""
    groups = PARAMETER_GROUPS + tuple(custom_groups())  # the built-in groups and registered controllers' own
    overrides = outdir.from_json(overrides)  # e.g. a manifest's config with divergence_bound "inf"
    if not isinstance(overrides, dict):
        raise ValueError(f"a scenario must be a JSON object of sections ({', '.join(groups + SCHEDULES)}, config); "
                         f"got {describe(overrides)}")
    unknown = set(overrides) - set(groups) - set(SCHEDULES) - {"config"}
    if unknown:
        raise ValueError(f"unknown scenario section(s) {sorted(unknown)}; known: {list(groups + SCHEDULES) + ['config']}")
    for g in groups:
        if g in overrides:
            scenario = with_parameter_group(scenario, g, _override_group(parameter_group(scenario, g), overrides[g], g))
    changes = {}
    if "plant_schedule" in overrides:
        changes["plant_schedule"] = _schedule_from(overrides["plant_schedule"], "plant_schedule")
        changes["controller_schedule"] = changes["plant_schedule"]
    if "controller_schedule" in overrides:
        changes["controller_schedule"] = _schedule_from(overrides["controller_schedule"], "controller_schedule")
    scenario = dataclasses.replace(scenario, **changes)
    if "config" in overrides:
        config = _config_from(config, overrides["config"])
    return scenario, config


def _tolist(x):
    return np.asarray(jax.device_get(x)).tolist()


def schedule_to_dict(schedule: Schedule) -> dict:
    times = finite_switch_times(schedule)
    modes = np.asarray(jax.device_get(schedule.modes)).reshape(-1)[: times.size + 1]
    return {"switch_times": times.tolist(), "subsystems": (modes + 1).tolist()}


def scenario_to_dict(scenario: Scenario, config: SimConfig | None = None) -> dict:
    """The fully resolved scenario (and config) as JSON-ready data, ids 1-based."""
    out = {g: {f.name: _tolist(getattr(getattr(scenario, g), f.name)) for f in dataclasses.fields(getattr(scenario, g))
               if not (f.metadata.get("table") and np.size(getattr(getattr(scenario, g), f.name)) == 0)}
           for g in PARAMETER_GROUPS}  # empty profile tables are left out (files without them unchanged)
    for g, group in scenario.custom.items():  # a registered controller's own group, where the scenario holds it
        out[g] = {f.name: _tolist(getattr(group, f.name)) for f in dataclasses.fields(group)}
    for name in SCHEDULES:
        out[name] = schedule_to_dict(getattr(scenario, name))
    if config is not None:
        out["config"] = dataclasses.asdict(config)
    return out


def load_json(path, what: str = "JSON file"):
    """The JSON value of the file at ``path``; a missing, unreadable, binary, malformed or too deeply
    nested file raises ``ValueError`` naming ``what`` (e.g. ``"scenario file"``) and the path."""
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise ValueError(f"{what} {path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{what} {path} is a directory, not a JSON file") from None
    except PermissionError:
        raise ValueError(f"{what} {path}: permission denied (cannot read it)") from None
    except OSError as err:
        raise ValueError(f"{what} {path}: cannot read it ({err.strerror or err})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ValueError(f"{what} {path} is not a UTF-8 text file (binary data?); it must hold JSON") from None
    try:
        return outdir.from_json(json.loads(text))  # "inf" as the package writes it (outdir.jsonable) is a number
    except json.JSONDecodeError as err:
        raise ValueError(f"{what} {path} is not valid JSON: {err}") from None
    except RecursionError:
        raise ValueError(f"{what} {path}: its JSON is nested too deeply to read") from None
    except ValueError as err:  # e.g. an integer literal beyond Python's digit limit
        raise ValueError(f"{what} {path} is not valid JSON: {err}") from None


GAINS_GROUPS = ("gains", "baseline")
"""The built-in groups a gains file may hold: the adaptive law's ``gains``, the baselines' ``baseline`` (and
any registered controller's own group: :func:`gains_groups`)."""


def gains_groups() -> tuple[str, ...]:
    """The groups a gains file may hold: :data:`GAINS_GROUPS` and every registered controller's own group."""
    return GAINS_GROUPS + tuple(custom_groups())


def load_gains(path, base: GainParams) -> GainParams:
    """Read the adaptive law's gains (the tuner's ``tuned_gains.json``: ``{"gains": {...}}`` or the bare fields)."""
    data = load_json(path, "gains file")
    data = data.get("gains", data) if isinstance(data, dict) else data
    return _override_group(base, data, "gains")


def gains_file_groups(path) -> tuple[str, ...]:
    """The groups of :func:`gains_groups` a gains file holds (a file of bare fields holds ``gains``)."""
    data = load_json(path, "gains file")
    if not isinstance(data, dict):
        raise ValueError(f"gains file {path} must hold a JSON object; got {describe(data)}")
    groups = tuple(g for g in gains_groups() if g in data)
    return groups or ("gains",)


def apply_gains_file(scenario: Scenario, path) -> Scenario:
    """``scenario`` with every group a gains file holds (``gains``, ``baseline``, a controller's own) overridden."""
    data = load_json(path, "gains file")
    groups = gains_file_groups(path)
    for g in groups:
        values = data.get(g, data) if g == "gains" else data[g]
        scenario = with_parameter_group(scenario, g, _override_group(parameter_group(scenario, g), values, g))
    return scenario


def check_gains_file_controller(path, controller: str) -> None:
    """Refuse a gains file whose groups the controller does not read (they would be silently ignored)."""
    from quadswitch_jax.controllers import CONTROLLERS

    need = CONTROLLERS[controller].gains_group
    groups = gains_file_groups(path)
    if need not in groups:
        raise ValueError(f"--gains {path} holds {', '.join(groups)} gains, which the {controller} controller does not read "
                         f"(it reads '{need}'); pass the matching --controller or another gains file")


def load_scenario(scenario_file=None, gains_file=None, preset: str | None = None) -> tuple[Scenario, SimConfig]:
    """The scenario and config of ``preset`` (a name of :data:`quadswitch_jax.sim.scenarios.PRESETS`; default
    the paper's), overridden by a ``--scenario`` JSON file and then a ``--gains`` file."""
    from quadswitch_jax.sim.scenarios import PRESETS  # scenarios imports params only

    name = "paper" if preset is None else preset
    if name not in PRESETS:
        raise ValueError(f"--scenario-preset must be one of {sorted(PRESETS)}; got {preset!r}")
    scenario, config = PRESETS[name]()
    if scenario_file is not None:
        scenario, config = apply_overrides(scenario, config, load_json(scenario_file, "scenario file"))
    if gains_file is not None:
        scenario = apply_gains_file(scenario, gains_file)
    return scenario, config


def save_gains(path, gains, group: str = "gains", **extra) -> None:
    """Write a gains file: ``{group: {field: value}}`` (``group`` of :func:`gains_groups`) and ``extra`` keys."""
    if group not in gains_groups():
        raise ValueError(f"save_gains: group must be one of {gains_groups()}; got {group!r}")
    payload = {group: {f.name: _tolist(getattr(gains, f.name)) for f in dataclasses.fields(gains)}, **extra}
    outdir.write_json(path, payload)


def save_trajectory(path, trajectory) -> None:
    """Write a decimated trajectory (``Record``) as flat ``.npz`` arrays (atomically); modes 1-based."""
    st = trajectory.state
    arrays = dict(
        t=np.asarray(trajectory.t),
        position=np.asarray(st.plant.position),
        euler=np.asarray(st.plant.euler),
        velocity=np.asarray(st.plant.velocity),
        euler_rates=np.asarray(st.plant.euler_rates),
        **({} if st.adaptive is None else dict(theta_hat=np.asarray(st.adaptive.theta_hat),
                                                zeta=np.asarray(st.adaptive.zeta), gamma=np.asarray(st.adaptive.gamma))),
        rotor_thrust=np.asarray(st.rotor_thrust),
        accel_meas=np.asarray(st.accel_meas),
        control=np.asarray(st.control),
        error=np.asarray(trajectory.error),
        plant_subsystem=np.asarray(trajectory.plant_mode) + 1,
        controller_subsystem=np.asarray(trajectory.controller_mode) + 1,
    )
    with outdir.atomic_path(path) as tmp:
        np.savez_compressed(tmp, **arrays)
