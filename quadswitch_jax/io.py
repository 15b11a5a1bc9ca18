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
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.core.params import (
    PARAMETER_GROUPS,
    SCHEDULES,
    GainParams,
    Scenario,
    SimConfig,
    table_fields,
)
from quadswitch_jax.core.switching import Schedule, finite_switch_times, make_schedule


def _override_group(obj, values: dict, where: str):
    if not isinstance(values, dict):
        raise ValueError(f"{where} must be a JSON object of fields; got {type(values).__name__}")
    names = {f.name for f in dataclasses.fields(obj)}
    tables = table_fields(obj)
    changes = {}
    for key, value in values.items():
        if key not in names:
            raise ValueError(f"unknown parameter {where}.{key}; known: {sorted(names)}")
        base = np.asarray(getattr(obj, key))
        new = np.asarray(value, dtype=np.float64)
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
        raise ValueError(f"{where} must be {{'switch_times': [...], 'subsystems': [1-based ids]}}; got {values!r}")
    try:
        return make_schedule(values["switch_times"], values["subsystems"])
    except KeyError as err:
        raise ValueError(f"{where} needs the key {err.args[0]!r}") from None


def apply_overrides(scenario: Scenario, config: SimConfig, overrides: dict) -> tuple[Scenario, SimConfig]:
    """Apply a (possibly partial) JSON-style dict to a scenario and config; unknown names raise."""
    unknown = set(overrides) - set(PARAMETER_GROUPS) - set(SCHEDULES) - {"config"}
    if unknown:
        raise ValueError(f"unknown scenario section(s) {sorted(unknown)}; known: {list(PARAMETER_GROUPS + SCHEDULES) + ['config']}")
    changes = {g: _override_group(getattr(scenario, g), overrides[g], g) for g in PARAMETER_GROUPS if g in overrides}
    if "plant_schedule" in overrides:
        changes["plant_schedule"] = _schedule_from(overrides["plant_schedule"], "plant_schedule")
        changes["controller_schedule"] = changes["plant_schedule"]
    if "controller_schedule" in overrides:
        changes["controller_schedule"] = _schedule_from(overrides["controller_schedule"], "controller_schedule")
    scenario = dataclasses.replace(scenario, **changes)
    if "config" in overrides:
        cfg = overrides["config"]
        names = {f.name for f in dataclasses.fields(SimConfig)}
        bad = set(cfg) - names
        if bad:
            raise ValueError(f"unknown config field(s) {sorted(bad)}; known: {sorted(names)}")
        config = dataclasses.replace(config, **cfg)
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
    for name in SCHEDULES:
        out[name] = schedule_to_dict(getattr(scenario, name))
    if config is not None:
        out["config"] = dataclasses.asdict(config)
    return out


def load_json(path) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not valid JSON: {err}") from None


GAINS_GROUPS = ("gains", "baseline")
"""The Scenario groups a gains file may hold: the adaptive law's ``gains``, the baselines' ``baseline``."""


def load_gains(path, base: GainParams) -> GainParams:
    """Read the adaptive law's gains (the tuner's ``tuned_gains.json``: ``{"gains": {...}}`` or the bare fields)."""
    data = load_json(path)
    data = data.get("gains", data) if isinstance(data, dict) else data
    return _override_group(base, data, "gains")


def gains_file_groups(path) -> tuple[str, ...]:
    """The groups of :data:`GAINS_GROUPS` a gains file holds (a file of bare fields holds ``gains``)."""
    data = load_json(path)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: a gains file must hold a JSON object; got {type(data).__name__}")
    groups = tuple(g for g in GAINS_GROUPS if g in data)
    return groups or ("gains",)


def apply_gains_file(scenario: Scenario, path) -> Scenario:
    """``scenario`` with every group a gains file holds (``gains`` and/or ``baseline``) overridden."""
    data = load_json(path)
    groups = gains_file_groups(path)
    changes = {}
    for g in groups:
        values = data.get(g, data) if g == "gains" else data[g]
        changes[g] = _override_group(getattr(scenario, g), values, g)
    return dataclasses.replace(scenario, **changes)


def check_gains_file_controller(path, controller: str) -> None:
    """Refuse a gains file whose groups the controller does not read (they would be silently ignored)."""
    from quadswitch_jax.controllers import CONTROLLERS

    need = CONTROLLERS[controller].gains_group
    groups = gains_file_groups(path)
    if need not in groups:
        raise ValueError(f"--gains {path} holds {', '.join(groups)} gains, which the {controller} controller does not read "
                         f"(it reads '{need}'); pass the matching --controller or another gains file")


def load_scenario(scenario_file=None, gains_file=None, preset: str | None = None) -> tuple[Scenario, SimConfig]:
    """The scenario and config of ``preset`` (a name of :data:`quadswitch_jax.scenarios.PRESETS`; default
    the paper's), overridden by a ``--scenario`` JSON file and then a ``--gains`` file."""
    from quadswitch_jax.scenarios import PRESETS  # scenarios imports params only

    name = "paper" if preset is None else preset
    if name not in PRESETS:
        raise ValueError(f"--scenario-preset must be one of {sorted(PRESETS)}; got {preset!r}")
    scenario, config = PRESETS[name]()
    if scenario_file is not None:
        scenario, config = apply_overrides(scenario, config, load_json(scenario_file))
    if gains_file is not None:
        scenario = apply_gains_file(scenario, gains_file)
    return scenario, config


def save_gains(path, gains, group: str = "gains", **extra) -> None:
    """Write a gains file: ``{group: {field: value}}`` (``group`` of :data:`GAINS_GROUPS`) and ``extra`` keys."""
    if group not in GAINS_GROUPS:
        raise ValueError(f"save_gains: group must be one of {GAINS_GROUPS}; got {group!r}")
    payload = {group: {f.name: _tolist(getattr(gains, f.name)) for f in dataclasses.fields(gains)}, **extra}
    Path(path).write_text(json.dumps(payload, indent=1))


def save_trajectory(path, trajectory) -> None:
    """Write a decimated trajectory (``Record``) as flat ``.npz`` arrays; modes 1-based."""
    st = trajectory.state
    np.savez_compressed(
        path,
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
