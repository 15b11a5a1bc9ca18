"""Where the closed-loop step's time goes: the same batched run with parts of the loop swapped out.

Each row is the 60 s paper scenario's step at batch 4096 (float32, dt = 1 ms, one device, medians of 3,
compile apart), with one change against the default: the integrator (RK2, the default, -> RK4 or
Euler: the cost of plant stages), the controller (the PD baseline: no adaptive laws, no robust term), the observer (none:
no streaming metrics), and the realism options (sensor noise, rotors, rigid body, outer loop). Time per
variant-step differences between rows attribute the cost; they are measured in one run, so ratios are
comparable.

    python benchmarks/ablation.py [--batch 4096] [--t-final 1] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
import warnings

import jax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _common import machine, time_call  # noqa: E402
from throughput import batched_variants  # noqa: E402

import quadswitch_jax as qs  # noqa: E402
from quadswitch_jax.sim.scenarios import realistic_sensors  # noqa: E402

NULL = qs.Observer(lambda scenario, config: (), lambda carry, sample, scenario, config: carry)
"""An observer that records nothing (what the streaming metrics cost)."""

ROWS = (
    ("default (RK2, switched adaptive, metrics)", {}, None),
    ("integrator rk4", {"integrator": "rk4"}, None),
    ("integrator euler", {"integrator": "euler"}, None),
    ("controller pd", {"controller": "pd"}, None),
    ("no observer", {}, NULL),
    ("sensors noisy (realistic)", {"sensors": "noisy"}, None),
    ("actuation rotors", {"actuation": "rotors"}, None),
    ("plant rigid_body", {"plant": "rigid_body"}, None),
    ("lateral loop", {"lateral": True}, None),
)


def lowered(base, config, observer, batch):
    """One row's batched rollout (final state only), traced and lowered for XLA, and its batch."""
    scn = batched_variants(base, batch)
    if config.sensors == "noisy":
        scn = dataclasses.replace(scn, sensor=realistic_sensors())
    single = dataclasses.replace(base, sensor=scn.sensor)
    obs = qs.STANDARD if observer is None else observer
    return jax.jit(lambda s: qs.rollout_batch(s, config, single, obs).final).lower(scn), scn


def measure(base, config, observer, batch, repeats):
    t0 = time.perf_counter()
    low, scn = lowered(base, config, observer, batch)
    compiled = low.compile()
    compile_s = time.perf_counter() - t0
    timing = time_call(compiled, scn, repeats=repeats)
    per_step_ns = timing["median_s"] / (batch * config.n_steps) * 1e9
    return {"compile_s": compile_s, **timing, "ns_per_variant_step": per_step_ns,
            "variant_steps_per_s": 1e9 / per_step_ns}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--t-final", type=float, default=1.0, help="horizon of the timed runs (s)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
    base = qs.paper_scenario()
    rows = []
    for name, options, observer in ROWS:
        config = qs.paper_config(t_final=args.t_final, save_every=int(round(args.t_final / 1e-3)), **options)
        rows.append({"row": name, "options": options, **measure(base, config, observer, args.batch, args.repeats)})
    ref = rows[0]["ns_per_variant_step"]
    print(f"batch {args.batch}, {args.t_final:g} s per run, medians of {args.repeats}, one device")
    print(f"{'row':44} {'ns/variant-step':>15} {'vs default':>10} {'variant-steps/s':>15} {'compile s':>9}")
    for r in rows:
        print(f"{r['row']:44} {r['ns_per_variant_step']:15.1f} {r['ns_per_variant_step'] - ref:+10.1f} "
              f"{r['variant_steps_per_s']:15.3e} {r['compile_s']:9.2f}")
    out = {"machine": machine(), "batch": args.batch, "t_final_s": args.t_final, "rows": rows}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    print(json.dumps({"default_variant_steps_per_s": rows[0]["variant_steps_per_s"]}))


if __name__ == "__main__":
    main()
