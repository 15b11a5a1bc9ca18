"""Sweeps beyond one process: shards of one seeded variant set, their merge, and ``jax.distributed`` runs.

A shard (``run_sweep(..., shard=(i, m))``, ``quadswitch sweep --shard I/M``) runs the variants
``shard_range(n, i, m)`` of the sweep it belongs to and records that in its manifest. Its rows are the
rows the whole sweep would hold for those indices, bit for bit: a variant's row depends only on its
index, the seed and the block width (docs/sweeps.md#determinism). :func:`merge_shards` checks that the
directories are the m shards of one sweep (same spec, seed, n, config, base scenario, dtype, versions and
block width; each index once; every chunk present and passing its checksum) and returns the
:class:`~quadswitch_jax.sweep.runner.SweepResult` of the whole sweep.

:func:`run_distributed` is the same over ``jax.distributed``: every process runs shard
``(process_index, process_count)`` on its own devices into ``out/shards/``, waits for the others at a
barrier, and process 0 merges. The output directory must be shared by the processes (one host, or a
shared file system); a killed job is rerun with ``resume=True`` on every process, and each shard
continues from its finished chunks.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from quadswitch_jax.sweep.runner import (
    _IDENTITY_KEYS,
    MANIFEST,
    SweepResult,
    _chunk_identity,
    _dropped,
    _json_roundtrip,
    _read_chunk,
    run_sweep,
    shard_range,
)
from quadswitch_jax.sweep.stats import summarize

SHARDS_DIR = "shards"
"""Where :func:`run_distributed` puts the processes' shard directories under ``out``."""


def shard_dir(out, index: int, count: int) -> Path:
    """The directory of shard ``index`` of ``count`` under ``out`` (as :func:`run_distributed` names it)."""
    return Path(out) / SHARDS_DIR / f"shard_{index:05d}_of_{count:05d}"


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/M"`` -> ``(I, M)`` with 0 <= I < M (``--shard``)."""
    try:
        i, m = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise ValueError(f"--shard must be I/M with integers 0 <= I < M (I counts from 0, e.g. 0/4 .. 3/4); got {text!r}") from None
    if not (m >= 1 and 0 <= i < m):
        raise ValueError(f"--shard must be I/M with 0 <= I < M (I counts from 0, e.g. 0/4 .. 3/4); got {text!r}")
    return i, m


def _shard_dirs(dirs) -> list[Path]:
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


