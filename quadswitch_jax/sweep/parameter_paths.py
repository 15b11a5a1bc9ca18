"""Parameter paths of a sweep spec: ``"group.field"`` or ``"group.field[i, j]"`` into a Scenario.

Its own module because the spec (validation), the sampler and the observer's columns all read
paths, and none of them should import another for it.
"""

from __future__ import annotations

import re

from quadswitch_jax.sim.params import Scenario, parameter_group

_PATH = re.compile(r"^([a-z_]+)\.([a-z_0-9]+)(?:\[([0-9:, ]+)\])?$")


def parse_path(path: str):
    m = _PATH.match(path.strip())
    if not m:
        raise ValueError(f"parameter path {path!r} must read 'group.field' or 'group.field[i, j]'")
    group, field, index = m.groups()
    idx = None
    if index is not None:
        parts = [p.strip() for p in index.split(",")]
        idx = tuple(slice(None) if p == ":" else int(p) for p in parts)
    return group, field, idx


def scenario_leaf(scenario: Scenario, group: str, field: str):
    """The leaf ``group.field`` (a Scenario field's group, or a registered controller's own)."""
    return getattr(parameter_group(scenario, group), field)
