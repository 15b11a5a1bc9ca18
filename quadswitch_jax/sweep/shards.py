"""Sweeps beyond one process: shards of one seeded variant set, their merge, and ``jax.distributed`` runs.

A shard (``run_sweep(..., shard=(i, m))``, ``quadswitch sweep --shard I/M``) runs the variants
``shard_range(n, i, m)`` of the sweep it belongs to and records that in its manifest. Its rows are the
rows the whole sweep would hold for those indices, bit for bit: a variant's row depends only on its
index, the seed and the block width (docs/sweeps.md#determinism). :func:`merge_shards` checks that the
directories are the m shards of one sweep (same spec, seed, n, config, base scenario, dtype, versions,
device platform, block width and ``invalid`` mode; each index once; every chunk present and passing its
checksum) and returns the :class:`~quadswitch_jax.sweep.runner.SweepResult` of the whole sweep.

:func:`run_distributed` is the same over ``jax.distributed`` (:func:`distributed_steps`, which the CLI
shares): every process runs shard ``(process_index, process_count)`` on its own devices into
``out/shards/``, waits for the others at a barrier of the coordination service, process 0 merges, and
every process waits at a second barrier until the merge is done. The output directory must be shared by the processes (one host, or a
shared file system); a killed job is rerun with ``resume=True`` on every process, and each shard
continues from its finished chunks.
"""

from __future__ import annotations

import json
from pathlib import Path

from quadswitch_jax import outdir
from quadswitch_jax.sim.provenance import provenance
from quadswitch_jax.sweep.chunks import IDENTITY_KEYS, chunk_identity, identity_digest, json_roundtrip, read_chunk
from quadswitch_jax.sweep.runner import (
    MANIFEST,
    SweepResult,
    check_shard,
    chunk_range,
    join_rows,
    mark_dropped,
    run_sweep,
    shard_range,
    sweep_description,
)
from quadswitch_jax.sweep.stats import summarize

SHARDS_DIR = "shards"
"""Where a distributed sweep puts its processes' shard directories under ``out``."""

MERGED_OUTPUTS = ("metrics.npz", "metrics.csv", "summary.json", "*.png", ".*.tmp*")
"""What a merge writes into its ``out`` (what ``--overwrite`` there replaces)."""


def shard_dir(out, index: int, count: int) -> Path:
    """The directory of shard ``index`` of ``count`` under ``out`` (as a distributed sweep names it)."""
    return Path(out) / SHARDS_DIR / f"shard_{index:05d}_of_{count:05d}"


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/M"`` -> ``(I, M)`` with 0 <= I < M (``--shard``)."""
    try:
        i, m = (int(x) for x in str(text).split("/"))
        return check_shard((i, m), m)
    except ValueError:
        raise ValueError(f"--shard must be I/M with integers 0 <= I < M (I counts from 0, e.g. 0/4 .. 3/4); got {text!r}") from None


def list_shard_dirs(dirs) -> list[Path]:
    """Each argument that holds a sweep manifest, or else its sub-directories that do (and ``shards/``'s)."""
    found = []
    for d in map(Path, dirs):
        if (d / MANIFEST).exists():
            found.append(d)
            continue
        inner = d / SHARDS_DIR if (d / SHARDS_DIR).is_dir() else d
        subs = sorted(p for p in inner.iterdir() if (p / MANIFEST).exists()) if inner.is_dir() else []
        if not subs:
            raise ValueError(f"{d} holds no sweep shard ({MANIFEST}), nor do its sub-directories")
        found += subs
    return found


def _read_json(path: Path, what: str) -> dict | None:
    try:
        value = outdir.from_json(json.loads(path.read_text()))  # "inf" as written (outdir.jsonable) is a float
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot merge {path.parent}: its {what} is unreadable ({err})") from None
    return value if isinstance(value, dict) else None


def _read_manifest(d: Path) -> dict:
    m = _read_json(d / MANIFEST, MANIFEST)
    if m is None:
        raise ValueError(f"cannot merge {d}: it holds no {MANIFEST}")
    if not m.get("shard"):
        raise ValueError(f"cannot merge {d}: it is a whole sweep, not a shard (run shards with --shard I/M)")
    return m


