"""Running a sweep: blocks, chunks, devices, resume, shards.

Determinism: every variant runs in a block of :func:`block_width_for_budget` variants on one device, the
block's one-device program (:mod:`quadswitch_jax.sweep.blocks`; the last block of a sweep padded with
copies of its last variant), so a variant's row is bit-identical whatever the chunk size, device count or
shard, and for batch-last blocks (the CPU default) whatever the width (docs/sweeps.md#determinism). A chunk
(``chunk_size``, a multiple of block width x devices) is the unit written to ``out/chunks/``: its calls run
one block on each device at once.

Resume: the manifest (spec, seed, n, config, base scenario, dtype, versions, block layout and width, chunk size)
is written once the inputs are validated and the executables compiled; each chunk file carries a
header with the sweep's identity, its variant range and a CRC-32 per column, and a ``resume=True`` run
checks every finished chunk before any work, refusing one that is not this sweep's, is truncated or
fails its checksum. The output directory is locked while a run writes it (:mod:`quadswitch_jax.outdir`).

Shards: ``shard=(i, m)`` runs the i-th of m disjoint contiguous slices of the same seeded variant set
(:func:`shard_range`), recorded as such in the manifest; :mod:`quadswitch_jax.sweep.shards` merges the
shard directories into the outputs of one run, bit-identical (rows do not depend on where a variant ran).
A process only ever runs on its own devices (``jax.local_devices()``): many processes, under
``jax.distributed`` or a scheduler's job array, each run a shard (:func:`~quadswitch_jax.sweep.shards.run_distributed`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax import outdir
from quadswitch_jax.core.checks import SEED_LIMIT
from quadswitch_jax.sim.params import Scenario, SimConfig
from quadswitch_jax.sim.provenance import provenance, versions
from quadswitch_jax.core.switching import adt_threshold_numpy
from quadswitch_jax.progress import Progress
from quadswitch_jax.sweep.chunks import FORMAT_VERSION, chunk_identity, check_resume, read_chunk, write_chunk
from quadswitch_jax.sweep.blocks import BLOCK_LAYOUTS, default_layout, device_tuple, executable
from quadswitch_jax.sweep.spec import SweepSpec
from quadswitch_jax.sweep.spec_checks import check_variants, validate_spec
from quadswitch_jax.sweep.spec_json import spec_to_dict
from quadswitch_jax.sweep.stats import summarize

MANIFEST = "sweep_manifest.json"


def sweep_config(config: SimConfig) -> SimConfig:
    """The config a sweep runs: ``save_every = n_steps`` (a sweep keeps metrics, not trajectories)."""
    return dataclasses.replace(config, save_every=config.n_steps)


BLOCK_WIDTH = {"cpu": 512}
"""Variants per device per compiled call, by platform (others: :data:`ACCELERATOR_BLOCK_WIDTH`), at most:
a sweep of fewer variants runs blocks of ``n`` rounded up to a multiple of :data:`WIDTH_QUANTUM`
(:func:`block_width_for_budget`). On CPU the blocks run batch-last (:data:`BLOCK_LAYOUT`), whose rows are
bit-identical across block widths that are multiples of the quantum (tested); 512 runs 1000 variants as two
blocks on the 2-core CPU's two devices and is within ~10 % of the fastest width per variant (docs/benchmarks.md,
"Sweeps on batch-last blocks")."""
ACCELERATOR_BLOCK_WIDTH = 8192
WIDTH_QUANTUM = 64
"""Block widths are multiples of this (vector lanes x unroll on every CPU we run): no lane is a loop's tail."""

def _floats_in(tree) -> int:
    return sum(int(np.prod(np.shape(x))) for x in jax.tree.leaves(tree))


