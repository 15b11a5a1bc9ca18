"""Drawing variants: the physical payload model, random schedules, and :func:`sample_variant`, which
draws variant ``i`` of a sweep from ``fold_in(key, i)`` alone.

The physical payload model (:class:`~quadswitch_jax.sweep.spec.PayloadModel`) builds each phase as
the airframe plus the payloads it carries (point masses or solid boxes at an offset from the
airframe's centre of mass); the inertia about the combined centre of mass follows from the
parallel-axis theorem. Products of inertia are dropped (the plant (A1) takes a diagonal inertia);
the diagonal of a sum of physical bodies still satisfies the triangle inequality, so every sampled
phase is a possible rigid body.

Random schedules (:class:`~quadswitch_jax.sweep.spec.ScheduleSpec`) satisfy Definition 1 with ADT
``dwell_time`` and chatter bound N0 by construction (:func:`sample_schedule`); a ``dwell_time``
below vartheta* of (10) gives schedules that violate the switching law (useful to show what the ADT
buys), and ``require_adt`` turns that into an error.
"""

from __future__ import annotations

import dataclasses
import functools
import zlib
import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.sim.params import Scenario, parameter_group, with_parameter_group
from quadswitch_jax.core.switching import Schedule
from quadswitch_jax.sweep.distributions import KINDS, draw_dist
from quadswitch_jax.sweep.parameter_paths import scenario_leaf, parse_path

from quadswitch_jax.sweep.spec import PayloadModel, ScheduleSpec, SweepSpec, map_dists


