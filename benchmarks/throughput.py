"""Closed-loop throughput of the paper scenario, against the practical peak of XLA on this machine
and against a vectorised NumPy implementation, all measured in one run.

One variant-step = plant, controller and adaptive laws of one variant advanced by one step.
Prints one JSON object with ``variant_steps_per_s`` (at ``--batch``), ``useful_flops_per_variant_step``,
``achieved_gflops``, ``peak_gflops`` (the measured practical elementwise peak), ``numpy_speedup``
(at batch 1024), ``compile_s``; ``--jsonl FILE`` also writes one line per batch size; a table goes to
stderr and ``--plot FILE`` draws throughput against batch size. ``horizons`` holds the same at
``--batch`` for several horizons (cost linear in time, memory flat). Memory is XLA's temp allocation
of the compiled rollout. Medians of ``--repeats`` runs, compile time reported apart.

    python benchmarks/throughput.py --batch 4096 --json out.json
    python benchmarks/throughput.py --host-devices 2 --batch 4096   # shard the batch over both cores
    python benchmarks/throughput.py --quick                          # < 2 min

``--host-devices K`` sets ``XLA_FLAGS=--xla_force_host_platform_device_count=K`` before JAX is
imported (it must be) and shards the variant axis over the K host devices, so XLA uses K cores.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096, help="the batch of the headline number")
    ap.add_argument("--batches", type=int, nargs="+", default=None,
                    help="batch sizes of the scaling sweep (default 1 16 256 1024 4096 16384 65536)")
    ap.add_argument("--t-final", type=float, default=1.0, help="horizon of the timed batched runs (s)")
    ap.add_argument("--horizons", type=float, nargs="*", default=None,
                    help="horizons (s) of the scaling-in-time rows at --batch (default 0.25 1 4; --quick 0.25 0.5)")
    ap.add_argument("--integrator", default=None, choices=["rk2", "rk4", "euler"], help="default: SimConfig's")
    ap.add_argument("--unroll", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--host-devices", type=int, default=1, help="shard the batch over this many host devices")
    ap.add_argument("--x64", action="store_true", help="float64 instead of float32")
    ap.add_argument("--no-numpy", action="store_true", help="skip the NumPy baseline")
    ap.add_argument("--quick", action="store_true", help="fewer batch sizes, short horizons")
    ap.add_argument("--json", help="write the JSON object here")
    ap.add_argument("--jsonl", help="write one JSON line per batch size here")
    ap.add_argument("--plot", help="PNG of throughput against batch size")
    return ap.parse_args(argv)


ARGS = _parse(sys.argv[1:]) if __name__ == "__main__" else None
if ARGS is not None and ARGS.host_devices > 1:
    if "jax" in sys.modules:
        raise RuntimeError("--host-devices must be applied before jax is imported")
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={ARGS.host_devices}").strip()

import dataclasses  # noqa: E402
import warnings  # noqa: E402

import jax  # noqa: E402

if ARGS is not None and ARGS.x64:
    jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax import lax  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _flops  # noqa: E402
from _common import machine, time_call  # noqa: E402

import quadswitch_jax as qs  # noqa: E402

warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
import quadswitch_jax.sim.rollout as _rollout_module  # noqa: E402  (the root imports its modules lazily)


def batched_variants(base, n, seed=0):
    """n payload variants (masses and inertias +-10 %) of the paper scenario; other leaves shared."""
    rng = np.random.default_rng(seed)
    v = base.vehicle
    vehicle = dataclasses.replace(
        v,
        mass=jnp.asarray(np.asarray(v.mass) * rng.uniform(0.9, 1.1, (n, 3)), v.mass.dtype),
        inertia=jnp.asarray(np.asarray(v.inertia) * rng.uniform(0.9, 1.1, (n, 3, 3)), v.inertia.dtype),
    )
    return dataclasses.replace(base, vehicle=vehicle)


def shard(batch, base, devices):
    """Place the batched leaves split over ``devices`` along the variant axis, the rest replicated."""
    if len(devices) == 1:
        return batch
    mesh = Mesh(np.array(devices), ("variant",))
    axes = qs.batch_in_axes(batch, base)
    return jax.tree.map(lambda x, a: jax.device_put(x, NamedSharding(mesh, PartitionSpec("variant") if a == 0 else PartitionSpec())),
                        batch, axes)


def useful_flops(base, config, batch=256, transcendental_flops=20.0):
    """Flops per variant-step from the jaxpr of one step over a batch (shared time-only work, e.g.
    the reference and disturbance, counts once per batch-step), divided by the batch."""
    scn = batched_variants(base, batch)
    axes = qs.batch_in_axes(scn, base)
    derived = _rollout_module.derive(base, config.dt)

    def one(s, state):
        d = _rollout_module.derive(s, config.dt)
        return _rollout_module.step((state, qs.STANDARD.init(s, config)), s, d, config)

    del derived
    # every variant's state differs after the first step: count the step on a batched state, except the
    # step counter, which the rollout keeps unbatched (so time-only work is shared, as when it runs)
    state1 = qs.init_state(base.initial, base.adaptive_init)
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), state1)
    states = dataclasses.replace(states, step=state1.step)
    state_axes = dataclasses.replace(jax.tree.map(lambda _: 0, state1), step=None)

    def derive_only(s):
        return _rollout_module.derive(s, config.dt)

    counted = _flops.count(jax.make_jaxpr(jax.vmap(one, in_axes=(axes, state_axes)))(scn, states), transcendental_flops)
    single = _flops.count(jax.make_jaxpr(one)(base, state1), transcendental_flops)
    # derive() (P, varrho: once per rollout) sits inside `one` for vmapping; take its cost out again
    d_batched = _flops.count(jax.make_jaxpr(jax.vmap(derive_only, in_axes=(axes,)))(scn), transcendental_flops)
    d_cost = _flops.count(jax.make_jaxpr(derive_only)(base), transcendental_flops)
    return {
        "useful_flops_per_variant_step": (counted["flops"] - d_batched["flops"]) / batch,
        "single_variant_source_flops": single["flops"] - d_cost["flops"],
        "single_variant_transcendental_ops": single["transcendental_ops"] - d_cost["transcendental_ops"],
        "single_variant_arithmetic_ops": single["arithmetic_ops"] - d_cost["arithmetic_ops"],
        "transcendental_flops_each": transcendental_flops,
    }


def practical_peak(dtype, n=4096, inner=32, iters=4000, repeats=5):
    """GFLOP/s of a cache-resident chain of FMAs under XLA (x = a x + b, ``inner`` per loop trip),
    over ``n`` elements on each device: the practical elementwise peak XLA reaches here."""
    devices = jax.devices()
    a, b = jnp.asarray(0.999, dtype), jnp.asarray(1e-3, dtype)

    def chain(x):
        def body(_, x):
            for _ in range(inner):
                x = x * a + b
            return x
        return lax.fori_loop(0, iters, body, x)

    x = jnp.linspace(0.0, 1.0, n * len(devices), dtype=dtype)
    if len(devices) > 1:
        x = jax.device_put(x, NamedSharding(Mesh(np.array(devices), ("v",)), PartitionSpec("v")))
    f = jax.jit(chain).lower(x).compile()
    t = time_call(f, x, repeats=repeats)["median_s"]
    return 2.0 * inner * iters * x.size / t / 1e9


def theoretical_peak(dtype_bytes):
    """Cores x clock x FMA units (2) x SIMD lanes x 2, from /proc/cpuinfo (context only)."""
    flags, mhz = "", None
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags") and not flags:
                    flags = line
                if line.startswith("cpu MHz") and mhz is None:
                    mhz = float(line.split(":")[1])
    except OSError:
        return None
    bits = 512 if "avx512f" in flags else 256 if "avx2" in flags else 128
    lanes = bits // (8 * dtype_bytes)
    if mhz is None:
        return None
    return {"simd_bits": bits, "clock_mhz": mhz, "cores": os.cpu_count(),
            "gflops": os.cpu_count() * mhz / 1e3 * 2 * lanes * 2}


def measure_batch(base, config, batch, repeats, devices):
    """One batch size: compile apart, median wall time of the metrics-only rollout, XLA's temp memory."""
    scn = shard(batched_variants(base, batch), base, devices)
    fn = jax.jit(lambda s: qs.rollout_batch(s, config, base).metrics)
    t0 = time.perf_counter()
    compiled = fn.lower(scn).compile()
    compile_s = time.perf_counter() - t0
    timing = time_call(compiled, scn, repeats=repeats)
    mem = compiled.memory_analysis()
    temp = getattr(mem, "temp_size_in_bytes", None) if mem is not None else None
    return {"batch": batch, "steps": config.n_steps, "compile_s": compile_s, **timing,
            "variant_steps_per_s": batch * config.n_steps / timing["median_s"],
            "xla_temp_bytes": temp}


