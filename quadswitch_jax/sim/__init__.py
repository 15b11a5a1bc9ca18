"""The closed loop assembled from the layers below it: the parameter pytrees (:mod:`.params`: Scenario,
SimConfig), their validation (:mod:`.validation`), the step and its ``lax.scan`` rollout
(:mod:`.rollout`), the scenario presets (:mod:`.scenarios`) and the scenario and gains files
(:mod:`.scenario_files`).

Layers (each imports only those before it): ``core`` (primitives) <- ``controllers``, ``plants``,
``realism`` <- ``sim`` <- ``sweep``, ``tune``, ``analysis`` <- ``cli``; ``batch_last`` (the batched
evaluator) imports only JAX. docs/architecture.md draws it.
"""
