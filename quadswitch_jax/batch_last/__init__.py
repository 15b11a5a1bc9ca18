"""The batch-last evaluator (:mod:`.evaluator`): a single-variant function run over a batch with each
element of a small value its own ``(B,)`` array, equal to ``jax.vmap``'s result, and its model of XLA
CPU's fusion (:mod:`.fusion`). Imports only JAX and NumPy."""
