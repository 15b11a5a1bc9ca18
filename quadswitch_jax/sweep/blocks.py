"""A sweep's block: what one compiled call computes for a block of variants on each device, and how it is
compiled and fed (docs/sweeps.md, "Scale" and "Determinism").

A block's variants are drawn by the sampler's own program (the one that checks them); a compiled block then
evaluates the closed loop either batch-last (:func:`~quadswitch_jax.batch_last.evaluator.vmap_batch_last` over
only the scenario leaves that vary; the CPU default) or with ``jax.vmap``, and its columns with ``jax.vmap`` of
``finalize``. One executable serves all of a process's devices: a ``shard_map`` of the one-device block (:func:`executable`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.sim.params import Scenario, SimConfig
from quadswitch_jax.sim.rollout import rollout
from quadswitch_jax.sweep.metrics import finalize, make_observer
from quadswitch_jax.sweep.sampling import draw_leaves, drawn_avals, drawn_leaves, split_spec, varying_leaves
from quadswitch_jax.sweep.spec import SweepSpec

EXECUTABLES: dict = {}  # compiled block executables, by spec skeleton, config, layout, block width, base signature, devices


def block_scenarios(base: Scenario, drawn, flags):
    """A block's variants from its drawn leaves: ``(scenarios, in_axes)``, the leaves that vary batched (axis 0),
    those the spec fixes (the same in every variant) and the base's own unbatched. ``flags``: (varying, drawn) per
    leaf (:func:`~quadswitch_jax.sweep.sampling.varying_leaves`, :func:`~quadswitch_jax.sweep.sampling.drawn_leaves`)."""
    varying, drawn_flags = flags
    it = iter(drawn)
    leaves, axes = [], []
    for leaf, v, d in zip(jax.tree.leaves(base), varying, drawn_flags):
        x = next(it) if d else leaf
        leaves.append(x if v else (x[0] if d else x))
        axes.append(0 if v else None)
    treedef = jax.tree.structure(base)
    return jax.tree.unflatten(treedef, leaves), jax.tree.unflatten(treedef, axes)


def block_batch_last(skeleton, config, flags, base, drawn):
    """One block, batch-last: the closed loop evaluated with the variants on the minor axis over only the leaves
    that vary (:func:`~quadswitch_jax.batch_last.evaluator.vmap_batch_last`), the columns by ``jax.vmap``."""
    from quadswitch_jax.batch_last.evaluator import vmap_batch_last

    scenarios, axes = block_scenarios(base, drawn, flags)
    observer = make_observer(skeleton.settle_band)
    metrics = vmap_batch_last(lambda s: rollout(s, config, observer).metrics, axes, drawn[0].shape[0])(scenarios)
    return jax.vmap(lambda m, s: finalize(m, s, config, skeleton), in_axes=(0, axes))(metrics, scenarios)


def block_vmap(skeleton, config, flags, base, drawn):
    """One block with ``jax.vmap`` of a variant's rollout and columns."""
    scenarios, axes = block_scenarios(base, drawn, flags)
    observer = make_observer(skeleton.settle_band)
    return jax.vmap(lambda s: finalize(rollout(s, config, observer).metrics, s, config, skeleton), in_axes=(axes,))(scenarios)


BLOCK_LAYOUTS = ("batch_last", "vmap")
BLOCK_LAYOUT = {"cpu": "batch_last"}
"""How a block is evaluated, by platform (others ``"vmap"``): ``"batch_last"`` (the variants on the minor axis;
the faster on CPU, docs/benchmarks.md) or ``"vmap"`` (``jax.vmap``, row-major). The two agree to rounding
(float32: ~1e-6 relative), not bit for bit, so the layout is part of a sweep's identity."""


def default_layout(platform: str) -> str:
    """The block layout of ``platform`` (:data:`BLOCK_LAYOUT`)."""
    return BLOCK_LAYOUT.get(platform, "vmap")


def block_function(skeleton: SweepSpec, config: SimConfig, flags, layout: str = "batch_last"):
    """The block function for (spec skeleton, config, leaf flags, layout): ``(base, drawn) -> rows`` on one device,
    ``drawn`` the block's drawn leaves (:func:`~quadswitch_jax.sweep.sampling.draw_leaves`)."""
    fn = block_batch_last if layout == "batch_last" else block_vmap
    return lambda base, drawn: fn(skeleton, config, flags, base, drawn)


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
    ``(base, key, indices)`` with ``len(devices) x width`` indices, block j on device j. The variants are drawn
    first, by the sampler's own program (:func:`~quadswitch_jax.sweep.sampling.draw_leaves`: the one that checks
    them, fills a tuner's pools and re-simulates a variant, so each variant is the same numbers everywhere); the
    compiled block evaluates their closed loops and columns. One compile for all the devices: a ``shard_map`` of
    the one-device block, whose body is that block's program on every device (no SPMD partitioning of the loop),
    so a row does not depend on the device count (tested). The program is the spec's skeleton's
    (:func:`~quadswitch_jax.sweep.sampling.split_spec`): specs that differ only in their distributions' numbers
    share it (and its compiled form)."""
    from jax.sharding import PartitionSpec

    devices = device_tuple(devices)
    skeleton, numbers = split_spec(spec)
    flags = (varying_leaves(skeleton, numbers, base), drawn_leaves(skeleton, numbers, base))
    sig = (skeleton, config, layout, width, jax.tree.structure(base),
           tuple((np.shape(x), str(jnp.asarray(x).dtype)) for x in jax.tree.leaves(base)), devices)
    if sig not in EXECUTABLES:
        shared, split = PartitionSpec(), PartitionSpec("variants")
        block = jax.shard_map(block_function(skeleton, config, flags, layout), mesh=_mesh(devices),
                              in_specs=(shared, split), out_specs=split, check_vma=False)
        drawn = [np.zeros((width * len(devices),) + shape, dtype) for shape, dtype in drawn_avals(skeleton, numbers, base)]
        EXECUTABLES[sig] = jax.jit(block).lower(place(devices, base), place(devices, drawn, split=True)).compile()
    compiled = EXECUTABLES[sig]

    def run(base, key, indices):
        drawn = draw_leaves(spec, base, key, indices)
        return compiled(place(devices, base), place(devices, drawn, split=True))

    return run