def bytes_per_variant(base: Scenario, spec: SweepSpec) -> int:
    """Estimated device memory of one variant in flight: scenario, state, metric carry and the step's
    temporaries (x 32, measured on CPU with ``benchmarks/sweep.py``), plus its row of outputs."""
    itemsize = jnp.asarray(base.vehicle.mass).dtype.itemsize
    k = spec.schedule.max_switches if spec.schedule is not None else int(np.shape(base.plant_schedule.switch_times)[-1])
    # counted by hand, kept rather than jax.eval_shape's (smaller) count so that chunk sizes stay as they
    # were; tests/test_sweep.py checks it is not below the real carry of the default config
    carry = 12 + 6 * base.n_subsystems + 8 + 8 * (k + 1) + 17  # 17: the sweep metrics' scalars (max_command_thrust the last)
    return itemsize * (32 * (_floats_in(base) + carry) + 64 + 8 * k)


def available_memory_bytes(device=None) -> int:
    """Free memory to size chunks by: the device's limit for accelerators, MemAvailable on CPU."""
    device = device or jax.devices()[0]
    if device.platform != "cpu":
        try:
            stats = device.memory_stats() or {}
            if "bytes_limit" in stats:
                return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
        except Exception:  # noqa: BLE001 -- backends without memory stats
            pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 4 << 30


