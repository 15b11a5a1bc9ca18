"""Stability and accuracy study that fixes the default step dt and boundary layer varpi.

Three parts, all on the paper scenario in float64:

1. stability: for each varpi and integrator (RK2, the default, and RK4), the largest dt on a grid at
   which the 60 s run stays bounded;
2. accuracy: the tracking error at each dt against dt = 5e-5 (same control law, a 20 kHz controller),
   and the integrators (RK4, RK2, Euler) at dt against RK4 with 16 plant substeps at the same dt
   (same sampled controller, so only the plant integration error remains);
3. robustness of varpi: the fraction of +-20 % mass/inertia variants that diverge at each varpi.

Prints one JSON object (and a table to stderr). ``--quick`` runs a reduced version (< 2 min).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadswitch_jax as qs  # noqa: E402

warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)


def run(scenario, **cfg):
    config = qs.paper_config(**cfg)
    return qs.simulate(scenario, config)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", help="also write the JSON here")
    args = ap.parse_args(argv)
    t_final = 20.0 if args.quick else 60.0
    out = {"t_final_s": t_final, "dtype": "float64"}
    save_dt = 0.04

    varpis = [0.01, 0.03, 0.1]
    grid = [2.5e-4, 5e-4, 1e-3, 2e-3, 3e-3, 4e-3, 5e-3, 6e-3, 8e-3]
    stability = {}
    for varpi in varpis:
        s = qs.paper_scenario(boundary_layer=varpi)
        for integrator in ("rk2", "rk4"):
            ok = [dt for dt in grid
                  if not bool(run(s, dt=dt, t_final=t_final, integrator=integrator,
                                  save_every=max(1, round(save_dt / dt))).metrics.diverged)]
            unstable = [dt for dt in grid if dt not in ok]
            stability.setdefault(str(varpi), {})[integrator] = {
                "largest_stable_dt": max(ok) if ok else None, "smallest_unstable_dt": min(unstable) if unstable else None}
    out["stability"] = stability

    s = qs.paper_scenario()
    ref = run(s, dt=5e-5, t_final=t_final, save_every=round(save_dt / 5e-5)).trajectory.error
    accuracy = []
    for dt in [2.5e-4, 5e-4, 1e-3, 2e-3, 4e-3]:
        e = run(s, dt=dt, t_final=t_final, save_every=round(save_dt / dt)).trajectory.error
        diff = np.abs(np.asarray(e) - np.asarray(ref)).max(axis=0)
        accuracy.append({"dt": dt, "max_dev_z_m": float(diff[0]), "max_dev_attitude_deg": float(np.degrees(diff[1:].max()))})
    out["accuracy_vs_dt_5e-5"] = accuracy

    dt = 1e-3
    fine = run(s, dt=dt, substeps=16, integrator="rk4", t_final=t_final, save_every=40).trajectory.error
    integ = []
    for name in ["rk4", "rk2", "euler"]:
        e = run(s, dt=dt, integrator=name, t_final=t_final, save_every=40).trajectory.error
        diff = np.abs(np.asarray(e) - np.asarray(fine)).max(axis=0)
        integ.append({"integrator": name, "dt": dt, "max_dev_z_m": float(diff[0]),
                      "max_dev_attitude_deg": float(np.degrees(diff[1:].max()))})
    out["integrators_vs_rk4x16"] = integ

    n_var = 64 if args.quick else 256
    rng = np.random.default_rng(0)
    robust = {}
    for varpi in varpis:
        base = qs.paper_scenario(boundary_layer=varpi)
        scale_m = rng.uniform(0.8, 1.2, (n_var, 3))
        scale_i = rng.uniform(0.8, 1.2, (n_var, 3, 3))
        vehicles = dataclasses.replace(
            base.vehicle,
            mass=jnp.asarray(np.asarray(base.vehicle.mass) * scale_m),
            inertia=jnp.asarray(np.asarray(base.vehicle.inertia) * scale_i),
        )
        config = qs.paper_config(dt=2.5e-4, t_final=t_final, save_every=4000)
        qs.validate_config(config)

        batch = dataclasses.replace(base, vehicle=vehicles)
        qs.validate_scenario(batch)
        run_batch = jax.jit(qs.rollout_batch, static_argnames="config")
        diverged = np.asarray(run_batch(batch, config, base).metrics.diverged)
        robust[str(varpi)] = {"n_variants": n_var, "n_diverged": int(diverged.sum()), "dt": 2.5e-4}
    out["payload_pm20pct_divergence"] = robust

    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    print("\nvarpi  integrator  largest stable dt  smallest unstable dt  diverged(+-20%, default integrator)", file=sys.stderr)
    for v in varpis:
        rb = robust[str(v)]
        for integrator, st in stability[str(v)].items():
            print(f"{v:<6} {integrator:<11} {st['largest_stable_dt']!s:<18} {st['smallest_unstable_dt']!s:<20} "
                  f"{rb['n_diverged']}/{rb['n_variants']}", file=sys.stderr)


if __name__ == "__main__":
    t0 = time.time()
    main()
    print(f"step study took {time.time() - t0:.0f} s", file=sys.stderr)
