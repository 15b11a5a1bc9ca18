"""The named choices of a closed loop, in one place and without importing JAX: controllers, plants,
integrators, scenario presets (``SimConfig.controller``, ``.plant``, ``.integrator``, the CLI's
``--scenario-preset``), and the fixed option values of actuation and sensing.

Each registry maps a name to its object. A built-in entry is written ``"module:attribute"`` and imported
on first access, so that the CLI lists the names, checks an option and prints ``--help`` before JAX
starts. Adding a controller, plant, integrator or preset: its own module, plus one line here (or, from
user code, ``CONTROLLERS.register("name", obj)``); validation, the CLI's choices and the docs' lists
read the registry. The first entry of each is the default.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping


class Registry(Mapping):
    """name -> object; a ``"module:attribute"`` entry is imported when first read. ``describe(name)``
    gives a one-line description (the entry's own, or the first line of the object's docstring)."""

    def __init__(self, kind: str, entries: dict, descriptions: dict | None = None):
        self.kind = kind
        self._entries = dict(entries)
        self._descriptions = dict(descriptions or {})

    def __getitem__(self, name: str):
        entry = self._entries[name]
        if isinstance(entry, str):
            module, _, attribute = entry.partition(":")
            entry = self._entries[name] = getattr(importlib.import_module(module), attribute)
        return entry

    def __contains__(self, name) -> bool:  # without importing the entry (Mapping's default reads it)
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}, {list(self._entries)})"

    def register(self, name: str, entry, description: str | None = None, *, replace: bool = False) -> None:
        """Add ``entry`` under ``name`` (a ``ValueError`` if the name is taken, unless ``replace``)."""
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"{self.kind} name must be an identifier; got {name!r}")
        if name in self._entries and not replace:
            raise ValueError(f"{self.kind} {name!r} is already registered (pass replace=True to replace it)")
        self._entries[name] = entry
        if description is not None:
            self._descriptions[name] = description

    def unregister(self, name: str) -> None:
        """Remove ``name`` (``KeyError`` if absent): the inverse of :meth:`register`, e.g. for a test's cleanup."""
        del self._entries[name]
        self._descriptions.pop(name, None)

    def describe(self, name: str) -> str:
        if name in self._descriptions:
            return self._descriptions[name]
        return ((getattr(self[name], "__doc__", None) or "").strip().splitlines() or [""])[0]


CONTROLLERS = Registry("controller", {
    "switched_adaptive": "quadswitch_jax.controllers.switched:SWITCHED_ADAPTIVE",
    "single_mode_adaptive": "quadswitch_jax.controllers.switched:SINGLE_MODE_ADAPTIVE",
    "pd": "quadswitch_jax.controllers.baselines:PD",
    "pid": "quadswitch_jax.controllers.baselines:PID",
})
"""``SimConfig.controller`` name -> :class:`~quadswitch_jax.controllers.base.Controller`; the paper's first."""

PLANTS = Registry("plant", {
    "paper": "quadswitch_jax.plants.paper:PLANT",
    "rigid_body": "quadswitch_jax.plants.rigid_body:PLANT",
}, {"paper": "(A1) as printed", "rigid_body": "Newton-Euler with body rates"})
"""``SimConfig.plant`` name -> :class:`~quadswitch_jax.plants.base.Plant` (:mod:`quadswitch_jax.plants`); the paper's first."""

INTEGRATORS = Registry("integrator", {
    "rk2": "quadswitch_jax.core.integrators:rk2",
    "rk4": "quadswitch_jax.core.integrators:rk4",
    "euler": "quadswitch_jax.core.integrators:euler",
}, {"rk2": "Heun, the default", "rk4": "classical Runge-Kutta", "euler": "explicit Euler"})
"""``SimConfig.integrator`` name -> integrator ``(deriv, y, dt) -> y_next``; the default first."""

PRESETS = Registry("scenario preset", {
    "paper": "quadswitch_jax.sim.scenarios:paper_preset",
    "vertical_operation": "quadswitch_jax.sim.scenarios:vertical_operation_preset",
}, {"paper": "The paper's Section 5 scenario (60 s, ideal actuation).",
    "vertical_operation": "Pick and place with two payloads, rotors, a vertical gust (60 s; docs/missions.md)."})
"""Scenario preset name -> a callable returning (Scenario, SimConfig); the paper's first (each description is the
first line of its callable's docstring: ``tests/test_cli_io.py`` checks they agree)."""

ACTUATIONS = {"ideal": "tau applied as commanded", "limits": "T and the torques clipped to the actuator limits",
              "rotors": "mixer to four rotor thrusts, per-rotor saturation, first-order motor lag"}
"""``SimConfig.actuation`` values -> their one-line description (:mod:`quadswitch_jax.realism.actuation`, which
branches on them: a closed set, not an extension point); the default first."""

SENSORS = {"ideal": "the controller sees the true state and q''",
           "noisy": "the scenario's sensor bias and seeded noise (SensorParams)"}
"""``SimConfig.sensors`` values -> their one-line description (:mod:`quadswitch_jax.realism.sensing`); the default first."""
