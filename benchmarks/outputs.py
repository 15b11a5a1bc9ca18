"""Time the sweep's table writer (``sweep.write_outputs``: metrics.npz, metrics.csv, summary.json) at
10^4 .. 10^6 rows, without running a sweep: the columns of a real sweep (the default spec's names and
dtypes, taken from a 4-variant run) tiled to the size, so the text and the compression see real values.

Prints a JSON object and a table: median of ``--repeats`` writes per size (npz + csv + summary), the
file sizes, and the process's peak RSS so far (``ru_maxrss``, after each size).

    python benchmarks/outputs.py [--sizes 10000 100000 1000000] [--repeats 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import emit_json, machine  # noqa: E402


def _rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / (1 << 20)


def tiled_result(n: int):
    """A SweepResult of ``n`` rows: the rows of a 4-variant 0.2 s sweep repeated (values, dtypes, NaNs real)."""
    import quadswitch_jax as qs
    from quadswitch_jax import sweep as sw

    warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
    small = sw.run_sweep(sw.spec_from_dict(sw.DEFAULT_SPEC), 4, 0, qs.paper_config(t_final=0.2, metrics_start=0.1),
                         progress=False)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, 4, n)
    noise = lambda v: v * (1 + 1e-3 * rng.standard_normal(v.shape)).astype(v.dtype) if v.dtype.kind == "f" else v  # noqa: E731
    cols = {k: noise(v[idx]) for k, v in small.columns.items()}
    arrays = {k: noise(v[idx]) for k, v in small.arrays.items()}
    return sw.SweepResult(cols, arrays, sw.summarize(cols))


def measure(n: int, repeats: int) -> dict:
    from quadswitch_jax import sweep as sw

    result = tiled_result(n)
    times = []
    with tempfile.TemporaryDirectory() as d:
        for _ in range(repeats):
            t0 = time.perf_counter()
            sw.write_outputs(result, d)
            times.append(time.perf_counter() - t0)
        sizes = {p.name: p.stat().st_size for p in Path(d).iterdir()}
    return {"rows": n, "columns": len(result.columns), "write_s_median": statistics.median(times),
            "write_s": times, "bytes": sizes, "peak_rss_gib_so_far": _rss_gib()}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", help="also write the JSON object here")
    args = ap.parse_args(argv)
    out = {"machine": machine(), "points": [measure(n, args.repeats) for n in args.sizes]}
    emit_json(out, args.json)
    print("\n| rows | write (median) | metrics.csv | metrics.npz | peak RSS so far |\n|---|---|---|---|---|", file=sys.stderr)
    for p in out["points"]:
        b = p["bytes"]
        print(f"| {p['rows']} | {p['write_s_median']:.2f} s | {b.get('metrics.csv', 0) / 1e6:.0f} MB | "
              f"{b.get('metrics.npz', 0) / 1e6:.0f} MB | {p['peak_rss_gib_so_far']:.2f} GiB |", file=sys.stderr)
    return out


if __name__ == "__main__":
    main()
