"""The simulation core: parameter and state pytrees, the static config, validation, the closed-loop
step and its ``lax.scan`` rollout, switching signals and the ADT, integrators, streaming metrics.

Data flow: ``params`` (Scenario, SimConfig) -> ``validation`` -> ``rollout.step`` (sensors ->
controller -> actuators -> plant integrator -> observer) -> ``rollout.rollout`` (``lax.scan``) ->
``rollout.rollout_batch`` (``vmap``) -> sweeps, tuning, CLI.
"""