def main(args):
    if args.integrator is None:
        args.integrator = qs.SimConfig().integrator
    quick = args.quick
    batches = args.batches or ([1, 256, 1024, 4096] if quick else [1, 16, 256, 1024, 4096, 16384, 65536])
    if args.batch not in batches:
        batches = sorted(set(batches) | {args.batch})
    devices = jax.devices()
    base = qs.paper_scenario()
    dtype = base.vehicle.mass.dtype
    t_final = 0.5 if quick else args.t_final
    config = qs.paper_config(t_final=t_final, save_every=max(1, int(round(t_final / 1e-3))),
                             integrator=args.integrator, unroll=args.unroll)
    out = {"machine": machine(), "dtype": str(dtype), "dt": config.dt, "integrator": config.integrator,
           "unroll": config.unroll, "host_devices": len(devices), "t_final_timed_s": t_final,
           "repeats": args.repeats}

    full = qs.paper_config(integrator=args.integrator, unroll=args.unroll)
    t0 = time.perf_counter()
    compiled = qs.rollout_jit.lower(base, config=full).compile()
    out["compile_s"] = time.perf_counter() - t0
    out["paper_60s_single"] = {"steps": full.n_steps, **time_call(compiled, base, repeats=args.repeats)}

    flops = useful_flops(base, config)
    out.update(flops)
    out["peak_gflops"] = practical_peak(dtype)
    out["theoretical_peak"] = theoretical_peak(np.dtype(dtype).itemsize)

    rows = []
    skipped = [b for b in batches if b % len(devices)]
    if skipped:
        print(f"  skipping batch sizes {skipped}: not divisible by {len(devices)} devices", file=sys.stderr)
    out["skipped_batches"] = skipped
    for b in [b for b in batches if b % len(devices) == 0]:
        r = measure_batch(base, config, b, args.repeats, devices)
        r["achieved_gflops"] = r["variant_steps_per_s"] * flops["useful_flops_per_variant_step"] / 1e9
        rows.append(r)
        print(f"  batch {b}: {r['variant_steps_per_s']:.3e} variant-steps/s", file=sys.stderr)
    out["batches"] = rows
    # scaling in time at the headline batch: cost linear in the horizon, memory flat (metrics only, no trajectory)
    horizons = args.horizons if args.horizons is not None else ([0.25, 0.5] if quick else [0.25, 1.0, 4.0])
    out["horizons"] = []
    for h in horizons:
        cfg_h = dataclasses.replace(config, t_final=h, save_every=max(1, round(h / config.dt)))
        r = measure_batch(base, cfg_h, args.batch, args.repeats, devices)
        r["t_final_s"] = h
        out["horizons"].append(r)
        print(f"  horizon {h:g} s: {r['variant_steps_per_s']:.3e} variant-steps/s", file=sys.stderr)
    head = next(r for r in rows if r["batch"] == args.batch)
    out["variant_steps_per_s"] = head["variant_steps_per_s"]
    out["achieved_gflops"] = head["achieved_gflops"]
    out["fraction_of_practical_peak"] = head["achieved_gflops"] / out["peak_gflops"]

    if not args.no_numpy and args.integrator == "euler":
        print("  no NumPy baseline for euler (it implements rk2 and rk4)", file=sys.stderr)
    elif not args.no_numpy:
        import importlib.util

        spec = importlib.util.spec_from_file_location("numpy_baseline", os.path.join(os.path.dirname(__file__), "numpy_baseline.py"))
        nb = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(nb)
        np_res = nb.throughput(1024, 0.1 if quick else 0.5, repeats=args.repeats,
                               dtype=np.float64 if args.x64 else np.float32, integrator=args.integrator)
        jax_1024 = next((r for r in rows if r["batch"] == 1024), None) or measure_batch(base, config, 1024, args.repeats, devices)
        out["numpy_baseline"] = np_res
        out["numpy_speedup"] = jax_1024["variant_steps_per_s"] / np_res["variant_steps_per_s"]

    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    if args.jsonl:
        with open(args.jsonl, "w") as f:
            for r in rows:
                f.write(json.dumps({**r, "dtype": out["dtype"], "integrator": out["integrator"],
                                    "host_devices": out["host_devices"], "cpu": out["machine"]["cpu"]}) + "\n")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.loglog([r["batch"] for r in rows], [r["variant_steps_per_s"] for r in rows], "o-")
        ax.set(xlabel="batch (variants)", ylabel="variant-steps / s",
               title=f"{out['integrator']}, {out['dtype']}, {len(devices)} host device(s)")
        ax.grid(alpha=0.3, which="both")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)

    print(json.dumps(out, indent=1))
    m = out["machine"]
    print(f"\n{m['cpu']} ({m['cores']} cores), jax {m['jax']}, {out['dtype']}, {out['integrator']}, dt = {out['dt']} s, "
          f"{len(devices)} host device(s); medians of {args.repeats}", file=sys.stderr)
    print(f"compile {out['compile_s']:.2f} s; 60 s paper run (batch 1) {out['paper_60s_single']['median_s']:.3f} s", file=sys.stderr)
    print(f"useful flops / variant-step {out['useful_flops_per_variant_step']:.0f} (transcendental = {flops['transcendental_flops_each']:g}); "
          f"practical peak {out['peak_gflops']:.1f} GFLOP/s", file=sys.stderr)
    print(f"{'batch':>7} {'median s':>9} {'variant-steps/s':>16} {'GFLOP/s':>8} {'% peak':>7} {'compile s':>9} "
          f"{'XLA temp KiB/variant':>20}", file=sys.stderr)
    for r in rows:
        temp = "n/a" if r["xla_temp_bytes"] is None else f"{r['xla_temp_bytes'] / 1024 / r['batch']:.2f}"
        print(f"{r['batch']:>7} {r['median_s']:>9.3f} {r['variant_steps_per_s']:>16.3e} {r['achieved_gflops']:>8.2f} "
              f"{100 * r['achieved_gflops'] / out['peak_gflops']:>6.1f}% {r['compile_s']:>9.2f} {temp:>20}", file=sys.stderr)
    if out["horizons"]:
        print(f"\nbatch {args.batch} against the horizon (metrics only, no trajectory kept):", file=sys.stderr)
        print(f"{'horizon s':>9} {'steps':>7} {'median s':>9} {'variant-steps/s':>16} {'XLA temp MiB':>12}", file=sys.stderr)
        for r in out["horizons"]:
            temp = "n/a" if r["xla_temp_bytes"] is None else f"{r['xla_temp_bytes'] / 2**20:.1f}"
            print(f"{r['t_final_s']:>9g} {r['steps']:>7} {r['median_s']:>9.3f} {r['variant_steps_per_s']:>16.3e} {temp:>12}",
                  file=sys.stderr)
    if "numpy_speedup" in out:
        print(f"NumPy baseline (batch 1024): {out['numpy_baseline']['variant_steps_per_s']:.3e} variant-steps/s; "
              f"JAX is {out['numpy_speedup']:.1f}x faster", file=sys.stderr)
    return out


if __name__ == "__main__":
    main(ARGS)
