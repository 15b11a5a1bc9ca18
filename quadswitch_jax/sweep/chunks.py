"""A sweep's files on disk: the chunk files (rows, identity header, checksums), how a resume or a merge
checks them, and the identity a manifest records (docs/sweeps.md)."""

from __future__ import annotations

import hashlib
import json
import zlib
from pathlib import Path

import numpy as np

from quadswitch_jax import outdir

FORMAT_VERSION = 3  # 2: block width, chunk identity headers and checksums; 3: block layout


def json_roundtrip(x):
    """``x`` as it reads back from JSON (tuples become lists, ...): what a manifest compares (a manifest file is
    read back through :func:`quadswitch_jax.outdir.from_json`, so its ``"inf"`` is the float again)."""
    return json.loads(json.dumps(x))


IDENTITY_KEYS = ("spec", "seed", "n_variants", "config", "base_scenario", "dtype", "versions", "device_platform",
                 "block_layout", "shard")


def check_resume(recorded: dict, asked: dict, out: Path) -> None:
    """Refuse to resume ``out`` when its recorded identity (:data:`IDENTITY_KEYS`) differs from the asked sweep's."""
    diffs = [k for k in IDENTITY_KEYS if json_roundtrip(recorded.get(k)) != json_roundtrip(asked[k])]
    if diffs:
        detail = "; ".join(f"{k}: recorded {json.dumps(recorded.get(k))[:200]} vs asked {json.dumps(asked[k])[:200]}"
                           for k in diffs)
        raise ValueError(f"cannot resume {out}: its recorded {', '.join(diffs)} differ(s) from this sweep ({detail}). "
                         "Use a new --out directory, or ask for the recorded sweep.")


def identity_digest(x) -> str:
    """A short SHA-256 of ``x``'s canonical JSON."""
    return hashlib.sha256(json.dumps(json_roundtrip(x), sort_keys=True).encode()).hexdigest()[:16]


def chunk_identity(manifest: dict) -> dict:
    """What every chunk file of a sweep carries in its header, and a resume checks: the seed, size, block
    width, chunk size, dtype and versions as they are, the spec, config and base scenario by digest."""
    ident = {k: json_roundtrip(manifest.get(k)) for k in ("seed", "n_variants", "block_width", "block_layout", "chunk_size",
                                                            "dtype", "versions", "device_platform", "shard")}
    ident.update({f"{k}_sha256": identity_digest(manifest[k]) for k in ("spec", "config", "base_scenario")})
    return ident


def column_crcs(flat: dict) -> dict:
    """Per column: its CRC-32, shape and dtype (a chunk file's header)."""
    return {k: [zlib.crc32(np.ascontiguousarray(v).tobytes()), list(np.shape(v)), str(np.asarray(v).dtype)]
            for k, v in flat.items()}


def write_chunk(path: Path, res: dict, identity: dict, c: int, start: int, stop: int) -> None:
    """One finished chunk's rows into ``path`` (atomically), with its identity header and checksums."""
    flat = {f"c/{k}": v for k, v in res["columns"].items()} | {f"a/{k}": v for k, v in res["arrays"].items()}
    header = {"format": FORMAT_VERSION, "identity": identity, "chunk": c, "start": start, "stop": stop,
              "columns": column_crcs(flat)}
    with outdir.atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, __header__=np.frombuffer(json.dumps(header).encode(), np.uint8), **flat)


def read_chunk(path: Path, identity: dict, c: int, start: int, stop: int, out: Path, action: str = "resume") -> dict:
    """A finished chunk, checked: readable, this sweep's (identity), the expected variants, every column
    its recorded checksum and length; otherwise a ``ValueError`` that names the file and what to do
    (``action``: ``"resume"`` a sweep in ``out``, or ``"merge"`` the shard in ``out``)."""
    where = f"cannot {action} {out}: chunk file {path}"
    fix = (f"delete it to recompute variants {start}-{stop - 1}, or use a new --out" if action == "resume" else
           f"delete it and rerun that shard's job with --resume (it recomputes variants {start}-{stop - 1}), then merge again")
    try:
        data = outdir.read_npz(path, "chunk file")
    except ValueError as err:
        raise ValueError(f"cannot {action} {out}: {err}; {fix}") from None
    try:
        header = json.loads(data.pop("__header__").tobytes().decode())
    except (KeyError, ValueError, AttributeError):
        raise ValueError(f"{where} has no readable identity header (not written by this version?); {fix}") from None
    if header.get("format") != FORMAT_VERSION:
        raise ValueError(f"{where} has format {header.get('format')!r}, this version writes {FORMAT_VERSION}; {fix}")
    theirs = header.get("identity") or {}
    differ = [k for k in identity if theirs.get(k) != identity[k]]
    if differ:
        detail = "; ".join(f"{k} {json.dumps(theirs.get(k))[:80]} vs {json.dumps(identity[k])[:80]}" for k in differ)
        raise ValueError(f"{where} belongs to another sweep ({detail}); {fix}")
    if (header.get("chunk"), header.get("start"), header.get("stop")) != (c, start, stop):
        raise ValueError(f"{where} holds chunk {header.get('chunk')} (variants {header.get('start')}-{header.get('stop')}), "
                         f"expected chunk {c} (variants {start}-{stop}); {fix}")
    crcs = header.get("columns") or {}
    if sorted(crcs) != sorted(data):
        raise ValueError(f"{where} does not hold the columns its header lists (missing "
                         f"{sorted(set(crcs) - set(data))[:5]}, extra {sorted(set(data) - set(crcs))[:5]}); {fix}")
    got = column_crcs(data)
    for k, v in data.items():
        if np.ndim(v) < 1 or np.shape(v)[0] != stop - start:
            raise ValueError(f"{where}: column {k[2:]} has {np.shape(v)[:1]} rows, expected {stop - start} (truncated); {fix}")
        if got[k] != crcs[k]:
            raise ValueError(f"{where}: column {k[2:]} fails its checksum (corrupted); {fix}")
    return {"columns": {k[2:]: v for k, v in data.items() if k.startswith("c/")},
            "arrays": {k[2:]: v for k, v in data.items() if k.startswith("a/")}}