def _stable_id(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def _box_inertia(mass, size):
    sx, sy, sz = size[0] ** 2, size[1] ** 2, size[2] ** 2
    return mass / 12.0 * jnp.stack([sy + sz, sx + sz, sx + sy])


def _parallel_axis(mass, r):
    """Diagonal of m (|r|^2 I - r r^T)."""
    return mass * (jnp.sum(r * r) - r * r)


def payload_bodies(model: PayloadModel, key, n_subsystems: int, dtype):
    """Masses ``(N,)`` and diagonal inertias ``(N, 3)`` of the phases built from ``model`` (one draw)."""
    k_m, k_i = jax.random.fold_in(key, 1), jax.random.fold_in(key, 2)
    m0 = draw_dist(model.airframe_mass, k_m, (), dtype)
    i0 = draw_dist(model.airframe_inertia, k_i, (3,), dtype)
    loads = []
    for j, p in enumerate(model.payloads):
        kj = jax.random.fold_in(key, 100 + j)
        loads.append((draw_dist(p.mass, jax.random.fold_in(kj, 0), (), dtype), draw_dist(p.offset, jax.random.fold_in(kj, 1), (3,), dtype),
                      draw_dist(p.size, jax.random.fold_in(kj, 2), (3,), dtype), p.phases))
    masses, inertias = [], []
    for phase in range(1, n_subsystems + 1):
        carried = [(m, r, s) for m, r, s, ph in loads if phase in ph]
        total = m0 + sum((m for m, _, _ in carried), jnp.zeros((), dtype))
        com = sum((m * r for m, r, _ in carried), jnp.zeros(3, dtype)) / total
        inertia = i0 + _parallel_axis(m0, -com)
        for m, r, s in carried:
            inertia = inertia + _box_inertia(m, s) + _parallel_axis(m, r - com)
        masses.append(total)
        inertias.append(inertia)
    return jnp.stack(masses), jnp.stack(inertias)


def sample_schedule(spec: ScheduleSpec, key, n_subsystems: int, t_final: float, dtype) -> Schedule:
    """A random schedule satisfying Definition 1 with ADT ``spec.dwell_time`` and N0 (JAX; one draw).

    Switch j is placed at the earliest time Definition 1 allows given the earlier switches,
    max_i (t_i + (j - i + 1 - N0) vartheta), plus an exponential gap; the next subsystem is uniform
    over the others. Switches at or after ``t_final`` become +inf padding.
    """
    vt, n0 = float(spec.dwell_time), float(spec.chatter_bound)
    gap = vt / 2 if spec.mean_extra_gap is None else float(spec.mean_extra_gap)
    k_t, k_m = jax.random.split(key)
    gaps = gap * jax.random.exponential(k_t, (spec.max_switches,), dtype)
    hops = jax.random.randint(k_m, (spec.max_switches,), 1, n_subsystems)
    times = []
    for j in range(spec.max_switches):
        earliest = jnp.zeros((), dtype)
        for i in range(j):
            count = j - i + 1
            if count > n0:
                earliest = jnp.maximum(earliest, times[i] + (count - n0) * vt)
        if j:
            earliest = jnp.maximum(earliest, times[-1])
        times.append(earliest + gaps[j] + 1e-9)
    t = jnp.stack(times)
    t = jnp.where(t < t_final, t, jnp.inf).astype(dtype)
    modes = jnp.mod(spec.first_mode - 1 + jnp.concatenate([jnp.zeros(1, jnp.int32), jnp.cumsum(hops)]), n_subsystems)
    return Schedule(t, modes.astype(jnp.int32))


def sample_variant(spec: SweepSpec, base: Scenario, key, index) -> Scenario:
    """Variant ``index`` of the sweep: its draws use ``fold_in(key, index)`` only (one variant, jittable)."""
    vkey = jax.random.fold_in(key, index)
    scn = base
    for path, d in spec.params:
        group, field, idx = parse_path(path)
        leaf = jnp.asarray(scenario_leaf(scn, group, field))
        target = leaf[idx] if idx is not None else leaf
        value = draw_dist(d, jax.random.fold_in(vkey, _stable_id(path)), target.shape, leaf.dtype, nominal=target)
        new = leaf.at[idx].set(value) if idx is not None else value
        scn = with_parameter_group(scn, group, dataclasses.replace(parameter_group(scn, group), **{field: new}))
    if spec.payload is not None:
        dtype = jnp.asarray(base.vehicle.mass).dtype
        mass, inertia = payload_bodies(spec.payload, jax.random.fold_in(vkey, _stable_id("payload")), base.n_subsystems, dtype)
        scn = dataclasses.replace(scn, vehicle=dataclasses.replace(scn.vehicle, mass=mass, inertia=inertia))
    if spec.schedule is not None:
        s = spec.schedule
        dtype = jnp.asarray(base.plant_schedule.switch_times).dtype
        # t_final is not part of the spec: the sampler pads at the schedule's own horizon (1e9 s), the
        # rollout never reaches later switches, and the metrics count only switches before t_final.
        plant = sample_schedule(s, jax.random.fold_in(vkey, _stable_id("schedule")), base.n_subsystems, 1e9, dtype)
        ctrl = plant
        if s.controller_delay is not None:
            delay = draw_dist(s.controller_delay, jax.random.fold_in(vkey, _stable_id("controller_delay")), (), dtype)
            ctrl = Schedule(plant.switch_times + delay, plant.modes)
        scn = dataclasses.replace(scn, plant_schedule=plant, controller_schedule=ctrl)
    # Each variant its own sensor-noise realisation (read only when config.sensors == "noisy"), drawn
    # from the base scenario's sensor.seed and the variant index: another base seed, other noise.
    seed = jax.random.randint(jax.random.fold_in(jax.random.key(base.sensor.seed), index), (), 0, jnp.iinfo(jnp.int32).max)
    scn = dataclasses.replace(scn, sensor=dataclasses.replace(scn.sensor, seed=seed.astype(jnp.int32)))
    return scn


@dataclasses.dataclass(frozen=True)
class Slot:
    """Where a distribution's parameter sits in a spec's numbers (:func:`split_spec`): its index, and its shape,
    which a compiled program depends on (so it is part of the skeleton's identity)."""

    index: int
    shape: tuple


def split_spec(spec: SweepSpec) -> tuple[SweepSpec, tuple]:
    """``(skeleton, numbers)``: the spec with each distribution parameter (low, high, mean, ...) replaced by its
    :class:`Slot`, and those parameters as float64 arrays. The skeleton (which paths, which distributions, the
    schedules' dwell time, the settle band) is what a compiled program depends on; the numbers are its
    arguments, so sweeps that differ only in them (another spread, another nominal range) share one program."""
    numbers: list = []

    def slots(d):
        held = {}
        for name in KINDS.get(d.kind, ()):
            value = np.asarray(getattr(d, name), np.float64)
            held[name] = Slot(len(numbers), value.shape)
            numbers.append(value)
        return dataclasses.replace(d, **held)

    return map_dists(spec, slots), tuple(numbers)


def join_spec(skeleton: SweepSpec, numbers) -> SweepSpec:
    """The spec of :func:`split_spec`'s ``skeleton`` holding ``numbers`` (arrays, traced inside a program)."""
    return map_dists(skeleton, lambda d: dataclasses.replace(
        d, **{name: numbers[getattr(d, name).index] for name in KINDS.get(d.kind, ())}))


SAMPLE_BLOCK = 1024
"""Variants drawn per compiled call of :func:`sample_variants`: every call (a sweep's checks, a tuner's pools, a
re-simulated variant) runs the one program of the spec's skeleton at this shape, its last block padded with
copies of the last index (a variant's draws depend only on its index, so the padding changes none)."""


def varying_leaves(skeleton: SweepSpec, numbers, base: Scenario) -> tuple[bool, ...]:
    """Which leaves of a sampled variant depend on its index (the rest are the same in every variant): read
    from ``sample_variant``'s jaxpr for the spec ``join_spec(skeleton, numbers)``, nothing computed."""
    return _leaf_flags(skeleton, *_signature(base, numbers))[0]


def drawn_leaves(skeleton: SweepSpec, numbers, base: Scenario) -> tuple[bool, ...]:
    """Which leaves of a sampled variant the spec sets (those that vary and those it fixes to another value); the
    others are the base's own, untouched (read from ``sample_variant``'s jaxpr, nothing computed)."""
    return _leaf_flags(skeleton, *_signature(base, numbers))[1]


def drawn_avals(skeleton: SweepSpec, numbers, base: Scenario) -> tuple[tuple[tuple, str], ...]:
    """``(shape, dtype)`` of one variant's value of each leaf :func:`drawn_leaves` names (a random schedule's
    leaves have its own length, not the base's)."""
    return _leaf_flags(skeleton, *_signature(base, numbers))[2]


def _signature(base, numbers):
    avals = tuple((np.shape(x), str(jnp.asarray(x).dtype)) for x in jax.tree.leaves(base))
    return jax.tree.structure(base), avals, tuple(np.shape(x) for x in numbers)


@functools.lru_cache(maxsize=64)
def _leaf_flags(skeleton, treedef, avals, shapes) -> tuple:
    """(varying, set by the spec) per leaf and the drawn leaves' (shape, dtype), kept per skeleton and shapes
    (tracing a sampler costs ~0.1-0.5 s)."""
    from quadswitch_jax.batch_last.evaluator import batched_flags

    base = jax.tree.unflatten(treedef, [jax.ShapeDtypeStruct(s, d) for s, d in avals])
    numbers = tuple(jax.ShapeDtypeStruct(s, jnp.float64 if jax.config.jax_enable_x64 else jnp.float32) for s in shapes)
    closed = jax.make_jaxpr(lambda b, k, i, x: jax.tree.leaves(sample_variant(join_spec(skeleton, x), b, k, i)))(
        base, jax.random.key(0), jnp.int32(0), numbers)
    jaxpr, n_in = closed.jaxpr, len(avals) + 1
    varying = tuple(batched_flags(jaxpr, [False] * n_in + [True] + [False] * len(shapes)))
    untouched = tuple(out is inp for out, inp in zip(jaxpr.outvars, jaxpr.invars[:len(avals)]))
    drawn = tuple(v or not u for v, u in zip(varying, untouched))
    out = tuple((tuple(v.aval.shape), str(v.aval.dtype)) for v, d in zip(jaxpr.outvars, drawn) if d)
    return varying, drawn, out


def draw_leaves(spec: SweepSpec, base: Scenario, key, indices) -> list[np.ndarray]:
    """The leaves the spec sets (:func:`drawn_leaves`) of the variants ``indices``, batched, as host arrays: one
    program per spec skeleton (:func:`split_spec`) at :data:`SAMPLE_BLOCK` variants, the last block padded with
    copies of the last index. ``base`` and ``key`` as made (not placed on a device mesh)."""
    skeleton, numbers = split_spec(spec)
    return _draw(skeleton, numbers, drawn_leaves(skeleton, numbers, base), base, key, indices)


def _draw(skeleton, numbers, flags, base, key, indices) -> list[np.ndarray]:
    indices = np.asarray(indices, np.int32).reshape(-1)
    parts = []
    for lo in range(0, max(indices.size, 1), SAMPLE_BLOCK):
        idx = indices[lo:lo + SAMPLE_BLOCK]
        pad = np.full(SAMPLE_BLOCK, idx[-1] if idx.size else 0, np.int32)
        pad[:idx.size] = idx
        parts.append([np.asarray(x)[:idx.size] for x in _sample_variants(skeleton, flags, base, key, pad, numbers)])
    return [np.concatenate(xs) for xs in zip(*parts)]


def sample_variants(spec: SweepSpec, base: Scenario, key, indices) -> Scenario:
    """Variants ``indices`` as one batched Scenario (every leaf with a leading axis): the leaves the spec sets
    from :func:`draw_leaves`' program, the others the base's, repeated on the host."""
    skeleton, numbers = split_spec(spec)
    flags = drawn_leaves(skeleton, numbers, base)
    n = np.size(indices)
    drawn = iter(_draw(skeleton, numbers, flags, base, key, indices))
    leaves = []
    for leaf, f in zip(jax.tree.leaves(base), flags):
        x = jnp.asarray(leaf)
        leaves.append(jnp.asarray(next(drawn)) if f else jnp.asarray(np.broadcast_to(np.asarray(x), (n,) + x.shape), x.dtype))
    return jax.tree.unflatten(jax.tree.structure(base), leaves)


SAMPLER_COMPILE_OPTIONS = {"xla_backend_optimization_level": 0}
"""XLA options of the sampler program: it runs once per :data:`SAMPLE_BLOCK` variants (milliseconds), so its compile
is its cost, and XLA CPU's backend at level 0 compiles it in about half the time (the default spec: 0.7 against
1.3-1.7 s with a cold cache); it runs 3-5x slower (3.1 against 1.1 ms per call for the default spec, 9.2 against
1.9 ms for a payload model: a million variants' draws take 3-9 s instead of 1-2 s). Its draws differ from level
3's by rounding only (sums and products contracted or not): 3000 variants of four specs compared, at most 2.3e-7
of a leaf's largest value in float32 (13 % of the default spec's masses and inertias by one unit in the last
place) and 2e-14 in float64 (docs/sweeps.md). Every check, block, pool and re-simulation draws through this one
program, so a variant is the same numbers everywhere."""


@functools.partial(jax.jit, static_argnames=("skeleton", "flags"), compiler_options=SAMPLER_COMPILE_OPTIONS)
def _sample_variants(skeleton: SweepSpec, flags: tuple, base: Scenario, key, indices, numbers) -> list:
    """The leaves of the variants ``indices`` that the spec sets (``flags``), batched."""
    spec = join_spec(skeleton, numbers)
    drawn = jax.tree.leaves(jax.vmap(lambda i: sample_variant(spec, base, key, i))(indices))
    return [x for x, f in zip(drawn, flags) if f]
