"""Cost of the tuner's gradient: gradient time / forward time and peak memory, with and without
rematerialisation (``jax.checkpoint`` on each saved chunk of the scan).

Prints one JSON object (progress on stderr). Memory is XLA's analysis of the compiled executable
(arguments + outputs + temporaries: the peak live buffers), available without running it; the
gradient without rematerialisation is only *run* where that estimate fits ``--mem-limit-gib``.
``max_rss_gib`` is the process's peak resident set (cumulative over the script).

    python benchmarks/gradient.py            # batch 64, 256 over 10 s and 60 s (long; float32)
    python benchmarks/gradient.py --quick    # batch 4, 16 over 1 s (< 2 min)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import sys
import time
import warnings

import jax

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from _common import machine, time_call  # noqa: E402

import quadswitch_jax as qs  # noqa: E402
from quadswitch_jax import sweep as sw  # noqa: E402
from quadswitch_jax import tune  # noqa: E402

warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
GIB = 2.0**30


def _memory(compiled) -> dict:
    try:
        m = compiled.memory_analysis()
        total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes
        return {"peak_gib": total / GIB, "temp_gib": m.temp_size_in_bytes / GIB}
    except Exception as err:  # backends without memory analysis
        return {"peak_gib": None, "error": str(err)}


def _rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / GIB


def measure(base, batch, t_final, dt, repeats, mem_limit_gib):
    # the sweep's default variants (masses and inertias +-20 %); only the vehicle batched, as before
    spec = sw.validate_spec(sw.spec_from_dict(sw.DEFAULT_SPEC), base, qs.paper_config())
    variants = dataclasses.replace(base, vehicle=tune.sample_pool(spec, base, 0, batch).vehicle)
    params = tune.to_unconstrained(base.gains)
    spec = tune.LossSpec()
    out = {"batch": batch, "t_final_s": t_final, "dt_s": dt, "steps": int(round(t_final / dt))}
    cfg = tune.tune_config(t_final=t_final, dt=dt, checkpoint=False)
    out["save_every"] = cfg.save_every
    t0 = time.perf_counter()
    fwd = jax.jit(tune.batch_loss, static_argnames=("config", "spec")).lower(params, variants, base, cfg, spec).compile()
    out["forward"] = {"compile_s": time.perf_counter() - t0, **_memory(fwd)}
    out["forward"].update(time_call(fwd, params, variants, base, repeats=repeats))
    grad_fn = jax.jit(jax.value_and_grad(tune.batch_loss, has_aux=True), static_argnames=("config", "spec"))
    for remat in (False, True):
        cfg = tune.tune_config(t_final=t_final, dt=dt, checkpoint=remat)
        t0 = time.perf_counter()
        compiled = grad_fn.lower(params, variants, base, cfg, spec).compile()
        rec = {"compile_s": time.perf_counter() - t0, **_memory(compiled)}
        fits = rec["peak_gib"] is None or rec["peak_gib"] < mem_limit_gib
        if fits:
            rec.update(time_call(compiled, params, variants, base, repeats=repeats))
            rec["ratio_to_forward"] = rec["median_s"] / out["forward"]["median_s"]
        else:
            rec["skipped"] = f"estimated peak {rec['peak_gib']:.1f} GiB > --mem-limit-gib {mem_limit_gib}"
        out["gradient_remat" if remat else "gradient_no_remat"] = rec
        del compiled
    out["max_rss_gib"] = _rss_gib()
    print(f"batch {batch:4d}, {t_final:g} s: forward {out['forward']['median_s']:.3f} s; grad/forward "
          f"{out['gradient_no_remat'].get('ratio_to_forward', float('nan')):.2f} (no remat, "
          f"{out['gradient_no_remat']['peak_gib'] or float('nan'):.3f} GiB), "
          f"{out['gradient_remat'].get('ratio_to_forward', float('nan')):.2f} (remat, "
          f"{out['gradient_remat']['peak_gib'] or float('nan'):.3f} GiB)", file=sys.stderr)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--t-finals", type=float, nargs="+", default=[10.0, 60.0])
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--mem-limit-gib", type=float, default=24.0, help="run a gradient only if its estimate fits")
    ap.add_argument("--quick", action="store_true", help="batch 4, 16 over 1 s, 2 repeats")
    ap.add_argument("--x64", action="store_true")
    ap.add_argument("--json", help="also write the JSON object here")
    args = ap.parse_args(argv)
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    if args.quick:
        args.batches, args.t_finals, args.repeats = [4, 16], [1.0], 2
    base = qs.paper_scenario()
    result = {"machine": machine(), "dtype": str(base.vehicle.mass.dtype), "integrator": tune.tune_config().integrator,
              "memory": "XLA memory_analysis of the compiled executable: arguments + outputs + temporaries",
              "runs": [measure(base, b, t, args.dt, args.repeats, args.mem_limit_gib)
                       for t in args.t_finals for b in args.batches]}
    text = json.dumps(result, indent=1)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)


if __name__ == "__main__":
    main()
