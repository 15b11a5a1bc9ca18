"""The benchmark scripts' measuring functions, run at toy sizes, so that an API change or a new
validation rule cannot break a benchmark unseen (their timings are never asserted).

They run in a subprocess: the suite enables float64 (conftest), while the benchmarks measure the
float32 default, whose sin/cos take the polynomial path of ``fastmath``."""

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"

SMOKE = r"""
import dataclasses, importlib.util, json, sys, warnings
import jax, jax.numpy as jnp, numpy as np
import quadswitch_jax as qs
warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
sys.path.insert(0, sys.argv[1])  # the scripts import their shared helpers (_common, throughput)

def load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", f"{sys.argv[1]}/{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module

base = qs.paper_scenario()
assert base.vehicle.mass.dtype == jnp.float32
out = {}
tp = load("throughput")
config = qs.paper_config(t_final=0.01, save_every=10)
out["throughput"] = tp.measure_batch(base, config, 8, 1, jax.devices())
out["flops"] = tp.useful_flops(base, config, batch=256)  # traced only; shared time-only work / 256
out["sweep"] = load("sweep").point(8, 0.2, 8, 1)  # T = 0.2 s < the default 5 s transient
out["gradient"] = load("gradient").measure(base, 2, 0.02, 1e-3, 1, 24.0)
ablation = load("ablation")
out["ablation"], out["ablation_lowered"] = [], 0
for i, (name, options, observer) in enumerate(ablation.ROWS):
    cfg = dataclasses.replace(qs.paper_config(t_final=0.005, save_every=5), **options)
    qs.validate_config(cfg)
    if i in (0, len(ablation.ROWS) - 1):  # compiled and timed
        out["ablation"].append(ablation.measure(base, cfg, observer, 4, 1))
    else:  # traced and lowered only (what can break there does; XLA's compile of each is ~4 s)
        ablation.lowered(base, cfg, observer, 4)
        out["ablation_lowered"] += 1
out["outputs"] = load("outputs").measure(100, 1)
print(json.dumps(out, default=float))
"""


def _sane(rate):
    assert rate == rate and 0 < rate < float("inf")


