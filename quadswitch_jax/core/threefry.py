"""Counter-based normal draws written out as elementwise integer operations: the bits of JAX's default
generator (Threefry-2x32, ``jax_threefry_partitionable``), without the loop XLA lowers it to on CPU.

On CPU, JAX lowers each ``threefry2x32`` to a rolled ``while`` loop of 5 iterations (to keep the program
small). Inside a rollout's ``scan`` that is a loop of small kernels in every step for every draw, and the
batch-last evaluator cannot lay it out over the variants (it falls back to ``jax.vmap`` of the random
primitives). Here the 20 rounds are written out as uint32 adds, rotations and xors, so they fuse into the
step like the rest of it, one lane per variant. :func:`step_normals` returns exactly what
``jax.random.normal`` returns for the same key (``tests/test_realism.py`` checks it bit for bit over seeds,
steps and both float widths); a sensor-noise run is the same run as with ``jax.random``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import lax

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = np.uint32(0x1BD11BDA)


def _rotate_left(x, d: int):
    return lax.shift_left(x, np.uint32(d)) | lax.shift_right_logical(x, np.uint32(32 - d))


def threefry2x32(k1, k2, x1, x2):
    """The Threefry-2x32 block function (20 rounds) on uint32 arrays that broadcast together; ``(y1, y2)``."""
    ks = (k1, k2, k1 ^ k2 ^ _PARITY)
    x1, x2 = x1 + ks[0], x2 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x1 = x1 + x2
            x2 = x1 ^ _rotate_left(x2, r)
        x1 = x1 + ks[(i + 1) % 3]
        x2 = x2 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x1, x2


def _key(seed):
    """``jax.random.key(seed)``'s two words for an int32 seed."""
    return jnp.zeros((), jnp.uint32), lax.convert_element_type(seed, jnp.uint32)


def _fold_in(key, data):
    """``jax.random.fold_in(key, data)``: the hash of the counter (0, data)."""
    return threefry2x32(*key, jnp.zeros((), jnp.uint32), lax.convert_element_type(data, jnp.uint32))


def _split(key, n: int):
    """``jax.random.split(key, n)``, as n keys (partitionable: counter i is (0, i))."""
    y1, y2 = threefry2x32(*key, jnp.zeros(n, jnp.uint32), jnp.arange(n, dtype=jnp.uint32))
    return [(y1[i], y2[i]) for i in range(n)]


def _normal(key, n: int, dtype):
    """``jax.random.normal(key, (n,), dtype)``: uniform mantissa bits on [lo, 1), lo = nextafter(-1, 0), then
    sqrt(2) erf^-1. The uniform value m 2^-nmant is formed by a conversion (exact: m < 2^(nmant+1)) rather
    than a bitcast; it is the same number."""
    dtype = np.dtype(dtype)
    y1, y2 = threefry2x32(*key, jnp.zeros(n, jnp.uint32), jnp.arange(n, dtype=jnp.uint32))
    finfo = np.finfo(dtype)
    if finfo.bits == 64:
        bits = lax.shift_left(lax.convert_element_type(y1, jnp.uint64), np.uint64(32)) | lax.convert_element_type(y2, jnp.uint64)
    else:
        bits = y1 ^ y2
    mantissa = lax.shift_right_logical(bits, np.array(finfo.bits - finfo.nmant, bits.dtype))
    floats = lax.convert_element_type(mantissa, dtype) * np.array(2.0 ** -finfo.nmant, dtype)
    lo = np.nextafter(np.array(-1.0, dtype), np.array(0.0, dtype), dtype=dtype)
    hi = np.array(1.0, dtype)
    u = lax.max(lo, floats * (hi - lo) + lo)
    return lax.mul(np.array(np.sqrt(2), dtype), lax.erf_inv(u))


def step_normals(seed, step, sizes: tuple[int, ...], dtype) -> list:
    """Standard-normal draws of step ``step`` from an int32 ``seed``: one ``(n,)`` array per entry of ``sizes``,
    equal bit for bit to ``jax.random.normal(k_j, (n_j,), dtype)`` with
    ``k = jax.random.split(jax.random.fold_in(jax.random.key(seed), step), len(sizes))``."""
    keys = _split(_fold_in(_key(seed), step), len(sizes))
    return [_normal(k, n, dtype) for k, n in zip(keys, sizes)]
