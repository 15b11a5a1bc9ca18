"""XLA CPU's fusion as the batch-last evaluator meets it, and a pass that computes a scan step's shared
intermediates once.

XLA CPU makes one kernel per value that something other than an elementwise operation reads (a loop
output, a shared divide or square root) and copies every cheap elementwise producer into each kernel that
needs it; it has no multi-output fusion, and ``lax.optimization_barrier`` is removed before fusion. A
batch-last step of ``(B,)`` lanes (``batch_last/evaluator.py``) then ran its 892 lane-wide operations 3455
times. :func:`shared_plan` models that fusion and picks the shared values worth storing;
:func:`compute_shared_once` re-emits a step with each of them divided by a run-time exact 1, which XLA
stores once (the default step: 129 kernels, 1674 operations; docs/benchmarks.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jax.extend import core as jcore

ELEMENTWISE = frozenset("""
    abs acos acosh add and asin asinh atan atan2 atanh cbrt ceil clamp conj convert_element_type copy
    copy_p cos cosh digamma div eq erf erf_inv erfc exp exp2 expm1 floor ge gt igamma imag integer_pow
    is_finite le lgamma log log1p logistic lt max min mul ne neg nextafter not or population_count pow
    real reduce_precision rem round rsqrt select_n shift_left shift_right_arithmetic shift_right_logical
    sign sin sinh sqrt square sub tan tanh xor
""".split())
"""Primitives that act element by element: what XLA's loop fusion takes, and the evaluator runs once per element."""


def bind(eqn, vals, **changes):
    """Bind ``eqn``'s primitive on ``vals`` (its params, with ``changes``); always a list of outputs."""
    params = dict(eqn.params, **changes)
    with eqn.ctx.manager:
        out = eqn.primitive.bind(*vals, **eqn.primitive.get_bind_params(params))
    return list(out) if eqn.primitive.multiple_results else [out]


SHARED_KERNEL_COST = 4
"""A shared ``(B,)`` intermediate of a batch-last scan step gets its own kernel (is computed once and stored)
when the model of :func:`shared_plan` says XLA's fusion would otherwise repeat more than this many
elementwise operations per variant to recompute it in the kernels that read it. 0 turns the pass off."""

_FUSIBLE = ELEMENTWISE | {"broadcast_in_dim"}
# floating operations XLA's CPU fusion never duplicates (its "expensive" ones): computed once when shared
_EXPENSIVE = frozenset("div rem sqrt rsqrt cbrt exp exp2 expm1 log log1p logistic pow tan tanh atan2 erf erfc "
                       "erf_inv asin acos atan sinh cosh asinh acosh atanh lgamma digamma".split())


def shared_plan(jaxpr, kernel_cost: float) -> set:
    """The ``(B,)`` floating and boolean values of ``jaxpr`` (a scan step) to compute once.

    XLA's CPU fusion makes one kernel per value that something other than an elementwise operation reads (a
    loop output, a reduction, a shared expensive operation) and copies every cheap elementwise producer into
    each kernel that needs it, so a value shared by k kernels is computed k times, with its whole cone of
    cheap producers. The model: a value is computed once per stored value (kernel) whose cone reaches it
    through unstored values. Greedily, the value whose storing saves the most recomputed operations,
    (kernels - 1) x (size of its cone), is stored, while that saving exceeds ``kernel_cost``.
    """
    index, eqns = {}, []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name in _FUSIBLE and len(eqn.outvars) == 1:
            v = eqn.outvars[0]
            if v.aval.ndim == 1 and (jnp.issubdtype(v.aval.dtype, jnp.floating) or v.aval.dtype == jnp.bool_):
                index[v] = len(eqns)
                eqns.append(eqn)
    n = len(eqns)
    if n == 0 or kernel_cost <= 0:
        return set()
    node = lambda v: None if isinstance(v, jcore.Literal) else index.get(v)  # noqa: E731
    inputs = [[j for j in map(node, e.invars) if j is not None] for e in eqns]
    users = [set() for _ in range(n)]
    for i, js in enumerate(inputs):
        for j in js:
            users[j].add(i)
    read_elsewhere = [v for e in jaxpr.eqns if not (e.outvars and e.outvars[0] in index) for v in e.invars]
    stored = {j for j in map(node, read_elsewhere + list(jaxpr.outvars)) if j is not None}
    stored |= {i for i, e in enumerate(eqns) if e.primitive.name in _EXPENSIVE and len(users[i]) > 1}
    chosen = set()
    while True:
        cone = [0] * n  # bit i: value i is computed in this value's kernel
        for i in range(n):
            c = 1 << i
            for j in inputs[i]:
                if j not in stored:
                    c |= cone[j]
            cone[i] = c
        kernels = [0] * n  # bit k: value i is computed in the kernel of stored value k
        for i in reversed(range(n)):
            if i in stored:
                kernels[i] = 1 << i
            else:
                k = 0
                for u in users[i]:
                    k |= kernels[u]
                kernels[i] = k
        best, gain = None, kernel_cost
        for i in range(n):
            if i not in stored:
                g = (kernels[i].bit_count() - 1) * cone[i].bit_count()
                if g > gain:
                    best, gain = i, g
        if best is None:
            return {eqns[i].outvars[0] for i in chosen}
        chosen.add(best)
        stored.add(best)


def _stored(x, one):
    """``x`` unchanged, as XLA stores it: divided by the run-time 1 (a boolean through 0 / 1 of ``one``'s type)."""
    if x.dtype == jnp.bool_:
        return lax.ne(lax.div(lax.convert_element_type(x, one.dtype), one), jnp.zeros((), one.dtype))
    return lax.div(x, one.astype(x.dtype))


def compute_shared_once(step, carry, x, kernel_cost: float):
    """``step(carry, x)`` re-emitted so that the values :func:`shared_plan` picks are computed once.

    Such a value is divided by an exact 1 computed at run time (``b / b``, ``b >= 1`` from the initial
    carry): bitwise the same value, but a floating divide, which XLA stores rather than copying it into
    each reader (``lax.optimization_barrier`` does not survive to XLA CPU's fusion). The step is traced
    here once; the function returned binds that trace again (never re-running ``step``'s Python)."""
    flat, tree = jax.tree.flatten((carry, x))
    seeds = [c for c in jax.tree.leaves(carry) if jnp.size(c) and jnp.issubdtype(jnp.result_type(c), jnp.floating)]
    if kernel_cost <= 0 or not seeds:
        return step
    closed, out_shape = jax.make_jaxpr(lambda *a: step(*jax.tree.unflatten(tree, a)), return_shape=True)(*flat)
    chosen = shared_plan(closed.jaxpr, kernel_cost)
    one = None
    if chosen:
        seed = jnp.ravel(seeds[0])[0]
        b = 1 + jnp.abs(jnp.where(jnp.isfinite(seed), seed, 0))
        one = lax.stop_gradient(b / b)
    out_tree = jax.tree.structure(out_shape)

    def run(c, xx):
        env = dict(zip(closed.jaxpr.constvars, closed.consts))
        env.update(zip(closed.jaxpr.invars, jax.tree.leaves((c, xx))))
        read = lambda v: v.val if isinstance(v, jcore.Literal) else env[v]  # noqa: E731
        for eqn in closed.jaxpr.eqns:
            for v, o in zip(eqn.outvars, bind(eqn, [read(v) for v in eqn.invars])):
                env[v] = _stored(o, one) if v in chosen else o
        return jax.tree.unflatten(out_tree, [read(v) for v in closed.jaxpr.outvars])

    return run
