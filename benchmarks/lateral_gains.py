"""Grid study behind the default outer-loop gains of ``LateralParams`` (``SimConfig.lateral``).

For every (Kp, Kd) of a grid, the 60 s paper scenario with the outer loop on, vmapped over the grid,
for the switched adaptive controller and the PD baseline: the largest horizontal distance from the
hold point after the 5 s transient, the final distance, the largest tilt and the RMS height error.
The attitude loop with the paper's phase-3 inertia is slow (about 0.35 rad/s), so the outer loop
must be slower still; gains much above Kp = 0.05 excite it.

    python benchmarks/lateral_gains.py [--quick] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from _common import machine

import quadswitch_jax as qs


def study(controller: str, kps, kds, t_final: float) -> list[dict]:
    base = qs.paper_scenario()
    grid = list(itertools.product(kps, kds))
    lat = qs.LateralParams(position_ref=jnp.zeros((len(grid), 2)), kp=jnp.asarray([[a, a] for a, _ in grid]),
                           kd=jnp.asarray([[b, b] for _, b in grid]), max_tilt=jnp.full(len(grid), 0.2))
    cfg = qs.paper_config(t_final=t_final, save_every=100, controller=controller, lateral=True)
    res = jax.jit(lambda s: qs.rollout_batch(s, cfg, base))(dataclasses.replace(base, lateral=lat))
    t = np.asarray(res.trajectory.t[0])
    late = t >= cfg.metrics_start
    pos = np.asarray(res.trajectory.state.plant.position)[:, late]
    tilt = np.abs(np.asarray(res.trajectory.state.plant.euler)[:, late, :2]).max(axis=(1, 2))
    xy = np.linalg.norm(pos[..., :2], axis=-1)
    rms = np.asarray(qs.rms_error(res.metrics))
    return [{"controller": controller, "kp": a, "kd": b, "max_distance_m": float(xy[i].max()),
             "final_distance_m": float(xy[i, -1]), "max_tilt_rad": float(tilt[i]), "rms_e_z_m": float(rms[i, 0]),
             "diverged": bool(res.final.diverged[i])} for i, (a, b) in enumerate(grid)]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a 3 x 2 grid over 20 s")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
    kps, kds, t_final = ((0.01, 0.02, 0.1), (0.2, 1.0), 20.0) if args.quick else \
        ((0.01, 0.02, 0.05, 0.1, 0.25), (0.1, 0.2, 0.4, 1.0), 60.0)
    rows = [r for c in ("switched_adaptive", "pd") for r in study(c, kps, kds, t_final)]
    print(f"{'controller':18} {'Kp':>5} {'Kd':>4} {'max |xy| m':>10} {'final m':>8} {'max tilt rad':>12} {'RMS e_z cm':>10}")
    for r in rows:
        print(f"{r['controller']:18} {r['kp']:5g} {r['kd']:4g} {r['max_distance_m']:10.2f} {r['final_distance_m']:8.2f} "
              f"{r['max_tilt_rad']:12.3f} {r['rms_e_z_m'] * 100:10.2f}" + ("  DIVERGED" if r["diverged"] else ""))
    out = {"t_final_s": t_final, "machine": machine(), "results": rows}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    print(json.dumps({"t_final_s": t_final, "n": len(rows)}))


if __name__ == "__main__":
    main()