def merge_shards(dirs) -> tuple[SweepResult, dict]:
    """The whole sweep from its shard directories: ``(SweepResult, manifest of the whole sweep)``.

    Refused (``ValueError`` naming the directory) when a shard belongs to another sweep, is given twice,
    is missing, or is unfinished, truncated or corrupted (every chunk is checked as ``--resume`` checks it).
    Statistics, rows and the description of the sweep are those of one run; the run fields add the
    shards' (``variants_run``, ``variants_resumed``), the wall time is the slowest shard's, and
    ``variants_per_s`` the variants run over it (None when a shard's ``summary.json`` is missing).
    Re-simulating the base scenario (``invalid="drop"``, the summary's description) needs the dtype the
    shards ran in (``jax_enable_x64`` for float64).
    """
    shards = [(d, _read_manifest(d)) for d in list_shard_dirs(dirs)]
    (where, first) = shards[0]
    same = (*(k for k in IDENTITY_KEYS if k != "shard"), "block_width", "invalid")
    for d, m in shards[1:]:
        differ = [k for k in same if json_roundtrip(m.get(k)) != json_roundtrip(first.get(k))]
        if m["shard"]["count"] != first["shard"]["count"]:
            differ.append("shard count")
        if differ:
            raise ValueError(f"cannot merge: {d} is not a shard of the same sweep as {where} (they differ in: "
                             f"{', '.join(differ)}); merge only the shards of one spec, seed, n, config, base scenario, "
                             "version, block width and --invalid mode")
    count, n = first["shard"]["count"], first["n_variants"]
    by_index: dict[int, tuple[Path, dict]] = {}
    for d, m in shards:
        i = m["shard"]["index"]
        if i in by_index:
            raise ValueError(f"cannot merge: shard {i}/{count} is given twice ({by_index[i][0]} and {d})")
        by_index[i] = (d, m)
    missing = sorted(set(range(count)) - set(by_index))
    if missing:
        raise ValueError(f"cannot merge: {len(missing)} of {count} shards missing (index {', '.join(map(str, missing[:10]))}"
                         f"{', ...' if len(missing) > 10 else ''}); run them (--shard I/{count}) and merge again")
    results = []
    for i in range(count):
        d, m = by_index[i]
        lo, hi = shard_range(n, i, count)
        if (m["shard"]["start"], m["shard"]["stop"]) != (lo, hi):
            raise ValueError(f"cannot merge: {d} records variants {m['shard']['start']}-{m['shard']['stop'] - 1} for "
                             f"shard {i}/{count}, which holds {lo}-{hi - 1}")
        cs, identity = int(m["chunk_size"]), chunk_identity(m)
        for c in range(-(-(hi - lo) // cs)):
            start, stop = chunk_range(lo, hi, cs, c)
            p = d / "chunks" / f"chunk_{c:06d}.npz"
            if not p.exists():
                raise ValueError(f"cannot merge: shard {i}/{count} in {d} is unfinished (chunk {c}, variants "
                                 f"{start}-{stop - 1}, missing); rerun its job with --resume, then merge again")
            results.append(read_chunk(p, identity, c, start, stop, d, action="merge"))
    columns, arrays = join_rows(results)
    whole = dict(first, shard=None, chunk_size=None)
    spec, seed, _, config, base = sweep_inputs(whole)
    runs = [_read_json(by_index[i][0] / "summary.json", "summary.json") for i in range(count)]
    timed = all(r is not None and isinstance(r.get("wall_time_s"), (int, float)) for r in runs)
    summary = summarize(columns)
    summary.update({
        "shard": None, "n_shards": count, "merged_from": [str(by_index[i][0]) for i in range(count)],
        "wall_time_s": max(r["wall_time_s"] for r in runs) if timed else None,
        "compile_time_s": max(r.get("compile_time_s") or 0.0 for r in runs) if timed else None,
        "variants_run": sum(r.get("variants_run", 0) for r in runs) if timed else None,
        "variants_resumed": sum(r.get("variants_resumed", 0) for r in runs) if timed else None,
        "timing_note": "wall time is the slowest shard's (its summary.json, compile included) and variants/s the "
                       "variants run over that shard's run time (compile excluded, as in one run's summary): the rate "
                       "of shards that ran at once (a job array's may not have)",
        "chunk_sizes": [int(by_index[i][1]["chunk_size"]) for i in range(count)],
        "devices": sorted({str(x) for r in runs if r for x in r.get("devices", [])}),
        "warnings": sorted({w for r in runs if r for w in r.get("warnings", [])}),
        **sweep_description(spec, config, base, int(first["block_width"])), "provenance": provenance(**whole),
    })
    if timed:
        slowest = max(r["wall_time_s"] - (r.get("compile_time_s") or 0.0) for r in runs)
        summary["variants_per_s"] = summary["variants_run"] / slowest if summary["variants_run"] and slowest > 0 else None
    else:
        summary["variants_per_s"] = None
    result = SweepResult(columns, arrays, summary)
    if first.get("invalid") == "drop":
        from quadswitch_jax.sweep.spec_checks import check_variants

        bad, broken = check_variants(spec, base, config, n, seed, invalid="drop")
        result = mark_dropped(result, "drop", bad, broken)
    return result, whole


def sweep_inputs(manifest: dict):
    """``(spec, seed, n, config, base)`` of a recorded sweep (its manifest), e.g. to re-simulate its rows.

    Refused when the base scenario does not come back exactly as recorded (e.g. a float64 sweep read
    without ``jax_enable_x64``, or a float32 one with it): re-simulations would not be the sweep's.
    """
    import jax.numpy as jnp

    from quadswitch_jax.sim import scenario_files
    from quadswitch_jax.sim.scenarios import paper_config, paper_scenario
    from quadswitch_jax.sweep.spec_json import spec_from_dict

    base, config = scenario_files.apply_overrides(paper_scenario(), paper_config(),
                                      {**manifest["base_scenario"], "config": manifest["config"]})
    dtype = str(jnp.asarray(base.vehicle.mass).dtype)
    if dtype != manifest["dtype"]:
        raise ValueError(f"the sweep ran in {manifest['dtype']} but this process builds {dtype} arrays: "
                         + ("enable float64 (jax_enable_x64; quadswitch merge does it for float64 shards)"
                            if manifest["dtype"] == "float64" else "run it without jax_enable_x64"))
    if identity_digest(scenario_files.scenario_to_dict(base)) != identity_digest(manifest["base_scenario"]):
        raise ValueError("the recorded base scenario does not come back exactly from its manifest; cannot re-simulate it")
    return spec_from_dict(manifest["spec"]), int(manifest["seed"]), int(manifest["n_variants"]), config, base


def distributed_steps(out, run_shard, merge, timeout_s: float):
    """The steps of one sweep over the processes of a ``jax.distributed`` job, shared by
    :func:`run_distributed` and ``quadswitch sweep --coordinator ...``: each process calls
    ``run_shard(shard_dir, (index, count))`` for its own shard; after a barrier process 0 calls
    ``merge(shard_dirs)`` (the shards of this job, in order) and returns what it returns, the others
    ``None``; a last barrier keeps every process alive until the merge is done."""
    import jax

    me, count = jax.process_index(), jax.process_count()
    tag = identity_digest(str(Path(out).resolve()))
    run_shard(shard_dir(out, me, count), (me, count))
    barrier(f"quadswitch-shards-done-{tag}", timeout_s)
    merged = None
    try:
        if me == 0:
            merged = merge([shard_dir(out, i, count) for i in range(count)])
    finally:
        barrier(f"quadswitch-merged-{tag}", timeout_s)
    return merged


def run_distributed(spec, n: int, seed: int, config, base=None, *, out, resume: bool = False, progress: bool = True,
                    invalid: str = "refuse", barrier_timeout_s: float = 24 * 3600.0, **kwargs) -> SweepResult | None:
    """One sweep over every process of a ``jax.distributed`` job (call ``jax.distributed.initialize`` first).

    Every process checks every variant first (so an invalid one refuses the job on every process before
    any work), then runs shard ``(jax.process_index(), jax.process_count())`` on its local devices into
    :func:`shard_dir` under ``out``; process 0 merges them and returns the whole sweep's result, the
    others ``None``. Other keywords go to :func:`~quadswitch_jax.sweep.runner.run_sweep`.
    """
    from quadswitch_jax.sim.scenarios import paper_scenario
    from quadswitch_jax.sweep.runner import sweep_config
    from quadswitch_jax.sweep.spec_checks import check_variants, validate_spec

    base = paper_scenario() if base is None else base
    checked = validate_spec(spec, base, sweep_config(config), probe=0)
    check_variants(checked, base, sweep_config(config), n, seed, invalid=invalid)

    def run_shard(own, shard):
        run_sweep(spec, n, seed, config, base, out=own, resume=resume, progress=progress, shard=shard, invalid=invalid,
                  **kwargs)

    return distributed_steps(out, run_shard, lambda dirs: merge_shards(dirs)[0], barrier_timeout_s)


def barrier(name: str, timeout_s: float) -> None:
    """Wait until every process of the ``jax.distributed`` job reaches ``name`` (no-op for one process)."""
    import jax

    if jax.process_count() == 1:
        return
    try:  # the coordination service's barrier: no device collective, and a timeout of our choosing
        from jax._src import distributed

        client = distributed.global_state.client
    except (ImportError, AttributeError):
        client = None
    if client is None or not hasattr(client, "wait_at_barrier"):
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)  # needs CPU collectives (gloo) on CPU
        return
    client.wait_at_barrier(name, int(timeout_s * 1000))
