"""``quadswitch merge``: join the shards of one sweep (``quadswitch sweep --shard I/M``) into its outputs.

The shards are checked to be the M slices of one sweep (same spec, seed, n, config, base scenario, dtype,
version and block width; each once; every chunk present and passing its checksum); the merged
``metrics.npz``, ``metrics.csv``, ``summary.json`` and figures are those one unsharded run writes
(the rows bit-identical; timings aside).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from quadswitch_jax.cli.common import nonnegative_int, output_dir


HELP = "join the shards of one sweep (sweep --shard I/M) into its outputs"
"""The one-line help ``quadswitch --help`` lists."""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``merge`` on the ``quadswitch`` sub-parsers."""
    ap = subparsers.add_parser("merge", help=HELP)
    ap.add_argument("dirs", nargs="+", type=Path,
                    help="shard directories, or directories holding them (e.g. a distributed sweep's --out/shards)")
    ap.add_argument("--out", type=output_dir, required=True, help="directory for the merged outputs")
    ap.add_argument("--overwrite", action="store_true", help="replace a previous merge's outputs in --out")
    ap.add_argument("--worst", type=nonnegative_int, default=3, help="re-simulate and plot this many worst variants (default 3)")
    ap.add_argument("--worst-metric", default="max_e_z_m", help="column that ranks the worst variants (diverged first)")
    ap.add_argument("--no-plots", action="store_true", help="skip the figures")
    return ap


def merge_main(args, argv) -> dict:
    """Merge; float64 shards switch this process to float64 first (their base scenario is re-built to
    re-simulate the worst variants)."""
    import json

    import jax

    from quadswitch_jax.cli.sweep import merge_into
    from quadswitch_jax.sweep import MANIFEST
    from quadswitch_jax.sweep.shards import list_shard_dirs

    first = list_shard_dirs(args.dirs)[0] / MANIFEST
    try:
        dtype = json.loads(first.read_text()).get("dtype")
    except (OSError, ValueError, AttributeError) as err:
        raise ValueError(f"cannot merge: {first} is unreadable ({err})") from None
    if dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    return merge_into(args, argv)
