"""A toy plant, added the way docs/architecture.md says a new one is: this one module plus one registry line
(``PLANTS.register("toy_drag", PLANT)``, in tests/test_extension.py): the paper's (A1) with a linear
translational drag, m x'' gains -c x' (c = ``DRAG`` N s/m), so z'' = (A1a) - c z' / m."""

from __future__ import annotations

import dataclasses

from quadswitch_jax.plants import Plant
from quadswitch_jax.plants.paper import actuated_acceleration, plant_rhs

DRAG = 0.5
"""c in N s/m."""


def _rhs(state, tau, body, d):
    dot = plant_rhs(state, tau, body, d)
    return dataclasses.replace(dot, velocity=dot.velocity - DRAG / body.mass * state.velocity)


def _accel(state, tau, body, d):
    return actuated_acceleration(state, tau, body, d).at[0].add(-DRAG / body.mass * state.velocity[2])


PLANT = Plant(_rhs, _accel)