def test_benchmark_measuring_functions_run_in_float32():
    proc = subprocess.run([sys.executable, "-c", SMOKE, str(BENCH)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    row = out["throughput"]
    assert row["batch"] == 8 and row["steps"] == 10
    _sane(row["variant_steps_per_s"])
    # the counter itself is pinned by hand counts (tests/test_flops.py); its total for the closed-loop step is a
    # measurement (docs/benchmarks.md quotes it from the script), so only its sanity is checked here
    _sane(out["flops"]["useful_flops_per_variant_step"])
    p = out["sweep"]
    assert p["n_variants"] == 8 and p["metrics_start_s"] == 0.1 and p["n_diverged"] == 0
    _sane(p["variants_per_s"])
    for key in ("gradient_no_remat", "gradient_remat"):
        assert out["gradient"][key]["ratio_to_forward"] > 0 and out["gradient"][key]["peak_gib"] > 0
    w = out["outputs"]
    assert w["rows"] == 100 and w["write_s_median"] > 0 and w["bytes"]["metrics.csv"] > 100 * w["columns"]
    assert len(out["ablation"]) == 2 and out["ablation_lowered"] == 7
    for r in out["ablation"]:
        _sane(r["variant_steps_per_s"])


def test_device_check_runs_in_smoke_mode_on_cpu(tmp_path):
    import os

    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHON=sys.executable)
    env.pop("JAX_ENABLE_X64", None)
    out = tmp_path / "device.json"
    proc = subprocess.run(["bash", str(BENCH / "device_check.sh"), "--smoke", "--json", str(out)], capture_output=True,
                          text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result == json.loads(proc.stdout)
    assert result["smoke"] and result["machine"]["backend"] == "cpu"
    assert [r["batch"] for r in result["closed_loop"]] == [4, 8]
    assert all(r["variant_steps_per_s"] > 0 for r in result["closed_loop"])
    assert result["paper_sweep"]["variants_per_s"] > 0 and result["paper_sweep"]["estimate_million_60s_s"] > 0
    assert result["gradient"]["gradient_remat"]["ratio_to_forward"] > 0
    # no 10^6 point in smoke mode: the throughput target is not met (not measured), and says so
    assert result["targets"]["closed_loop_1e9_at_1e6"] == {"target": 1e9, "measured": None, "met": False}
    assert "| paper sweep" in proc.stderr


def test_ab_mode_times_both_trees_alternately(tmp_path):
    root = BENCH.parent
    if not (root / ".git").exists():
        import pytest

        pytest.skip("not a git checkout: no revision to export as B")
    out = tmp_path / "ab.json"
    proc = subprocess.run([sys.executable, str(BENCH / "ab.py"), "--baseline", "HEAD", "--batch", "4", "--t-final", "0.01",
                           "--rounds", "2", "--repeats", "1", "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["order"] == [["A", "B"], ["B", "A"]] and len(r["A"]) == len(r["B"]) == 2
    assert str(root) in r["A"][0]["module"] and str(root) not in r["B"][0]["module"]  # B ran the exported tree
    for side in ("A", "B"):
        _sane(r["median_variant_steps_per_s"][side])
    _sane(r["ratio_of_medians"])


def test_ab_command_times_whole_commands_of_both_trees(tmp_path):
    """``ab_command.py`` on ``--help`` (both sides exported from HEAD): each side's fresh process imports its
    own tree (the script refuses to time a side that imports another), rounds alternate, and the JSON
    holds every wall time and the ratios; no command is refused before anything runs."""
    root = BENCH.parent
    if not (root / ".git").exists():
        import pytest

        pytest.skip("not a git checkout: no revision to export")
    out = tmp_path / "abc.json"
    proc = subprocess.run([sys.executable, str(BENCH / "ab_command.py"), "--baseline", "HEAD", "--candidate", "HEAD",
                           "--rounds", "2", "--json", str(out), "--", "--help"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["command"] == ["--help"] and r["order"] == [["A", "B"], ["B", "A"]]
    assert len(r["wall_s"]["A"]) == len(r["wall_s"]["B"]) == 2
    for side in ("A", "B"):
        _sane(r["median_wall_s"][side])
    _sane(r["speedup_ratio_of_medians"])
    assert "speed-up B/A" in proc.stderr
    bad = subprocess.run([sys.executable, str(BENCH / "ab_command.py"), "--baseline", "HEAD"], capture_output=True, text=True)
    assert bad.returncode == 2 and "give the command after --" in bad.stderr


def test_suite_compile_profile_counts_a_compile_after_a_cache_hit_as_a_load():
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_suite_compiles", BENCH / "suite_compiles.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    lines = ["t1\tjaxpr_trace_duration\tf\t0.5", "t1\tmiss\t-\t0", "t1\tbackend_compile_duration\tjit(f)\t2.0",
             "t2\thit\t-\t0", "t2\tbackend_compile_duration\tjit(f)\t0.25", "t2\tbackend_compile_duration\tjit(g)\t1.0",
             "t2\tjaxpr_to_mlir_module_duration\tjit(g)\t0.125", "a torn line"]
    agg = module.aggregate(lines)
    assert agg["tests"]["t1"] == {"compile_s": 2.0, "compiles": 1, "load_s": 0.0, "loads": 0, "trace_lower_s": 0.5}
    assert agg["tests"]["t2"] == {"compile_s": 1.0, "compiles": 1, "load_s": 0.25, "loads": 1, "trace_lower_s": 0.125}
    assert agg["programs"] == {"jit(f)": {"compile_s": 2.0, "compiles": 1, "tests": 1},
                               "jit(g)": {"compile_s": 1.0, "compiles": 1, "tests": 1}}
