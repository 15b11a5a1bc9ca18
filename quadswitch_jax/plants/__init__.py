"""Plants: the simulated truth, each a :class:`~quadswitch_jax.plants.base.Plant` ``(rhs,
actuated_acceleration)`` over the same :class:`~quadswitch_jax.core.state.PlantState` (the interface:
:mod:`quadswitch_jax.plants.base`).

``rhs(state, tau, body, d) -> state_dot`` is the state derivative; ``actuated_acceleration``
gives q'' = (z'', phi'', theta'', psi''), what the controller measures (Remark 4).

``paper``
    (A1) as printed (:mod:`quadswitch_jax.plants.paper`).
``rigid_body``
    Newton-Euler with body rates and ZYX Euler-rate kinematics (:mod:`quadswitch_jax.plants.rigid_body`).
"""

from quadswitch_jax.plants.base import Plant, RigidBody, phase_body
from quadswitch_jax.plants.paper import actuated_acceleration, plant_rhs
from quadswitch_jax.plants.rigid_body import rigid_body_acceleration, rigid_body_rhs
from quadswitch_jax.registry import PLANTS

__all__ = ["PLANTS", "Plant", "RigidBody", "actuated_acceleration", "phase_body", "plant_rhs", "rigid_body_acceleration", "rigid_body_rhs"]
