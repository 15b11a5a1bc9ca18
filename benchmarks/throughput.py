"""Closed-loop throughput of the paper scenario: compile time, the 60 s run, variant-steps per second.

One variant-step = plant, controller and adaptive laws of one variant advanced by one step.
Prints one JSON object (and a table to stderr); medians of ``--repeats`` runs, compile time apart.

    python benchmarks/throughput.py               # batches 1, 256, 4096 (float32)
    python benchmarks/throughput.py --quick       # < 1 min
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from _common import machine, time_call  # noqa: E402

import quadswitch_jax as qs  # noqa: E402

warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)


def batched_variants(base, n, seed=0):
    """n payload variants (masses and inertias +-10 %) of the paper scenario."""
    rng = np.random.default_rng(seed)
    v = base.vehicle
    vehicle = dataclasses.replace(
        v,
        mass=jnp.asarray(np.asarray(v.mass) * rng.uniform(0.9, 1.1, (n, 3)), v.mass.dtype),
        inertia=jnp.asarray(np.asarray(v.inertia) * rng.uniform(0.9, 1.1, (n, 3, 3)), v.inertia.dtype),
    )
    return dataclasses.replace(base, vehicle=vehicle)


def measure_batch(base, config, batch, repeats):
    scn = batched_variants(base, batch)
    fn = jax.jit(lambda s: qs.rollout_batch(s, config, base).metrics)
    t0 = time.perf_counter()
    compiled = fn.lower(scn).compile()
    compile_s = time.perf_counter() - t0
    timing = time_call(compiled, scn, repeats=repeats)
    steps = config.n_steps * batch
    return {"batch": batch, "steps": config.n_steps, "compile_s": compile_s, **timing,
            "variant_steps_per_s": steps / timing["median_s"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 256, 4096])
    ap.add_argument("--t-final", type=float, default=2.0, help="horizon of the batched runs (s)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="batches 1 and 256, 1 s")
    ap.add_argument("--json", help="also write the JSON object here")
    args = ap.parse_args(argv)
    if args.quick:
        args.batches, args.t_final = [1, 256], 1.0

    base = qs.paper_scenario()
    dtype = str(base.vehicle.mass.dtype)
    out = {"machine": machine(), "dtype": dtype}

    full = qs.paper_config()
    t0 = time.perf_counter()
    compiled = qs.rollout_jit.lower(base, config=full).compile()
    out["compile_s"] = time.perf_counter() - t0
    out["paper_60s"] = {"steps": full.n_steps, "dt": full.dt, **time_call(compiled, base, repeats=args.repeats)}

    config = qs.paper_config(t_final=args.t_final, save_every=max(1, int(round(args.t_final / 1e-3))))
    out["dt"] = config.dt
    out["integrator"] = config.integrator
    out["batches"] = [measure_batch(base, config, b, args.repeats) for b in args.batches]
    out["variant_steps_per_s"] = out["batches"][-1]["variant_steps_per_s"]

    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    print(f"\n{out['machine']['cpu']} ({out['machine']['cores']} cores), jax {out['machine']['jax']}, {dtype}, "
          f"dt = {config.dt} s", file=sys.stderr)
    print(f"compile {out['compile_s']:.2f} s; 60 s paper run {out['paper_60s']['median_s']:.3f} s (median of {args.repeats})",
          file=sys.stderr)
    print(f"{'batch':>7} {'steps':>7} {'median s':>9} {'variant-steps/s':>16} {'compile s':>9}", file=sys.stderr)
    for r in out["batches"]:
        print(f"{r['batch']:>7} {r['steps']:>7} {r['median_s']:>9.3f} {r['variant_steps_per_s']:>16.3e} {r['compile_s']:>9.2f}",
              file=sys.stderr)


if __name__ == "__main__":
    main()
