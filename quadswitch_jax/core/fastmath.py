"""Numerics for the step on CPU: float32 sin/cos of the attitude angles as polynomials, and a stack
that vmap batches with the batch axis in front. Both found with a kernel-level profile of the RK4 step
(``jax.profiler.trace``, when RK4 was the default; gains in docs/benchmarks.md).

On CPU, XLA lowers ``jnp.sin``/``jnp.cos`` to an accurate routine that costs ~2.3 ns per element even
in a contiguous vector, and several times that inside the step's fused kernels, whose arrays have a
minor axis of 3 (one column per Euler angle) that the loop emitter cannot vectorise. Six of them per
plant evaluation made them the largest single cost of an RK4 step.

``sincos`` evaluates both from one argument reduction and two short polynomials, plain multiply-adds:
x = j pi/2 + r with |r| <= pi/4 (Cody-Waite: pi/2 split in three parts, so j pi/2 is exact for
|x| < 2**13 pi/2), then the minimax polynomials of Cephes' ``sinf``/``cosf`` on [-pi/4, pi/4] and the
quadrant swap. Error against float64 ``numpy.sin``: < 1.2e-7 absolute (about 1.5 ulp near 1) for
|x| <= 1e4, tested (``jnp.sin`` in float32: 3e-8). Its derivative is defined (``custom_jvp``) as
(cos x, -sin x) dx from the same two values (stored as residuals in reverse mode, no extra
evaluation), as accurate as they are, instead of the derivative of the polynomials (tested against
the float64 derivative).

Float64 arrays (``jax_enable_x64``, the reference and gradient checks) take ``jnp.sin``/``jnp.cos``:
the polynomials are accurate to float32 only. So does a process whose default backend is not CPU
(``jax.default_backend()`` at trace time; a CPU computation inside a GPU process therefore takes them too;
``jax.lax.platform_dependent`` would choose per lowering, but its branch structure changes what the
benchmarks' flop counter sees): the polynomial's gain was measured on XLA CPU's loop emitter only, and GPUs have
fast sin/cos of their own (not measured here: no GPU was available; ``benchmarks/device_check.sh``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_TWO_OVER_PI = 0.6366197723675814
_PI_OVER_2 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)  # sums to pi/2, first two exact in float32
_SIN = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)  # r + r^3 (s0 + s1 r^2 + s2 r^4)
_COS = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)  # 1 - r^2/2 + r^4 (c0 + c1 r^2 + c2 r^4)


def sincos(x):
    """(sin x, cos x), elementwise; polynomial in float32 on CPU (see the module docstring), else jnp's."""
    x = jnp.asarray(x)
    if x.dtype == jnp.float64 or jax.default_backend() != "cpu":
        return jnp.sin(x), jnp.cos(x)
    return _sincos_polynomial(x)


@jax.custom_jvp
def _sincos_polynomial(x):
    j = jnp.round(x * _TWO_OVER_PI)
    r = ((x - j * _PI_OVER_2[0]) - j * _PI_OVER_2[1]) - j * _PI_OVER_2[2]
    r2 = r * r
    s = r + r * r2 * (_SIN[0] + r2 * (_SIN[1] + r2 * _SIN[2]))
    c = 1.0 - 0.5 * r2 + r2 * r2 * (_COS[0] + r2 * (_COS[1] + r2 * _COS[2]))
    quadrant = j - 4.0 * jnp.floor(0.25 * j)  # j mod 4, in {0, 1, 2, 3}
    odd = (quadrant == 1.0) | (quadrant == 3.0)
    sin = jnp.where(odd, c, s)
    cos = jnp.where(odd, s, c)
    return jnp.where(quadrant >= 2.0, -sin, sin), jnp.where((quadrant == 1.0) | (quadrant == 2.0), -cos, cos)


@_sincos_polynomial.defjvp
def _sincos_polynomial_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    sin, cos = _sincos_polynomial(x)
    return (sin, cos), (cos * dx, -sin * dx)


def stack(values):
    """``jnp.stack(values)`` along a new leading axis, built as a concatenate of expanded values.

    Same result; under ``vmap`` it keeps the batch axis in front (``jnp.stack`` is batched with the
    batch axis last, then transposed back: a strided copy in every use inside the step), which is
    worth ~10 % of the RK4 step's throughput at batch 4096.
    """
    return jnp.concatenate([jnp.expand_dims(jnp.asarray(v), 0) for v in values])
