"""The benchmark's jaxpr flop counter against hand counts (the roofline numbers rest on it)."""

import importlib.util
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

_path = Path(__file__).resolve().parent.parent / "benchmarks" / "_flops.py"
_spec = importlib.util.spec_from_file_location("_flops", _path)
flops = importlib.util.module_from_spec(_spec)
sys.modules["_flops"] = flops
_spec.loader.exec_module(flops)


def test_counts_elementwise_transcendental_reduction_and_dot():
    def f(x, y, m):
        a = x * 2.0 + y           # 2 ops x 8
        b = jnp.sin(a)            # 1 transcendental x 8
        c = jnp.sum(b * b)        # 8 mul + 8 (reduce over 8 inputs)
        d = m @ y                 # (3, 8) @ (8,): 2 * 3 * 8
        return c + jnp.sqrt(d)    # 3 sqrt, then 3 adds (broadcast c)

    x = y = jnp.ones(8)
    m = jnp.ones((3, 8))
    r = flops.count(jax.make_jaxpr(f)(x, y, m), transcendental_flops=10.0)
    assert r["transcendental_ops"] == 8 + 3
    assert r["flops"] == 16 + 8 * 10 + 8 + 8 + 48 + 3 * 10 + 3


def test_scan_body_counted_length_times():
    def f(x):
        return jax.lax.scan(lambda c, _: (c * 1.5 + 1.0, None), x, None, length=7)[0]

    r = flops.count(jax.make_jaxpr(f)(jnp.ones(4)))
    assert r["flops"] == 7 * 2 * 4
