"""A sweep's block: what one compiled call computes for a block of variants on each device, and how it is
compiled and fed (docs/sweeps.md, "Scale" and "Determinism").

A block draws its variants with ``jax.vmap`` of the sampler, then evaluates the closed loop either
batch-last (:func:`~quadswitch_jax.batch_last.evaluator.vmap_batch_last` over only the scenario leaves that
vary; the CPU default) or with ``jax.vmap``, and its columns with ``jax.vmap`` of ``finalize``. One
executable serves all of a process's devices: a ``shard_map`` of the one-device block (:func:`executable`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.sim.params import Scenario, SimConfig
from quadswitch_jax.sim.rollout import rollout
from quadswitch_jax.sweep.metrics import finalize, make_observer
from quadswitch_jax.sweep.sampling import join_spec, sample_variant, split_spec
from quadswitch_jax.sweep.spec import SweepSpec

EXECUTABLES: dict = {}  # compiled block executables, by spec skeleton, config, layout, block width, base signature, devices


def _variant_outputs(spec, config, base, key, index):
    """One variant's rows (the vmapped block's body)."""
    scn = sample_variant(spec, base, key, index)
    res = rollout(scn, config, make_observer(spec.settle_band))
    return finalize(res.metrics, scn, config, spec)


def varying_leaves(skeleton: SweepSpec, numbers, base: Scenario) -> list[bool]:
    """Which leaves of a sampled variant depend on its index (the rest are the same in every variant):
    read from ``sample_variant``'s jaxpr for the spec ``join_spec(skeleton, numbers)``, nothing computed."""
    from quadswitch_jax.batch_last.evaluator import batched_flags

    closed = jax.make_jaxpr(lambda b, k, i, x: jax.tree.leaves(sample_variant(join_spec(skeleton, x), b, k, i)))(
        base, jax.random.key(0), jnp.int32(0), numbers)
    n_in = len(jax.tree.leaves(base)) + 1
    return batched_flags(closed.jaxpr, [False] * n_in + [True] + [False] * len(jax.tree.leaves(numbers)))


def block_batch_last(skeleton, config, base, key, numbers, indices):
    """One block, batch-last: the variants drawn by ``jax.vmap`` (its gathers and scatters stay there), the
    closed loop evaluated with the variants on the minor axis over only the leaves that vary
    (:func:`~quadswitch_jax.batch_last.evaluator.vmap_batch_last`), the columns by ``jax.vmap``."""
    from quadswitch_jax.batch_last.evaluator import vmap_batch_last

    spec = join_spec(skeleton, numbers)
    drawn = jax.vmap(lambda i: sample_variant(spec, base, key, i))(indices)
    flags = varying_leaves(skeleton, numbers, base)
    treedef = jax.tree.structure(base)
    scenarios = jax.tree.unflatten(treedef, [x if f else x[0] for x, f in zip(jax.tree.leaves(drawn), flags)])
    axes = jax.tree.unflatten(treedef, [0 if f else None for f in flags])
    observer = make_observer(spec.settle_band)
    metrics = vmap_batch_last(lambda s: rollout(s, config, observer).metrics, axes, indices.shape[0])(scenarios)
    return jax.vmap(lambda m, s: finalize(m, s, config, spec), in_axes=(0, axes))(metrics, scenarios)


BLOCK_LAYOUTS = ("batch_last", "vmap")
BLOCK_LAYOUT = {"cpu": "batch_last"}
"""How a block is evaluated, by platform (others ``"vmap"``): ``"batch_last"`` (the variants on the minor axis;
the faster on CPU, docs/benchmarks.md) or ``"vmap"`` (``jax.vmap``, row-major). The two agree to rounding
(float32: ~1e-6 relative), not bit for bit, so the layout is part of a sweep's identity."""


def default_layout(platform: str) -> str:
    """The block layout of ``platform`` (:data:`BLOCK_LAYOUT`)."""
    return BLOCK_LAYOUT.get(platform, "vmap")


def block_function(skeleton: SweepSpec, config: SimConfig, layout: str = "batch_last"):
    """The block function for (spec skeleton, config, layout): ``(base, key, numbers, indices) -> rows`` on one
    device, ``numbers`` the spec's (:func:`~quadswitch_jax.sweep.sampling.split_spec`)."""
    if layout == "batch_last":
        return lambda base, key, numbers, indices: block_batch_last(skeleton, config, base, key, numbers, indices)
    return lambda base, key, numbers, indices: jax.vmap(
        lambda i: _variant_outputs(join_spec(skeleton, numbers), config, base, key, i))(indices)


def device_tuple(devices=None) -> tuple:
    """``devices`` (a device, a list or tuple of them, or None: ``jax.local_devices()``, this process's) as a tuple."""
    if devices is None:
        return tuple(jax.local_devices())
    return tuple(devices) if isinstance(devices, (tuple, list)) else (devices,)


def _mesh(devices: tuple):
    from jax.sharding import Mesh

    return Mesh(np.array(devices, dtype=object), ("variants",))


def place(devices: tuple, x, split: bool = False):
    """``x`` placed for a block executable on ``devices``: whole on each device, or (``split``, the indices)
    one block per device."""
    from jax.sharding import NamedSharding, PartitionSpec

    return jax.device_put(x, NamedSharding(_mesh(devices), PartitionSpec("variants") if split else PartitionSpec()))


def executable(spec, config, base, width: int, devices, layout: str = "batch_last"):
    """The executable of one block of ``width`` variants on each of ``devices`` (a device or a tuple of them):
    ``(base, key, indices)`` with ``len(devices) x width`` indices, block j on device j. One compile for all the
    devices: a ``shard_map`` of the one-device block, whose body is that block's program on every device (no
    SPMD partitioning of the loop), so a row does not depend on the device count (tested). The program is the
    spec's skeleton's (:func:`~quadswitch_jax.sweep.sampling.split_spec`): its distribution parameters are an
    argument, bound here, so specs that differ only in them share it (and its compiled form)."""
    from jax.sharding import PartitionSpec

    devices = device_tuple(devices)
    skeleton, numbers = split_spec(spec)
    numbers = place(devices, tuple(np.asarray(x, jnp.asarray(base.vehicle.mass).dtype) for x in numbers))
    sig = (skeleton, config, layout, width, jax.tree.structure(base),
           tuple((np.shape(x), str(jnp.asarray(x).dtype)) for x in jax.tree.leaves(base)), devices)
    if sig not in EXECUTABLES:
        shared, split = PartitionSpec(), PartitionSpec("variants")
        block = jax.shard_map(block_function(skeleton, config, layout), mesh=_mesh(devices),
                              in_specs=(shared, shared, shared, split), out_specs=split, check_vma=False)
        args = (place(devices, base), place(devices, jax.random.key(0)), numbers,
                place(devices, np.zeros(width * len(devices), np.int32), split=True))
        EXECUTABLES[sig] = jax.jit(block).lower(*args).compile()
    compiled = EXECUTABLES[sig]
    return lambda base, key, indices: compiled(base, key, numbers, indices)
