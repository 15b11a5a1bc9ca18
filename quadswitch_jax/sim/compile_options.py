"""XLA compile options of the programs that evaluate one variant at a time (docs/benchmarks.md, "One-variant
programs on XLA CPU's classic emitters").

XLA CPU generates its fused kernels with MLIR fusion emitters; in jax 0.10 its classic emitters are still there,
behind the debug option ``xla_cpu_use_fusion_emitters``. A program that evaluates one variant (one rollout, the
stability warning's trims and Jacobian) has small scalar kernels: the classic emitters compile it in about half
the time and run it as fast. Batched programs (sweep blocks, the tuner's pools and gradients) keep the fusion
emitters, whose vector code is worth its compile there. JAX takes compile options on a top-level ``jit`` only (a
``jit`` with options nested in another is refused), so the programs that carry them are entry points called on
concrete values (:data:`~quadswitch_jax.sim.rollout.rollout_one`); :data:`~quadswitch_jax.sim.rollout.rollout_jit`
keeps XLA's defaults and nests. Later XLA releases remove the option (an unknown option is an error), so it is set
only for the jax versions it was measured on (:data:`MEASURED_ON`).

Also :func:`compile_ahead`: a program compiled in a thread while the caller works (the tuner's gradient)."""

from __future__ import annotations

import concurrent.futures

import jax

CLASSIC_EMITTERS = {"xla_cpu_use_fusion_emitters": False}
"""XLA CPU's classic (pre-MLIR) fusion emitters. A field of XLA's debug options: ignored by other backends."""

MEASURED_ON = ((0, 10), (0, 11))
"""[first, last) (major, minor) jax versions :data:`ONE_VARIANT_OPTIONS` applies to: the pinned jax 0.10.2 was
measured (constraints.txt); the project's range stops below 0.11 (pyproject.toml), so moving it means re-measuring."""


def one_variant_options(version=None) -> dict:
    """:data:`CLASSIC_EMITTERS` under a jax of :data:`MEASURED_ON` (``version``: a (major, minor, ...) tuple,
    default the installed jax's), else no option (XLA's defaults)."""
    version = tuple(jax.__version_info__ if version is None else version)[:2]
    first, last = MEASURED_ON
    return dict(CLASSIC_EMITTERS) if first <= version < last else {}


ONE_VARIANT_OPTIONS = one_variant_options()
"""The compile options of the project's one-variant programs under the installed jax (``rollout_one``, the
stability warning's trims and Jacobian)."""


def compile_ahead(jitted, *args, **kwargs) -> concurrent.futures.Future:
    """``jitted.lower(*args, **kwargs).compile()`` in a thread, under the caller's float width (``jax_enable_x64``
    is per thread). A later call of ``jitted`` on arguments of the same types finds the program in JAX's caches;
    XLA compiles without the GIL, so on several cores the compile overlaps the caller's work (the tuner's gradient
    beside its pools' reference metrics and first validation: docs/benchmarks.md). The future's ``result()``
    waits for it and raises its error. The thread is not a daemon (XLA is left to finish): an interpreter interrupted
    meanwhile exits once it ends; the CLI's process does not wait (``cli.entry``)."""
    x64 = bool(jax.config.jax_enable_x64)

    def work():
        with jax.enable_x64(x64):
            return jitted.lower(*args, **kwargs).compile()

    pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="quadswitch-compile")
    future = pool.submit(work)
    pool.shutdown(wait=False)
    return future