def block_width_for_budget(base: Scenario, spec: SweepSpec, n_devices: int, memory_budget: int | None = None,
                           platform: str | None = None, n: int | None = None, layout: str | None = None) -> int:
    """Variants per device per compiled call: the platform's :data:`BLOCK_WIDTH`, halved while ``n_devices``
    blocks in flight exceed the memory budget (bytes over all devices; default half of the free memory) by
    :func:`bytes_per_variant`. Batch-last blocks of a sweep of ``n`` < that width are ``n`` rounded up to a
    multiple of :data:`WIDTH_QUANTUM` (their rows do not depend on the width); vmapped blocks never depend on
    the sweep's size (their rows' last bits do depend on the width)."""
    platform = platform or jax.devices()[0].platform
    layout = layout or default_layout(platform)
    budget = memory_budget if memory_budget is not None else available_memory_bytes() // 2
    width, per = BLOCK_WIDTH.get(platform, ACCELERATOR_BLOCK_WIDTH), bytes_per_variant(base, spec)
    if layout == "batch_last" and n is not None:
        width = min(width, -(-int(n) // WIDTH_QUANTUM) * WIDTH_QUANTUM)
    while width > 1 and width * n_devices * per > budget:
        width //= 2
    return width


def chunk_size_for_budget(base: Scenario, spec: SweepSpec, n_devices: int, memory_budget: int | None = None,
                          platform: str | None = None) -> int:
    """The automatic chunk: one block per device (:func:`block_width_for_budget` x ``n_devices``)."""
    return block_width_for_budget(base, spec, n_devices, memory_budget, platform) * n_devices


def shard_range(n: int, index: int, count: int) -> tuple[int, int]:
    """Variants ``[start, stop)`` of shard ``index`` of ``count`` over ``n`` variants: contiguous, disjoint,
    covering 0..n-1, sizes differing by at most one."""
    return index * n // count, (index + 1) * n // count


def variant_range(n: int, shard) -> tuple[int, int]:
    """The variants ``[start, stop)`` a sweep of ``n`` runs: all, or those of ``shard = (i, m)``."""
    return shard_range(n, *shard) if shard is not None else (0, n)


def check_shard(shard, n: int) -> tuple[int, int] | None:
    if shard is None:
        return None
    ok = (isinstance(shard, (tuple, list)) and len(shard) == 2
          and all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in shard))
    if not ok or not (shard[1] >= 1 and 0 <= shard[0] < shard[1]):
        raise ValueError(f"shard must be (index, count) with integers 0 <= index < count (--shard I/M, I from 0); got {shard!r}")
    if shard[1] > n:
        raise ValueError(f"shard count {shard[1]} exceeds the number of variants n = {n}: some shards would be empty")
    return int(shard[0]), int(shard[1])


def _manifest(spec, seed, n, config, base, chunk_size, block_width, shard=None, invalid="refuse",
              platform_name="cpu", layout="batch_last") -> dict:
    from quadswitch_jax.sim import scenario_files

    shard_info = None
    if shard is not None:
        start, stop = shard_range(n, *shard)
        shard_info = {"index": shard[0], "count": shard[1], "start": start, "stop": stop}
    return {"spec": spec_to_dict(spec), "seed": int(seed), "n_variants": int(n), "config": dataclasses.asdict(config),
            "base_scenario": scenario_files.scenario_to_dict(base), "dtype": str(jnp.asarray(base.vehicle.mass).dtype),
            "versions": {**versions(), "format": FORMAT_VERSION}, "device_platform": platform_name, "chunk_size": int(chunk_size),
            "block_width": int(block_width), "block_layout": layout, "shard": shard_info, "invalid": invalid}


def check_resumable(out, spec: SweepSpec, n: int, seed: int, config: SimConfig, base: Scenario, *, shard=None,
                    invalid: str = "refuse", layout: str | None = None, platform_name: str | None = None) -> None:
    """When ``out`` holds a sweep's manifest: refuse (``ValueError``) unless it records this sweep's identity
    (:func:`~quadswitch_jax.sweep.chunks.check_resume`). Compiles nothing: a resume of the wrong sweep is
    refused before the variants are checked, the stability warning computed or a block compiled."""
    mpath = Path(out) / MANIFEST
    if not mpath.exists():
        return
    try:
        recorded = outdir.from_json(json.loads(mpath.read_text()))
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot resume {out}: {mpath} is unreadable ({err})") from None
    platform_name = platform_name or jax.local_devices()[0].platform
    asked = _manifest(spec, seed, n, sweep_config(config), base, 0, 0, check_shard(shard, n), invalid, platform_name,
                      layout or default_layout(platform_name))
    check_resume(recorded, asked, Path(out))


class SweepResult(NamedTuple):
    """Outputs of :func:`run_sweep`.

    Attributes:
        columns: per-variant scalar columns (name -> ``(n,)`` NumPy array), in variant order.
        arrays: per-variant per-switch arrays (``switch_times_s (n, K)``, ``switch_peak_abs_e (n, K, 4)``,
            ``switch_settle_time_s (n, K)``, ``switch_subsystem (n, K+1)``).
        summary: the ``summary.json`` content.
    """

    columns: dict
    arrays: dict
    summary: dict


def _run_chunk(exe, inputs, devices: tuple, start: int, stop: int, width: int) -> dict:
    """Rows ``start .. stop-1``: calls of one block of ``width`` variants per device (``exe`` on ``inputs``, the
    base scenario and key), dispatched together so the devices run at once, the last call padded with copies of
    variant ``stop - 1``."""
    unit = width * len(devices)
    pending = []
    for j in range(-(-(stop - start) // unit)):
        idx = np.minimum(np.arange(start + j * unit, start + (j + 1) * unit, dtype=np.int32), stop - 1)
        pending.append(exe(*inputs, idx))
    blocks = [jax.tree.map(np.asarray, r) for r in pending]
    return jax.tree.map(lambda *x: np.concatenate(x)[: stop - start], *blocks)


def run_sweep(spec: SweepSpec, n: int, seed: int, config: SimConfig, base: Scenario | None = None, *,
              out: str | os.PathLike | None = None, chunk_size: int | None = None, memory_budget: int | None = None,
              resume: bool = False, progress: bool = True, devices=None, block_width: int | None = None,
              invalid: str = "refuse", shard: tuple[int, int] | None = None, layout: str | None = None) -> SweepResult:
    """Run ``n`` variants of ``base`` drawn from ``spec`` with ``seed``, chunked and spread over devices.

    Every variant runs in a compiled block of ``block_width`` variants on one device, so a variant's row is
    bit-identical whatever ``chunk_size``, the number of devices or the shard (for one layout, backend and XLA
    version; batch-last blocks also whatever the width and ``n``: docs/sweeps.md#determinism).

    Args:
        spec: what varies (validated here, before anything runs).
        n: number of variants.
        seed: PRNG seed; variant i uses ``fold_in(key(seed), i)``.
        config: the simulation config (its ``save_every`` is ignored: no trajectories are kept).
        base: the base scenario (default :func:`quadswitch_jax.paper_scenario`).
        out: directory for the manifest and finished chunks (enables resume; locked while this runs);
            None keeps all in memory.
        chunk_size: variants per chunk file, rounded up to a multiple of ``block_width`` x devices;
            default one block per device.
        memory_budget: bytes for the blocks in flight, over all devices: may lower the default block width.
        resume: continue the sweep recorded in ``out``; refused if anything recorded differs, or if a chunk
            file is not this sweep's, is truncated or fails its checksum.
        progress: progress bar on stderr.
        devices: the devices to spread the blocks over, all of this process (default ``jax.local_devices()``).
        block_width: variants per device per compiled call (default :func:`block_width_for_budget`).
        invalid: every sampled variant is validated before anything runs (:func:`~quadswitch_jax.sweep.spec_checks.check_variants`);
            ``"refuse"`` (default): any invalid one refuses the sweep; ``"drop"``: they are left out of every
            statistic, counted as ``n_invalid`` and flagged in an ``invalid`` column.
        layout: how a block is evaluated, ``"batch_last"`` or ``"vmap"`` (default :data:`BLOCK_LAYOUT` of the
            platform); part of the sweep's identity (the two agree to rounding, not bit for bit).
        shard: ``(i, m)``: run only shard i of m (0 <= i < m <= n), the variants ``shard_range(n, i, m)`` of the
            same seeded set (same indices, same rows as in the whole sweep); the result holds those rows.
            Required when several JAX processes run (``jax.process_count() > 1``): each runs its own shard.

    Returns:
        :class:`SweepResult`; diverged variants are flagged in ``columns["diverged"]`` (their other
        metrics are frozen at the last good step and left out of the summary statistics).
    """
    from quadswitch_jax.sim.scenarios import paper_scenario

    if isinstance(n, bool) or not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n (number of variants) must be an integer >= 1; got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < SEED_LIMIT:
        raise ValueError(f"seed must be an integer in [0, 2**32); got {seed!r}")
    for name, v in (("chunk_size", chunk_size), ("block_width", block_width)):
        if v is not None and not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1):
            raise ValueError(f"{name} must be an integer >= 1; got {v!r}")
    shard = check_shard(shard, n)
    if layout is not None and layout not in BLOCK_LAYOUTS:
        raise ValueError(f"layout must be one of {BLOCK_LAYOUTS}; got {layout!r}")
    if shard is None and jax.process_count() > 1:
        raise ValueError(f"{jax.process_count()} JAX processes are running: give each its shard, "
                         "shard=(jax.process_index(), jax.process_count()) (or use sweep.run_distributed)")
    devices = device_tuple(devices)
    foreign = [d for d in devices if d.process_index != jax.process_index()]
    if foreign:
        raise ValueError(f"devices must belong to this process (jax.local_devices()); got {foreign[:2]}: "
                         "several processes each run a shard (shard=(i, m))")
    base = paper_scenario() if base is None else base
    config = sweep_config(config)
    spec = validate_spec(spec, base, config, probe=0)  # the variants themselves: check_variants, every one
    layout = layout or default_layout(devices[0].platform)
    if resume and out is not None:  # the recorded sweep's identity before anything compiles
        check_resumable(out, spec, n, seed, config, base, shard=shard, invalid=invalid, layout=layout,
                        platform_name=devices[0].platform)
    lo, hi = variant_range(n, shard)
    bad, broken = check_variants(spec, base, config, hi, seed, invalid=invalid, start=lo)
    out_dir = Path(out) if out is not None else None
    args = (spec, n, seed, config, base, out_dir, chunk_size, memory_budget, resume, progress, devices, block_width,
            shard, invalid, layout)
    if out_dir is not None:
        with outdir.locked(out_dir):  # one writer per directory
            return mark_dropped(_run(*args), invalid, bad, broken, lo)
    return mark_dropped(_run(*args), invalid, bad, broken, lo)


def mark_dropped(result: SweepResult, invalid: str, bad: np.ndarray, broken: list, first: int = 0) -> SweepResult:
    """With ``invalid="drop"``: the ``invalid`` column, the statistics without those rows, and what was dropped
    (``first``: the variant index of row 0, a shard's start)."""
    if invalid != "drop":
        return result
    result.columns["invalid"] = bad
    result.summary.update(summarize(result.columns))
    result.summary["invalid_variants"] = {
        "mode": "drop", "n_invalid": int(bad.sum()), "examples": [first + int(i) for i in np.nonzero(bad)[0][:10]],
        "rules": [{k: r[k] for k in ("rule", "count", "example", "message")} for r in broken]}
    return result


def _run(spec, n, seed, config, base, out_dir, chunk_size, memory_budget, resume, progress, devices, block_width,
         shard, invalid, layout):
    nd = len(devices)
    platform_name = devices[0].platform
    width = block_width or block_width_for_budget(base, spec, nd, memory_budget, platform_name, n, layout)
    at_most = BLOCK_WIDTH.get(platform_name, ACCELERATOR_BLOCK_WIDTH)
    width_source = "explicit" if block_width else (
        "platform default" if width == at_most else
        "the sweep's size" if width == block_width_for_budget(base, spec, nd, 1 << 62, platform_name, n, layout)
        else "memory budget")
    unit = width * nd
    cs = unit if chunk_size is None else -(-int(chunk_size) // unit) * unit
    manifest = _manifest(spec, seed, n, config, base, cs, width, shard, invalid, platform_name, layout)
    mpath = out_dir / MANIFEST if out_dir is not None else None
    fresh = mpath is None or not mpath.exists()
    done: dict[int, dict] = {}
    if not fresh:
        if not resume:
            raise ValueError(f"{out_dir} already holds a sweep ({MANIFEST}); pass resume=True (--resume) to continue it "
                             "or choose another output directory")
        try:
            recorded = outdir.from_json(json.loads(mpath.read_text()))
        except (OSError, ValueError) as err:
            raise ValueError(f"cannot resume {out_dir}: {mpath} is unreadable ({err})") from None
        # its identity was checked by run_sweep (check_resumable) before anything compiled
        for name, asked, have, rounded in (("block_width", block_width, recorded.get("block_width"), block_width),
                                           ("chunk_size", chunk_size, recorded.get("chunk_size"), cs)):
            if asked is not None and rounded != have:
                raise ValueError(f"cannot resume {out_dir} with {name} {asked}: it was recorded with {have} "
                                 f"(leave --{name.replace('_', '-')} out to reuse it)")
        width, cs = int(recorded["block_width"]), int(recorded["chunk_size"])
        manifest = _manifest(spec, seed, n, config, base, cs, width, shard, invalid, platform_name, layout)
    lo, hi = variant_range(n, shard)
    n_chunks = -(-(hi - lo) // cs)
    identity = chunk_identity(manifest)
    if not fresh:  # every finished chunk checked before any work
        for p in sorted((out_dir / "chunks").glob("chunk_*.npz")):
            c = int(p.stem[6:]) if p.stem[6:].isdigit() else -1
            if not 0 <= c < n_chunks:
                raise ValueError(f"cannot resume {out_dir}: {p} is not a chunk of this sweep ({n_chunks} chunks of {cs}); "
                                 "remove it or use a new --out")
            done[c] = read_chunk(p, identity, c, *chunk_range(lo, hi, cs, c), out_dir)

    t0 = time.perf_counter()
    exe = None
    if len(done) < n_chunks:  # compiled before the manifest is written: a failure here leaves none
        exe = executable(spec, config, base, width, devices, layout)
    compile_s = time.perf_counter() - t0
    inputs = (base, jax.random.key(seed))
    if fresh and out_dir is not None:  # the inputs are good: now the sweep is recorded
        (out_dir / "chunks").mkdir(parents=True, exist_ok=True)
        outdir.write_json(mpath, manifest)

    def rows(c):
        return min(cs, hi - lo - c * cs)

    bar = Progress(hi - lo, "variants", done=sum(rows(c) for c in done), enabled=progress)
    results: list = [done.get(c) for c in range(n_chunks)]
    ran = 0
    try:
        for c in range(n_chunks):
            if results[c] is not None:
                continue
            start, stop = chunk_range(lo, hi, cs, c)
            res = _run_chunk(exe, inputs, devices, start, stop, width)
            if out_dir is not None:
                write_chunk(out_dir / "chunks" / f"chunk_{c:06d}.npz", res, identity, c, start, stop)
            results[c] = res
            ran += stop - start
            bar.update(sum(rows(i) for i in range(n_chunks) if results[i] is not None), force=True)
    except KeyboardInterrupt:
        bar.close()
        if out_dir is None:
            raise
        kept = sum(r is not None for r in results)
        raise outdir.Interrupted(f"interrupted: {kept} of {n_chunks} chunks kept in {out_dir}; "
                                 "rerun the same command with --resume to continue") from None
    bar.close()
    wall = time.perf_counter() - t0
    run_s = wall - compile_s
    columns, arrays = join_rows(results)
    summary = summarize(columns)
    summary.update({
        "wall_time_s": wall, "compile_time_s": compile_s, "variants_run": ran, "variants_resumed": hi - lo - ran,
        "variants_per_s": ran / run_s if ran and run_s > 0 else None, "shard": manifest["shard"],
        "chunk_size": cs, "chunk_size_requested": None if chunk_size is None else int(chunk_size),
        "chunk_size_source": "explicit, rounded up to a multiple of block_width x devices" if chunk_size is not None
        else "one block per device", "block_width_source": width_source, "n_chunks": n_chunks,
        "devices": [str(d) for d in devices], "process_count": jax.process_count(),
        **sweep_description(spec, config, base, width), "block_layout": layout, "provenance": provenance(**manifest),  # the command line: the CLI's to fill in
    })
    return SweepResult(columns, arrays, summary)


def chunk_range(lo: int, hi: int, chunk_size: int, c: int) -> tuple[int, int]:
    """Variants ``[start, stop)`` of chunk ``c`` of the rows ``lo .. hi - 1`` (a sweep's or a shard's)."""
    return lo + c * chunk_size, min(lo + (c + 1) * chunk_size, hi)


def join_rows(results: list) -> tuple[dict, dict]:
    """The columns and per-switch arrays of consecutive chunks, concatenated in order."""
    columns = {k: np.concatenate([r["columns"][k] for r in results]) for k in results[0]["columns"]}
    arrays = {k: np.concatenate([r["arrays"][k] for r in results]) for k in results[0]["arrays"]}
    return columns, arrays


def sweep_description(spec: SweepSpec, config: SimConfig, base: Scenario, block_width: int) -> dict:
    """The summary fields that follow from what the sweep is (not from how or where it ran)."""
    return {
        "block_width": int(block_width), "bytes_per_variant_estimate": bytes_per_variant(base, spec),
        "t_final_s": config.t_final, "dt_s": config.dt, "steps": config.n_steps,
        "transient_window_s": [0.0, config.metrics_start], "divergence_bound_xi": config.divergence_bound,
        "settle_band": {"z_m": spec.settle_band[0], "phi_rad": spec.settle_band[1], "theta_rad": spec.settle_band[2],
                        "psi_rad": spec.settle_band[3], "reference": "e* = (e_z*, 0, 0, 0), e_z* the controller's static height error (sweep.settle_reference)"},
        "adt_threshold_base_s": float(adt_threshold_numpy(base.gains).threshold),
    }



