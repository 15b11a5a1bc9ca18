"""Every controller tuned alike, then compared on the same variants (the tuner's issue: tuned vs tuned).

For each controller: ``quadswitch tune --controller C`` with the same settings, spec, seed and budget
(the defaults unless given), then ``quadswitch sweep --controller C --gains <its tuned gains>`` on the
same N variants (seed --sweep-seed), ideal and again under realistic sensing and rotors (``--realism on``,
the default: which controller wins on a vehicle that saturates), and the comparison tables of the sweep
summaries. Prints one JSON object (rows of the tables, each tune's verdict line, wall times, the machine)
and the Markdown tables to stderr.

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


def _verdict(evaluation: dict) -> dict:
    """The tune's verdicts in brief: each sweep's headline change and whether its guards hold, the margin."""
    def brief(v):
        return None if v is None else {"headline": v["headline"], "guards_hold": v["guards_hold"]}

    return {"ideal": brief(evaluation), "realistic": brief(evaluation.get("realistic")), "margin": evaluation.get("margin")}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/tuned-controllers"))
    ap.add_argument("--n", type=int, default=10000, help="variants of the comparison sweeps")
    ap.add_argument("--sweep-seed", type=int, default=0)
    ap.add_argument("--host-devices", type=int, default=None)
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--realism", choices=("on", "off"), default="on",
                    help="also compare on the same variants with --sensors realistic --actuation rotors")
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
    walls, summaries, verdicts = {}, {"ideal": {}, "realistic": {}}, {}
    models = {"ideal": []} | ({"realistic": ["--sensors", "realistic", "--actuation", "rotors"]} if a.realism == "on" else {})
    for name in names:
        tuned = a.out / f"tune_{name}"
        walls[f"tune_{name}_s"] = _run(["tune", "--controller", name, *mission, *extra, "--no-plots", "--quiet",
                                        "--out", str(tuned)])
        evaluation = tuned / "evaluation.json"
        verdicts[name] = _verdict(json.loads(evaluation.read_text())) if evaluation.exists() else None
        for model, options in models.items():
            swept = a.out / f"sweep_{name}_{model}"
            walls[f"sweep_{name}_{model}_s"] = _run(["sweep", "--n", str(a.n), "--seed", str(a.sweep_seed), "--controller",
                                                     name, "--gains", str(tuned / "tuned_gains.json"), *mission, *options,
                                                     *devices, "--no-plots", "--no-progress", "--out", str(swept)])
            summaries[model][name] = json.loads((swept / "summary.json").read_text())
    from quadswitch_jax.sweep import compare

    rows = {}
    for model in models:
        rows[model] = compare.comparison_rows(summaries[model])
        print(f"\n{model} (the same {a.n} variants, seed {a.sweep_seed})\n" + compare.markdown_table(rows[model]), file=sys.stderr)
    out = {"benchmark": "tuned_controllers", "machine": machine(), "n": a.n, "sweep_seed": a.sweep_seed,
           "tune_args": extra, "rows": rows, "verdicts": verdicts, "wall_s": walls}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
