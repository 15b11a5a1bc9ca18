"""Interleaved A/B timing of the closed loop: this working tree (A) against another revision (B).

A same-run ratio, as the project quotes speed-ups: B is exported from git (``--baseline REF``, default
``main``) into a temporary directory, then A and B are timed in alternating fresh processes, ``--rounds``
times in the order A B B A A B ... (so a drift of the machine's speed falls on both), each process
compiling apart and timing the median of ``--repeats`` calls. Both sides run the same measuring code,
below, through the public API only (``paper_scenario``, ``paper_config``, ``rollout_batch``), so a
change to the benchmark scripts cannot bias the ratio.

Prints a JSON object (the per-round rates of both, their medians, the ratio of medians and the median
of the per-round ratios A/B) and a table. ``--measure gradient`` times instead the tuner-side costs through
``tune``'s public API: the tracking cost's forward and ``value_and_grad`` without remat and the mission
objective's ``value_and_grad`` (the tuner's remat), at ``--batch`` variants over ``--t-final`` seconds, with
each part's speed-up B/A.

    python benchmarks/ab.py --baseline main --batch 4096 --rounds 5
    python benchmarks/ab.py --baseline main --measure gradient --batch 256 --t-final 10 --rounds 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

MEASURE = r"""
import json, sys, time, warnings
import numpy as np
import jax, jax.numpy as jnp
import dataclasses
import quadswitch_jax as qs
warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
batch, t_final, repeats, integrator = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
base = qs.paper_scenario()
rng = np.random.default_rng(0)
v = base.vehicle
vehicle = dataclasses.replace(v, mass=jnp.asarray(np.asarray(v.mass) * rng.uniform(0.9, 1.1, (batch, 3)), v.mass.dtype),
                              inertia=jnp.asarray(np.asarray(v.inertia) * rng.uniform(0.9, 1.1, (batch, 3, 3)), v.inertia.dtype))
scn = dataclasses.replace(base, vehicle=vehicle)
config = qs.paper_config(t_final=t_final, save_every=max(1, int(round(t_final / 1e-3))), integrator=integrator)
fn = jax.jit(lambda s: qs.rollout_batch(s, config, base).metrics)
t0 = time.perf_counter()
compiled = fn.lower(scn).compile()
compile_s = time.perf_counter() - t0
jax.block_until_ready(compiled(scn))
times = []
for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(scn))
    times.append(time.perf_counter() - t0)
import statistics
med = statistics.median(times)
print(json.dumps({"compile_s": compile_s, "median_s": med, "times_s": times,
                  "variant_steps_per_s": batch * config.n_steps / med, "steps": config.n_steps,
                  "module": qs.__file__}))
"""

MEASURE_GRADIENT = r"""
import dataclasses, json, statistics, sys, time, warnings
import jax, jax.numpy as jnp
import quadswitch_jax as qs
from quadswitch_jax import sweep as sw, tune
warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
batch, t_final, repeats = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
base = qs.paper_scenario()
spec = sw.validate_spec(sw.spec_from_dict(sw.DEFAULT_SPEC), base, qs.paper_config())
variants = dataclasses.replace(base, vehicle=tune.sample_pool(spec, base, 0, batch).vehicle)
params = tune.to_unconstrained(base.gains)
def run(fn, args, static):
    t0 = time.perf_counter()
    compiled = jax.jit(lambda *a: fn(*a, **static)).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return {"compile_s": compile_s, "median_s": statistics.median(times), "times_s": times}
