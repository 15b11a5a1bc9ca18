"""Command-line options shared by ``simulate``, ``sweep`` and ``tune``: controller, plant, sensors,
actuation, outer loop, integrator and controller rate (:class:`~quadswitch_jax.sim.params.SimConfig` fields)."""

from __future__ import annotations

import argparse
import dataclasses

from quadswitch_jax.registry import ACTUATIONS, CONTROLLERS, INTEGRATORS, PLANTS, PRESETS, SENSORS


def add_model_arguments(ap: argparse.ArgumentParser, *, several_controllers: bool = False) -> argparse.ArgumentParser:
    g = ap.add_argument_group("model options (default: the paper's setting)")
    g.add_argument("--scenario-preset", default=None, choices=tuple(PRESETS),
                   help="the base scenario and config: " + "; ".join(f"{k}: {PRESETS.describe(k)}" for k in PRESETS)
                        + " (default paper; --scenario overrides on top of it)")
    if several_controllers:
        g.add_argument("--controller", default=None,
                       help=f"controller, or a comma-separated list run one after another and compared: {', '.join(CONTROLLERS)}"
                            " (default switched_adaptive)")
    else:
        g.add_argument("--controller", default=None, choices=tuple(CONTROLLERS), help="controller (default switched_adaptive)")
    g.add_argument("--plant", default=None, choices=tuple(PLANTS),
                   help="plant model: " + "; ".join(f"{k}: {PLANTS.describe(k)}" for k in PLANTS))
    g.add_argument("--actuation", default=None, choices=tuple(ACTUATIONS),
                   help="; ".join(f"{k}: {v}" for k, v in ACTUATIONS.items()))
    g.add_argument("--sensors", default=None, choices=(*SENSORS, "realistic"),
                   help="; ".join(f"{k}: {v}" for k, v in SENSORS.items())
                        + "; realistic: noisy with the preset of scenarios.realistic_sensors")
    g.add_argument("--accel-delay", type=int, default=None, help="extra delay of the measured q'' in control steps")
    g.add_argument("--lateral", action=argparse.BooleanOptionalAction, default=None,
                   help="close (--lateral) or open (--no-lateral) the outer x, y station-keeping loop")
    g.add_argument("--integrator", default=None, choices=tuple(INTEGRATORS),
                   help="plant integrator: " + "; ".join(f"{k}: {INTEGRATORS.describe(k)}" for k in INTEGRATORS))
    g.add_argument("--control-rate", type=float, default=None,
                   help="controller rate in Hz (zero-order hold); the plant is integrated at --dt (or the default step)")
    return ap


def controller_names(value) -> list[str]:
    """The controller names of a ``--controller`` value (comma-separated); unknown names raise."""
    if value is None:
        return [None]
    names = [v.strip() for v in str(value).split(",") if v.strip()]
    bad = [n for n in names if n not in CONTROLLERS]
    if bad or not names:
        raise ValueError(f"--controller: unknown controller(s) {bad or [value]}; known: {list(CONTROLLERS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"--controller lists a controller twice: {names}")
    return names


def apply_model_arguments(args, scenario, config, controller: str | None = None):
    """(scenario, config) with the model options of ``args`` applied; ``controller`` overrides ``args.controller``."""
    from quadswitch_jax.core.checks import differs_from_default
    from quadswitch_jax.sim.scenarios import realistic_sensors

    over = {}
    name = controller if controller is not None else (None if getattr(args, "controller", None) is None
                                                      else controller_names(args.controller)[0])
    if name is not None:
        over["controller"] = name
    for field in ("plant", "actuation", "accel_delay", "integrator"):
        value = getattr(args, field, None)
        if value is not None:
            over[field] = value
    if getattr(args, "lateral", None) is not None:
        over["lateral"] = bool(args.lateral)
    sensors = getattr(args, "sensors", None)
    if sensors == "realistic":
        changed = differs_from_default(scenario.sensor, skip=("seed",))
        if changed:
            raise ValueError(f"--sensors realistic replaces the sensor parameters, but the scenario sets sensor {changed}; "
                             "use --sensors noisy to keep them")
        seed = int(scenario.sensor.seed) if scenario.sensor.seed.ndim == 0 else 0
        scenario = dataclasses.replace(scenario, sensor=realistic_sensors(seed))
        over["sensors"] = "noisy"
    elif sensors is not None:
        over["sensors"] = sensors
        if sensors == "noisy" and not differs_from_default(scenario.sensor, skip=("seed",)):
            import warnings

            warnings.warn("--sensors noisy with zero noise and bias: the run equals ideal sensors; set the sensor "
                          "group in --scenario, or use --sensors realistic", UserWarning, stacklevel=2)
    rate = getattr(args, "control_rate", None)
    if rate is not None:
        if not (rate > 0 and rate != float("inf")):
            raise ValueError(f"--control-rate must be a finite number > 0 (Hz); got {rate}")
        from quadswitch_jax.sim.validation import validate_config

        validate_config(config)  # dt and substeps are read below
        step = config.dt / config.substeps  # the integration step (already set from --dt)
        period = 1.0 / rate
        substeps = round(period / step)
        if substeps < 1 or abs(substeps * step - period) > 1e-9 * period:
            raise ValueError(f"--control-rate {rate:g} Hz: the control period {period:g} s must be a whole number "
                             f"of integration steps dt = {step:g} s")
        over.update(dt=period, substeps=substeps)
    return scenario, dataclasses.replace(config, **over)
