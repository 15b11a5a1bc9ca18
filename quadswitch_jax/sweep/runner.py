"""Running a sweep: chunking, sharding, resume, gathering across hosts.

Scale: :func:`run_sweep` runs the variants in chunks whose size comes from a memory budget
(:func:`chunk_size_for_budget`), each chunk sharded over a 1-D mesh of all JAX devices on the
variant axis. Finished chunks are written to ``out/chunks/`` and a later ``resume=True`` run skips
them; the manifest records spec, seed, n, config, base scenario, dtype and versions, and a resume
that asks for anything else is refused.

Multi-host: start every process with ``jax.distributed.initialize()`` (coordinator address, number
of processes and process id from the launcher or arguments), then call :func:`run_sweep` with the
same arguments on every process: the mesh spans ``jax.devices()`` of all hosts, each host feeds its
addressable shards, results are gathered with ``multihost_utils.process_allgather`` and only
process 0 writes files. The output directory must be on a shared file system for resume.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.core.params import Scenario, SimConfig
from quadswitch_jax.core.rollout import rollout
from quadswitch_jax.core.switching import adt_threshold
from quadswitch_jax.progress import Progress
from quadswitch_jax.sweep.observer import finalize, make_observer
from quadswitch_jax.sweep.sampling import sample_variant
from quadswitch_jax.sweep.spec import SweepSpec, spec_to_dict, validate_spec
from quadswitch_jax.sweep.stats import summarize

MANIFEST = "sweep_manifest.json"
FORMAT_VERSION = 1


def sweep_config(config: SimConfig) -> SimConfig:
    """The config a sweep runs: ``save_every = n_steps`` (a sweep keeps metrics, not trajectories)."""
    return dataclasses.replace(config, save_every=config.n_steps)


def _variant_outputs(spec, config, base, key, index):
    scn = sample_variant(spec, base, key, index)
    res = rollout(scn, config, make_observer(spec.settle_band))
    return finalize(res.metrics, scn, config, spec)


_COMPILED: dict = {}
_EXECUTABLES: dict = {}  # compiled chunk executables, by spec, config, devices, batch and base signature


def _chunk_fn(spec: SweepSpec, config: SimConfig, devices: tuple):
    """The jitted chunk function for (spec, config, devices), sharded on the variant axis."""
    key = (spec, config, devices)
    if key not in _COMPILED:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(np.asarray(devices), ("variants",))
        rep, shard = NamedSharding(mesh, PartitionSpec()), NamedSharding(mesh, PartitionSpec("variants"))

        def run(base, key_, indices):
            return jax.vmap(lambda i: _variant_outputs(spec, config, base, key_, i))(indices)

        _COMPILED[key] = (jax.jit(run, in_shardings=(rep, rep, shard), out_shardings=shard), mesh, rep, shard)
    return _COMPILED[key]


def _floats_in(tree) -> int:
    return sum(int(np.prod(np.shape(x))) for x in jax.tree.leaves(tree))


def bytes_per_variant(base: Scenario, spec: SweepSpec) -> int:
    """Estimated device memory of one variant in flight: scenario, state, metric carry and the step's
    temporaries (x 32, measured on CPU with ``benchmarks/sweep.py``), plus its row of outputs."""
    itemsize = jnp.asarray(base.vehicle.mass).dtype.itemsize
    k = spec.schedule.max_switches if spec.schedule is not None else int(np.shape(base.plant_schedule.switch_times)[-1])
    # counted by hand, kept rather than jax.eval_shape's (smaller) count so that chunk sizes stay as they
    # were; tests/test_sweep.py checks it is not below the real carry of the default config
    carry = 12 + 6 * base.n_subsystems + 8 + 8 * (k + 1) + 16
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


def chunk_size_for_budget(base: Scenario, spec: SweepSpec, n_devices: int, memory_budget: int | None = None, *,
                          max_per_device: int = 16384) -> int:
    """Variants per chunk: the memory budget (bytes, over all devices; default half of the free
    memory) divided by :func:`bytes_per_variant`, capped at ``max_per_device`` per device (so progress
    and resume stay fine-grained) and rounded down to a multiple of ``n_devices``."""
    budget = memory_budget if memory_budget is not None else available_memory_bytes() // 2
    per_device = max(1, min(max_per_device, int(budget // n_devices // bytes_per_variant(base, spec))))
    return per_device * n_devices


def _versions() -> dict:
    import quadswitch_jax

    return {"quadswitch_jax": getattr(quadswitch_jax, "__version__", "unknown"), "jax": jax.__version__,
            "numpy": np.__version__, "format": FORMAT_VERSION}


def _manifest(spec, seed, n, config, base, chunk_size) -> dict:
    from quadswitch_jax import io

    return {"spec": spec_to_dict(spec), "seed": int(seed), "n_variants": int(n), "config": dataclasses.asdict(config),
            "base_scenario": io.scenario_to_dict(base), "dtype": str(jnp.asarray(base.vehicle.mass).dtype),
            "versions": _versions(), "chunk_size": int(chunk_size)}


def _json_roundtrip(x):
    return json.loads(json.dumps(x))


def _check_resume(recorded: dict, asked: dict, out: Path) -> None:
    diffs = [k for k in ("spec", "seed", "n_variants", "config", "base_scenario", "dtype", "versions")
             if _json_roundtrip(recorded.get(k)) != _json_roundtrip(asked[k])]
    if diffs:
        detail = "; ".join(f"{k}: recorded {json.dumps(recorded.get(k))[:200]} vs asked {json.dumps(asked[k])[:200]}"
                           for k in diffs)
        raise ValueError(f"cannot resume {out}: its recorded {', '.join(diffs)} differ(s) from this sweep ({detail}). "
                         "Use a new --out directory, or ask for the recorded sweep.")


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


def _gather(tree):
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return jax.tree.map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))
    return jax.tree.map(np.asarray, jax.device_get(tree))


def run_sweep(spec: SweepSpec, n: int, seed: int, config: SimConfig, base: Scenario | None = None, *,
              out: str | os.PathLike | None = None, chunk_size: int | None = None, memory_budget: int | None = None,
              resume: bool = False, progress: bool = True, devices=None) -> SweepResult:
    """Run ``n`` variants of ``base`` drawn from ``spec`` with ``seed``, chunked and sharded.

    Args:
        spec: what varies (validated here, before anything runs).
        n: number of variants.
        seed: PRNG seed; variant i uses ``fold_in(key(seed), i)``.
        config: the simulation config (its ``save_every`` is ignored: no trajectories are kept).
        base: the base scenario (default :func:`quadswitch_jax.paper_scenario`).
        out: directory for the manifest and finished chunks (enables resume); None keeps all in memory.
        chunk_size: variants per chunk (rounded up to a multiple of the device count); default from
            ``memory_budget`` (:func:`chunk_size_for_budget`).
        memory_budget: bytes for the chunks in flight, over all devices.
        resume: continue the sweep recorded in ``out``; refused if anything recorded differs.
        progress: progress bar on stderr.
        devices: the devices to shard over (default all of ``jax.devices()``).

    Returns:
        :class:`SweepResult`; diverged variants are flagged in ``columns["diverged"]`` (their other
        metrics are frozen at the last good step and left out of the summary statistics).
    """
    from quadswitch_jax.scenarios import paper_scenario

    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n (number of variants) must be an integer >= 1; got {n!r}")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0; got {seed!r}")
    base = paper_scenario() if base is None else base
    config = sweep_config(config)
    spec = validate_spec(spec, base, config)
    devices = tuple(jax.devices() if devices is None else devices)
    nd = len(devices)
    if chunk_size is not None and not (isinstance(chunk_size, (int, np.integer)) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be an integer >= 1; got {chunk_size!r}")
    auto = chunk_size is None
    cs = chunk_size_for_budget(base, spec, nd, memory_budget) if auto else int(chunk_size)
    cs = min(cs, -(-n // nd) * nd)  # never compile a batch larger than the (device-rounded) sweep
    out_dir = Path(out) if out is not None else None
    writer = jax.process_index() == 0
    done_chunks: dict[int, Path] = {}
    if out_dir is not None:
        mpath = out_dir / MANIFEST
        if mpath.exists():
            if not resume:
                raise ValueError(f"{out_dir} already holds a sweep ({MANIFEST}); pass resume=True (--resume) to continue it "
                                 "or choose another output directory")
            recorded = json.loads(mpath.read_text())
            _check_resume(recorded, _manifest(spec, seed, n, config, base, cs), out_dir)
            if not auto and cs != recorded["chunk_size"]:
                raise ValueError(f"cannot resume {out_dir} with chunk_size {chunk_size}: it was recorded with "
                                 f"{recorded['chunk_size']} (leave --chunk-size out to reuse it)")
            cs = int(recorded["chunk_size"])
            for p in sorted((out_dir / "chunks").glob("chunk_*.npz")):
                done_chunks[int(p.stem.split("_")[1])] = p
        elif writer:
            (out_dir / "chunks").mkdir(parents=True, exist_ok=True)
            mpath.write_text(json.dumps(_manifest(spec, seed, n, config, base, cs), indent=1))
    padded = -(-cs // nd) * nd  # the compiled batch: a multiple of the device count
    n_chunks = -(-n // cs)
    fn, mesh, rep, shard = _chunk_fn(spec, config, devices)
    key = jax.random.key(seed)
    base_rep = jax.device_put(base, rep)
    key_rep = jax.device_put(key, rep)

    bar = Progress(n, "variants", done=sum(min(cs, n - c * cs) for c in done_chunks if c < n_chunks), enabled=progress)
    results: list = [None] * n_chunks
    t0 = time.perf_counter()
    compile_s = None
    ran = 0
    for c in range(n_chunks):
        start, stop = c * cs, min((c + 1) * cs, n)
        if c in done_chunks:
            continue
        idx = np.arange(start, start + padded, dtype=np.int32)
        idx = np.minimum(idx, stop - 1)  # pad the last chunk with copies of its last variant
        idx_arr = jax.make_array_from_callback(idx.shape, shard, lambda s, idx=idx: idx[s])
        if compile_s is None:
            tc = time.perf_counter()
            sig = (spec, config, devices, padded, jax.tree.structure(base),
                   tuple((np.shape(x), str(jnp.asarray(x).dtype)) for x in jax.tree.leaves(base)))
            if sig not in _EXECUTABLES:
                _EXECUTABLES[sig] = fn.lower(base_rep, key_rep, idx_arr).compile()
            compiled = _EXECUTABLES[sig]
            compile_s = time.perf_counter() - tc
            bar.t0 = time.perf_counter()  # the rate and ETA count running, not compiling
        res = _gather(compiled(base_rep, key_rep, idx_arr))
        res = jax.tree.map(lambda x: x[: stop - start], res)
        results[c] = res
        ran += stop - start
        if out_dir is not None and writer:
            flat = {f"c/{k}": v for k, v in res["columns"].items()} | {f"a/{k}": v for k, v in res["arrays"].items()}
            tmp = out_dir / "chunks" / f".tmp_{c:06d}.npz"
            with open(tmp, "wb") as f:
                np.savez(f, **flat)
            os.replace(tmp, out_dir / "chunks" / f"chunk_{c:06d}.npz")
        bar.update(sum(min(cs, n - i * cs) for i in range(n_chunks) if results[i] is not None or i in done_chunks), force=True)
    bar.close()
    wall = time.perf_counter() - t0
    for c, p in done_chunks.items():
        if c < n_chunks:
            with np.load(p) as z:
                results[c] = {"columns": {k[2:]: z[k] for k in z.files if k.startswith("c/")},
                              "arrays": {k[2:]: z[k] for k in z.files if k.startswith("a/")}}
    columns = {k: np.concatenate([r["columns"][k] for r in results]) for k in results[0]["columns"]}
    arrays = {k: np.concatenate([r["arrays"][k] for r in results]) for k in results[0]["arrays"]}
    summary = summarize(columns)
    run_s = wall - (compile_s or 0.0)
    summary.update({
        "wall_time_s": wall, "compile_time_s": compile_s, "variants_run": ran, "variants_resumed": n - ran,
        "variants_per_s": ran / run_s if ran and run_s > 0 else None,
        "chunk_size": cs, "chunk_size_source": "memory_budget" if auto else "explicit",
        "bytes_per_variant_estimate": bytes_per_variant(base, spec), "n_chunks": n_chunks,
        "devices": [str(d) for d in devices], "process_count": jax.process_count(),
        "t_final_s": config.t_final, "dt_s": config.dt, "steps": config.n_steps,
        "transient_window_s": [0.0, config.metrics_start], "divergence_bound_xi": config.divergence_bound,
        "settle_band": {"z_m": spec.settle_band[0], "phi_rad": spec.settle_band[1], "theta_rad": spec.settle_band[2],
                        "psi_rad": spec.settle_band[3], "reference": "e* = (e_z*, 0, 0, 0), e_z* the controller's static height error (sweep.settle_reference)"},
        "adt_threshold_base_s": float(adt_threshold(base.gains).threshold),
        "provenance": {**_manifest(spec, seed, n, config, base, cs), "python": platform.python_version(),
                       "platform": platform.platform(), "backend": jax.default_backend()},
    })
    return SweepResult(columns, arrays, summary)
