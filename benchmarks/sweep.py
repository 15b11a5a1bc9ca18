"""Monte Carlo sweep throughput and memory: variants/s and peak RSS against N and the horizon T.

Each point (N variants, horizon T, chunk size) runs in a fresh process, so its peak RSS
(``resource.getrusage``) is its own: compile time apart, then the median of ``--repeats`` warm
sweeps (``run_sweep`` end to end: sampling, rollout, metrics, gathering). Spec: masses and
inertias +-20 % (``sweep.DEFAULT_SPEC``), float32, paper scenario. Prints one JSON object.

    python benchmarks/sweep.py --quick     # < 2 min: N = 128, 512 at T = 1 s; T = 2 s at N = 128
    python benchmarks/sweep.py             # the 60 s paper scenario at N = 4096 and 65536, plus N and T scaling

Expect variants/s x T flat in N once the chunk is full (linear cost in N and T) and peak RSS flat
in N at a fixed chunk size (memory per chunk, not per sweep).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def point(n: int, t_final: float, chunk: int | None, repeats: int) -> dict:
    """Measure one (N, T, chunk) point in this process."""
    import warnings

    import jax

    import quadswitch_jax as qs
    from quadswitch_jax import sweep as sw

    warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
    spec = sw.spec_from_dict(sw.DEFAULT_SPEC)
    # the default 5 s transient would cover the short horizons of the scaling points (refused by validation)
    config = qs.paper_config(t_final=t_final, metrics_start=min(5.0, 0.5 * t_final))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    first = sw.run_sweep(spec, n, 0, config, chunk_size=chunk, progress=False)
    walls = []
    for r in range(repeats):
        t0 = time.perf_counter()
        res = sw.run_sweep(spec, n, r + 1, config, chunk_size=chunk, progress=False)
        walls.append(time.perf_counter() - t0)
    med = statistics.median(walls)
    return {"n_variants": n, "t_final_s": t_final, "metrics_start_s": config.metrics_start, "steps": config.n_steps, "chunk_size": first.summary["chunk_size"],
            "chunk_size_source": first.summary["chunk_size_source"], "compile_s": first.summary["compile_time_s"],
            "first_wall_s": first.summary["wall_time_s"], "median_wall_s": med, "walls_s": walls,
            "variants_per_s": n / med, "variant_steps_per_s": n * config.n_steps / med,
            "n_diverged": res.summary["n_diverged"], "bytes_per_variant_estimate": first.summary["bytes_per_variant_estimate"],
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "rss_after_import_mib": rss0 / 1024, "devices": len(jax.devices())}


def run_point(n, t_final, chunk, repeats) -> dict:
    cmd = [sys.executable, __file__, "--point", str(n), str(t_final), str(chunk or 0), "--repeats", str(repeats)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(proc.stderr[-3000:])
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small N and T (< 2 min)")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--json", help="also write the JSON object here")
    ap.add_argument("--point", nargs=3, metavar=("N", "T", "CHUNK"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.point:
        n, t, c = int(args.point[0]), float(args.point[1]), int(args.point[2])
        print(json.dumps(point(n, t, c or None, args.repeats or 3)))
        return
    sys.path.insert(0, HERE)
    from _common import machine

    if args.quick:
        repeats = args.repeats or 2
        grid = {"scaling_n": [(128, 1.0, 128), (512, 1.0, 128)], "scaling_t": [(128, 2.0, 128)], "paper_60s": []}
    else:
        repeats = args.repeats or 3
        grid = {"paper_60s": [(4096, 60.0, None), (65536, 60.0, None)],
                "scaling_n": [(1024, 10.0, 1024), (4096, 10.0, 1024), (16384, 10.0, 1024)],
                "scaling_t": [(1024, 5.0, 1024), (1024, 20.0, 1024)]}
    t0 = time.perf_counter()
    out = {"machine": machine(), "dtype": "float32", "spec": "DEFAULT_SPEC (masses, inertias +-20 %)", "repeats": repeats,
           "mode": "quick" if args.quick else "full"}
    for name, pts in grid.items():
        out[name] = [run_point(n, t, c, repeats) for n, t, c in pts]
    # linearity: cost per variant-step at each point, relative to the first scaling point
    pts = out["scaling_n"] + out["scaling_t"]
    ref = pts[0]["variant_steps_per_s"]
    out["variant_steps_per_s_relative"] = [{"n": p["n_variants"], "t_final_s": p["t_final_s"],
                                            "relative": p["variant_steps_per_s"] / ref} for p in pts]
    out["benchmark_wall_s"] = time.perf_counter() - t0
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    print(f"\n{out['machine']['cpu']} ({out['machine']['cores']} cores), jax {out['machine']['jax']}", file=sys.stderr)
    print(f"{'N':>7} {'T s':>5} {'chunk':>6} {'compile s':>9} {'median s':>9} {'variants/s':>11} {'var-steps/s':>12} {'RSS MiB':>8}",
          file=sys.stderr)
    for p in out["paper_60s"] + pts:
        print(f"{p['n_variants']:>7} {p['t_final_s']:>5g} {p['chunk_size']:>6} {p['compile_s']:>9.2f} {p['median_wall_s']:>9.3f} "
              f"{p['variants_per_s']:>11.1f} {p['variant_steps_per_s']:>12.3e} {p['peak_rss_mib']:>8.0f}", file=sys.stderr)


if __name__ == "__main__":
    main()