out = {"batch": batch, "t_final_s": t_final, "module": qs.__file__}
cfg = tune.tune_config(t_final=t_final, checkpoint=False)
static = {"config": cfg, "spec": tune.LossSpec()}
out["forward"] = run(tune.batch_loss, (params, variants, base), static)
out["gradient"] = run(jax.value_and_grad(tune.batch_loss, has_aux=True), (params, variants, base), static)
mission = tune.mission_config(qs.paper_config(t_final=t_final))
reference = tune.variant_metrics(variants, base, mission)[0]
mstatic = {"config": mission, "spec": tune.MissionLoss()}
out["mission_gradient"] = run(jax.value_and_grad(tune.mission_loss, has_aux=True), (params, variants, jnp.asarray(reference), base), mstatic)
out["gradient_to_forward"] = out["gradient"]["median_s"] / out["forward"]["median_s"]
out["variant_steps_per_s"] = batch * cfg.n_steps / out["gradient"]["median_s"]
out["compile_s"] = out["gradient"]["compile_s"]
print(json.dumps(out))
"""


def export(ref: str, into: Path) -> Path:
    """The tree of git revision ``ref`` as files under ``into`` (``git archive``; no worktree left behind)."""
    rev = subprocess.run(["git", "rev-parse", "--verify", ref + "^{commit}"], cwd=ROOT, capture_output=True, text=True)
    if rev.returncode != 0:
        raise SystemExit(f"--baseline {ref!r} is not a git revision of {ROOT}: {rev.stderr.strip()}")
    archive = into / "b.tar"
    subprocess.run(["git", "archive", "--format=tar", "-o", str(archive), rev.stdout.strip()], cwd=ROOT, check=True)
    tree = into / "b"
    with tarfile.open(archive) as t:
        t.extractall(tree, filter="data")
    return tree


def run_side(tree: Path, args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), XLA_FLAGS=f"--xla_force_host_platform_device_count={args.host_devices}")
    env.pop("JAX_ENABLE_X64", None)
    script = MEASURE_GRADIENT if args.measure == "gradient" else MEASURE
    proc = subprocess.run([sys.executable, "-c", script, str(args.batch), str(args.t_final), str(args.repeats),
                           args.integrator], cwd=tree, env=env, capture_output=True, text=True, timeout=3600)
    if proc.returncode != 0:
        raise SystemExit(f"the measurement failed in {tree}:\n{proc.stderr[-3000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if not Path(out["module"]).resolve().is_relative_to(tree.resolve()):
        raise SystemExit(f"the measurement in {tree} imported {out['module']}, not that tree's package")
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="main", help="git revision B (default main)")
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--t-final", type=float, default=1.0)
    ap.add_argument("--rounds", type=int, default=5, help="processes per side, alternated")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per process (median)")
    ap.add_argument("--host-devices", type=int, default=1, help="XLA host devices (the batch runs on the first)")
    ap.add_argument("--integrator", default="rk2")
    ap.add_argument("--measure", choices=["closed_loop", "gradient"], default="closed_loop",
                    help="closed_loop: rollout_batch's rate; gradient: value_and_grad of the tracking cost "
                         "(no remat) and of the mission objective (the tuner's remat), with their forward")
    ap.add_argument("--json", help="also write the JSON object here")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import emit_json, machine

    with tempfile.TemporaryDirectory() as d:
        b_tree = export(args.baseline, Path(d))
        sides = {"A": ROOT, "B": b_tree}
        runs = {"A": [], "B": []}
        order = [("A", "B") if r % 2 == 0 else ("B", "A") for r in range(args.rounds)]
        for r, pair in enumerate(order):
            for side in pair:
                runs[side].append(run_side(sides[side], args))
                print(f"round {r + 1}/{args.rounds} {side}: {runs[side][-1]['variant_steps_per_s']:.3g} variant-steps/s",
                      file=sys.stderr)
    rate = {s: [x["variant_steps_per_s"] for x in runs[s]] for s in runs}
    med = {s: statistics.median(rate[s]) for s in rate}
    out = {"machine": machine(), "measure": args.measure, "baseline": args.baseline, "batch": args.batch, "t_final_s": args.t_final,
           "integrator": args.integrator, "rounds": args.rounds, "repeats": args.repeats, "order": order,
           "A": runs["A"], "B": runs["B"], "median_variant_steps_per_s": med,
           "ratio_of_medians": med["A"] / med["B"],
           "median_of_round_ratios": statistics.median(a / b for a, b in zip(rate["A"], rate["B"])),
           "compile_s_median": {s: statistics.median(x["compile_s"] for x in runs[s]) for s in runs}}
    if args.measure == "gradient":  # wall times of each part, and the speed-up B/A of each
        for part in ("forward", "gradient", "mission_gradient"):
            t = {side: statistics.median(x[part]["median_s"] for x in runs[side]) for side in runs}
            out[f"{part}_median_s"] = t
            out[f"{part}_speedup"] = t["B"] / t["A"]
        out["gradient_to_forward_median"] = {side: statistics.median(x["gradient_to_forward"] for x in runs[side])
                                             for side in runs}
    emit_json(out, args.json)
    print(f"\n| side | median variant-steps/s | compile |\n|---|---|---|\n"
          f"| A (working tree) | {med['A']:.3g} | {out['compile_s_median']['A']:.1f} s |\n"
          f"| B ({args.baseline}) | {med['B']:.3g} | {out['compile_s_median']['B']:.1f} s |\n"
          f"A/B: {out['ratio_of_medians']:.3f} (ratio of medians), {out['median_of_round_ratios']:.3f} (median of "
          f"round ratios)", file=sys.stderr)
    return out


if __name__ == "__main__":
    main()