def _read_manifest(d: Path) -> dict:
    try:
        m = json.loads((d / MANIFEST).read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot merge {d}: its {MANIFEST} is unreadable ({err})") from None
    if not isinstance(m, dict) or not m.get("shard"):
        raise ValueError(f"cannot merge {d}: it is a whole sweep, not a shard (run shards with --shard I/M)")
    return m


def merge_shards(dirs) -> tuple[SweepResult, dict]:
    """The whole sweep from its shard directories: ``(SweepResult, manifest of the whole sweep)``.

    Refused (``ValueError`` naming the directory) when a shard belongs to another sweep, is given twice,
    is missing, or is unfinished, truncated or corrupted (every chunk is checked as ``--resume`` checks it).
    """
    paths = _shard_dirs(dirs)
    manifests = [_read_manifest(d) for d in paths]
    first, where = manifests[0], paths[0]
    same = (*(k for k in _IDENTITY_KEYS if k != "shard"), "block_width")
    for d, m in zip(paths[1:], manifests[1:]):
        differ = [k for k in same if _json_roundtrip(m.get(k)) != _json_roundtrip(first.get(k))]
        if m["shard"]["count"] != first["shard"]["count"]:
            differ.append("shard count")
        if differ:
            raise ValueError(f"cannot merge: {d} is not a shard of the same sweep as {where} (its {', '.join(differ)} "
                             "differ); merge only the shards of one spec, seed, n, config, base scenario and version")
    count, n = first["shard"]["count"], first["n_variants"]
    by_index: dict[int, Path] = {}
    for d, m in zip(paths, manifests):
        i = m["shard"]["index"]
        if i in by_index:
            raise ValueError(f"cannot merge: shard {i}/{count} is given twice ({by_index[i]} and {d})")
        by_index[i] = d
    missing = sorted(set(range(count)) - set(by_index))
    if missing:
        raise ValueError(f"cannot merge: {len(missing)} of {count} shards missing (index {', '.join(map(str, missing[:10]))}"
                         f"{', ...' if len(missing) > 10 else ''}); run them (--shard I/{count}) and merge again")
    results = []
    for i in range(count):
        d, m = by_index[i], manifests[paths.index(by_index[i])]
        lo, hi = shard_range(n, i, count)
        if (m["shard"]["start"], m["shard"]["stop"]) != (lo, hi):
            raise ValueError(f"cannot merge: {d} records variants {m['shard']['start']}-{m['shard']['stop']} for shard "
                             f"{i}/{count}, which holds {lo}-{hi}")
        cs, identity = int(m["chunk_size"]), _chunk_identity(m)
        for c in range(-(-(hi - lo) // cs)):
            start, stop = lo + c * cs, min(lo + (c + 1) * cs, hi)
            p = d / "chunks" / f"chunk_{c:06d}.npz"
            if not p.exists():
                raise ValueError(f"cannot merge: shard {i}/{count} in {d} is unfinished (chunk {c}, variants "
                                 f"{start}-{stop - 1}, missing); rerun its job with --resume, then merge again")
            results.append(_read_chunk(p, identity, c, start, stop, d))
    columns = {k: np.concatenate([r["columns"][k] for r in results]) for k in results[0]["columns"]}
    arrays = {k: np.concatenate([r["arrays"][k] for r in results]) for k in results[0]["arrays"]}
    whole = dict(first, shard=None)
    summary = summarize(columns)
    shard_summaries = [_shard_summary(by_index[i]) for i in range(count)]
    timed = [s for s in shard_summaries if s]
    summary.update({
        "shard": None, "merged_from": [str(by_index[i]) for i in range(count)],
        "wall_time_s": max((s["wall_time_s"] for s in timed), default=None),
        "compile_time_s": max((s.get("compile_time_s") or 0.0 for s in timed), default=None),
        "variants_run": n, "variants_resumed": 0,
        "variants_per_s": (n / max(s["wall_time_s"] - (s.get("compile_time_s") or 0.0) for s in timed)
                           if len(timed) == count else None),
        "timing_note": "over the shards run at once: wall time is the slowest shard's (its summary.json), variants/s "
                       "is n over it",
        "chunk_size": int(first["chunk_size"]), "block_width": int(first["block_width"]), "n_shards": count,
        "t_final_s": first["config"]["t_final"], "dt_s": first["config"]["dt"],
        "provenance": whole,
    })
    result = SweepResult(columns, arrays, summary)
    if first.get("invalid") == "drop":
        result = _drop_invalid(result, whole)
    return result, whole


def _shard_summary(d: Path) -> dict | None:
    try:
        s = json.loads((d / "summary.json").read_text())
        return s if isinstance(s.get("wall_time_s"), (int, float)) else None
    except (OSError, ValueError):
        return None


def sweep_inputs(manifest: dict):
    """``(spec, seed, n, config, base)`` of a recorded sweep (its manifest), e.g. to re-simulate its rows."""
    import quadswitch_jax as qs
    from quadswitch_jax import io
    from quadswitch_jax.sweep.spec import spec_from_dict

    if manifest["dtype"] == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    base, config = io.apply_overrides(qs.paper_scenario(), qs.paper_config(),
                                      {**manifest["base_scenario"], "config": manifest["config"]})
    return spec_from_dict(manifest["spec"]), int(manifest["seed"]), int(manifest["n_variants"]), config, base


def _drop_invalid(result: SweepResult, manifest: dict) -> SweepResult:
    from quadswitch_jax.sweep.spec import check_variants

    spec, seed, n, config, base = sweep_inputs(manifest)
    bad, broken = check_variants(spec, base, config, n, seed, invalid="drop")
    return _dropped(result, "drop", bad, broken)


def run_distributed(spec, n: int, seed: int, config, base=None, *, out, resume: bool = False, progress: bool = True,
                    barrier_timeout_s: float = 24 * 3600.0, **kwargs) -> SweepResult | None:
    """One sweep over every process of a ``jax.distributed`` job (call ``jax.distributed.initialize`` first).

    Each process runs shard ``(jax.process_index(), jax.process_count())`` on its local devices into
    :func:`shard_dir` under ``out``; after a barrier process 0 merges them and returns the whole sweep's
    result, the others ``None``. Other keywords go to :func:`~quadswitch_jax.sweep.runner.run_sweep`.
    """
    import jax

    me, count = jax.process_index(), jax.process_count()
    own = shard_dir(out, me, count)
    run_sweep(spec, n, seed, config, base, out=own, resume=resume, progress=progress, shard=(me, count), **kwargs)
    barrier("quadswitch_sweep_done", barrier_timeout_s)
    if me != 0:
        return None
    result, _ = merge_shards([shard_dir(out, i, count) for i in range(count)])
    return result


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
