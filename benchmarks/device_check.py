"""One short check of a machine's accelerator (or CPU): the numbers issue 15 asks of a GPU, as JSON.

Prints (and with ``--json`` writes) one object:

* ``closed_loop``: the metrics-only closed-loop rollout of the paper scenario (float32, RK2, dt = 1 ms,
  1 s horizon) at 4096, 65536 and 10^6 variants on the default device: compile time apart, median of
  ``--repeats`` runs, variant-steps/s (a size that does not fit is recorded with its error, not fatal);
* ``paper_sweep``: ``run_sweep`` of the 60 s paper mission (default spec) at ``--sweep-n`` variants:
  variants/s, and the 10^6 x 60 s estimate from it;
* ``gradient``: the tuner's loss and its gradient (batch 256, 1 s): time and the gradient / forward ratio;
* ``targets``: the GPU targets of docs/benchmarks.md (>= 1e9 variant-steps/s at >= 10^6 variants; 10^6
  variants x 60 s in under 2 minutes), met or not, measured on what ran.

``--smoke`` runs every part at toy sizes (the test suite runs it on CPU, so that the script cannot rot
unseen); its numbers mean nothing. Usage: ``bash benchmarks/device_check.sh [--json out.json]``.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
import warnings
from pathlib import Path

import jax

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _common import emit_json  # noqa: E402

TARGET_STEPS_PER_S = 1e9
TARGET_MILLION_60S_S = 120.0


def _load(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"bench_{name}", HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def device_info() -> dict:
    d = jax.devices()[0]
    info = {"backend": jax.default_backend(), "device_kind": getattr(d, "device_kind", str(d)), "device_count": len(jax.devices()),
            "jax": jax.__version__, "python": platform.python_version(), "processor": platform.processor() or platform.machine()}
    try:
        stats = d.memory_stats() or {}
        info["memory_limit_bytes"] = stats.get("bytes_limit")
    except Exception:  # noqa: BLE001 -- backends without memory statistics
        pass
    return info


def closed_loop(batches, t_final: float, repeats: int) -> list[dict]:
    import quadswitch_jax as qs

    tp = _load("throughput")
    base = qs.paper_scenario()
    config = qs.paper_config(t_final=t_final, save_every=max(1, int(round(t_final / 1e-3))))
    rows = []
    for b in batches:
        try:
            rows.append(tp.measure_batch(base, config, b, repeats, jax.devices()[:1]))
        except Exception as err:  # noqa: BLE001 -- e.g. RESOURCE_EXHAUSTED at 10^6 on a small device
            rows.append({"batch": b, "error": f"{type(err).__name__}: {str(err)[:300]}"})
        print(f"closed loop, batch {b}: " + (f"{rows[-1]['variant_steps_per_s']:.3g} variant-steps/s"
                                            if "error" not in rows[-1] else rows[-1]["error"]), file=sys.stderr)
    return rows


def paper_sweep(n: int, t_final: float) -> dict:
    import quadswitch_jax as qs
    from quadswitch_jax import sweep as sw

    spec = sw.spec_from_dict(sw.DEFAULT_SPEC)
    config = qs.paper_config(t_final=t_final, metrics_start=min(5.0, 0.5 * t_final))
    t0 = time.perf_counter()
    res = sw.run_sweep(spec, n, 0, config, progress=False)
    wall = time.perf_counter() - t0
    s = res.summary
    rate = s["variants_per_s"]
    out = {"n_variants": n, "t_final_s": t_final, "block_width": s["block_width"], "chunk_size": s["chunk_size"],
           "compile_s": s["compile_time_s"], "wall_s": wall, "variants_per_s": rate,
           "variant_steps_per_s": rate * config.n_steps if rate else None, "n_diverged": s["n_diverged"]}
    out["estimate_million_60s_s"] = 1e6 * 60.0 / t_final / rate if rate else None
    print(f"paper sweep, {n} x {t_final:g} s: {rate or 0:.4g} variants/s", file=sys.stderr)
    return out


def gradient(batch: int, t_final: float) -> dict:
    import quadswitch_jax as qs

    out = _load("gradient").measure(qs.paper_scenario(), batch, t_final, 1e-3, 2, 64.0)
    print(f"gradient, batch {batch} x {t_final:g} s: done", file=sys.stderr)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--smoke", action="store_true", help="toy sizes, to check that the script runs (numbers meaningless)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sweep-n", type=int, default=65536, help="variants of the 60 s paper sweep (default 65536)")
    ap.add_argument("--json", help="also write the JSON object here")
    args = ap.parse_args(argv)
    import quadswitch_jax as qs

    warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
    if args.smoke:
        batches, t_loop, sweep_n, sweep_t, grad_batch, grad_t, repeats = [4, 8], 0.01, 8, 0.2, 2, 0.02, 1
    else:
        batches, t_loop, sweep_n, sweep_t, grad_batch, grad_t, repeats = ([4096, 65536, 1_000_000], 1.0, args.sweep_n,
                                                                          60.0, 256, 1.0, args.repeats)
    out = {"smoke": args.smoke, "machine": device_info(), "dtype": "float32", "integrator": qs.SimConfig().integrator,
           "dt_s": 1e-3}
    out["closed_loop"] = closed_loop(batches, t_loop, repeats)
    out["paper_sweep"] = paper_sweep(sweep_n, sweep_t)
    out["gradient"] = gradient(grad_batch, grad_t)
    big = [r for r in out["closed_loop"] if "error" not in r and r["batch"] >= 1_000_000]
    best = max((r["variant_steps_per_s"] for r in big), default=None)
    est = out["paper_sweep"]["estimate_million_60s_s"]
    out["targets"] = {
        "closed_loop_1e9_at_1e6": {"target": TARGET_STEPS_PER_S, "measured": best, "met": best is not None and best >= TARGET_STEPS_PER_S},
        "million_x_60s_under_2_min": {"target_s": TARGET_MILLION_60S_S, "estimate_s": est,
                                      "met": est is not None and est <= TARGET_MILLION_60S_S},
    }
    emit_json(out, args.json)
    print("\n| part | size | result |\n|---|---|---|", file=sys.stderr)
    for r in out["closed_loop"]:
        print(f"| closed loop {t_loop:g} s | {r['batch']} | " + (f"{r['variant_steps_per_s']:.3g} variant-steps/s, "
              f"compile {r['compile_s']:.1f} s" if "error" not in r else r["error"][:60]) + " |", file=sys.stderr)
    p = out["paper_sweep"]
    print(f"| paper sweep {sweep_t:g} s | {p['n_variants']} | {p['variants_per_s'] or 0:.4g} variants/s; 10^6 x 60 s in "
          f"{est or float('nan'):.3g} s |", file=sys.stderr)
    return out


if __name__ == "__main__":
    main()
