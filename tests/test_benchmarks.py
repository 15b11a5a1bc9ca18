"""The benchmark scripts' measuring functions, run at toy sizes, so that an API change or a new
validation rule cannot break a benchmark unseen (their timings are never asserted)."""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import jax
import numpy as np

import quadswitch_jax as qs

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def _load(name):
    if str(BENCH) not in sys.path:
        sys.path.insert(0, str(BENCH))  # the scripts import their shared helpers (_common, throughput)
    spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _sane(rate):
    assert np.isfinite(rate) and rate > 0


def test_throughput_measure_batch_and_flop_count():
    tp = _load("throughput")
    base = qs.paper_scenario()
    config = qs.paper_config(t_final=0.01, save_every=10)
    row = tp.measure_batch(base, config, 8, 1, jax.devices())
    assert row["batch"] == 8 and row["steps"] == 10
    _sane(row["variant_steps_per_s"])
    flops = tp.useful_flops(base, config, batch=4)
    # a closed-loop step is hundreds of flops per variant (780 with RK2, 1133 with RK4 on the paper scenario)
    assert 300 < flops["useful_flops_per_variant_step"] < 3000


def test_sweep_point_with_a_horizon_shorter_than_the_default_transient():
    sweep_bench = _load("sweep")
    p = sweep_bench.point(8, 0.2, 8, 1)  # T = 0.2 s < the default 5 s transient: the point lowers it
    assert p["n_variants"] == 8 and p["metrics_start_s"] == 0.1 and p["n_diverged"] == 0
    _sane(p["variants_per_s"])


def test_gradient_measure():
    grad = _load("gradient")
    out = grad.measure(qs.paper_scenario(), 2, 0.02, 1e-3, 1, 24.0)
    for key in ("gradient_no_remat", "gradient_remat"):
        assert out[key]["ratio_to_forward"] > 0 and out[key]["peak_gib"] > 0


def test_ablation_rows_build_and_run():
    ablation = _load("ablation")
    base = qs.paper_scenario()
    for name, options, observer in ablation.ROWS:
        config = dataclasses.replace(qs.paper_config(t_final=0.005, save_every=5), **options)
        qs.validate_config(config)
        row = ablation.measure(base, config, observer, 4, 1)
        _sane(row["variant_steps_per_s"])
