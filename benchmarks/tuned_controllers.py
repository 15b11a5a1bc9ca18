"""Every controller tuned alike, then compared on the same variants (the tuner's issue: tuned vs tuned).

For each controller: ``quadswitch tune --controller C`` with the same settings, spec, seed and budget
(the defaults unless given), then ``quadswitch sweep --controller C --gains <its tuned gains>`` on the
same N variants (seed --sweep-seed), and the comparison table of the sweep summaries. Prints one JSON
object (rows of the table, wall times, the machine) and the Markdown table to stderr.

    python benchmarks/tuned_controllers.py --out runs/tuned-cmp --n 10000 --host-devices 2
    python benchmarks/tuned_controllers.py --quick          # a few steps and variants, to check it runs
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine  # noqa: E402

CONTROLLERS = ("switched_adaptive", "single_mode_adaptive", "pd", "pid")


def _run(args: list[str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "quadswitch_jax", *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"quadswitch {' '.join(args)} failed:\n{proc.stderr[-3000:]}")
    return time.perf_counter() - t0


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/tuned-controllers"))
    ap.add_argument("--n", type=int, default=10000, help="variants of the comparison sweeps")
    ap.add_argument("--sweep-seed", type=int, default=0)
    ap.add_argument("--host-devices", type=int, default=None)
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--quick", action="store_true", help="a 3 s mission, 2 steps, 8 variants: checks that it runs")
    ap.add_argument("tune_args", nargs="*", help="extra arguments for every `quadswitch tune` (after --)")
    a = ap.parse_args(argv)
    names = a.controllers.split(",")
    extra = list(a.tune_args)
    devices = [] if a.host_devices is None else ["--host-devices", str(a.host_devices)]
    mission = []
    if a.quick:
        a.n = 8
        scenario = a.out / "mission.json"
        a.out.mkdir(parents=True, exist_ok=True)
        scenario.write_text(json.dumps({"plant_schedule": {"switch_times": [1.2, 2.2], "subsystems": [1, 2, 3]},
                                        "disturbance": {"pulse_start": 1.0, "pulse_width": 1.0},
                                        "config": {"t_final": 3.0, "dt": 2e-3, "metrics_start": 0.5}}))
        mission = ["--scenario", str(scenario)]
        extra += ["--n-train", "8", "--n-val", "4", "--n-test", "0", "--batch-size", "4", "--steps", "2",
                  "--eval-every", "2", "--no-step-check"]
    walls, summaries = {}, {}
    for name in names:
        tuned = a.out / f"tune_{name}"
        walls[f"tune_{name}_s"] = _run(["tune", "--controller", name, *mission, *extra, "--no-plots", "--quiet",
                                        "--out", str(tuned)])
        swept = a.out / f"sweep_{name}"
        walls[f"sweep_{name}_s"] = _run(["sweep", "--n", str(a.n), "--seed", str(a.sweep_seed), "--controller", name,
                                         "--gains", str(tuned / "tuned_gains.json"), *mission, *devices, "--no-plots",
                                         "--no-progress", "--out", str(swept)])
        summaries[name] = json.loads((swept / "summary.json").read_text())
    from quadswitch_jax.sweep import compare

    rows = compare.comparison_rows(summaries)
    print(compare.markdown_table(rows), file=sys.stderr)
    out = {"benchmark": "tuned_controllers", "machine": machine(), "n": a.n, "sweep_seed": a.sweep_seed,
           "tune_args": extra, "rows": rows, "wall_s": walls}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
