"""A batch-last ``vmap``: a single-variant function evaluated with the variants on the minor axis.

``jax.vmap`` batches each primitive by its own rule, and many rules (concatenate, stack, reshape,
dynamic slicing, dot_general) put the batch axis in front. A closed-loop step built from short
vectors, (3,) and (4,), then runs on row-major ``(B, 3)`` arrays, and XLA's CPU kernels iterate over a
minor axis of 3 or 4 instead of over the variants. Here the single-variant function is traced once
(``jax.make_jaxpr``) and its jaxpr evaluated with the variants last:

* a batched value of at most :data:`SOA_LIMIT` elements per variant (every vector, gain table and
  state of the step) is held as a **struct of arrays**, one ``(B,)`` array per element (a NumPy object
  array of them, :class:`Parts`): component slices, stacks, reshapes and broadcasts are bookkeeping on
  that object array and emit nothing, elementwise operations run once per element over B contiguous
  lanes, reductions and short dot products are written out as sums, and ``x[sigma]`` (a mode's row,
  ``dynamic_slice``) is one n-ary ``select_n`` per element. The step then has no concatenation or
  transposition left, only elementwise kernels over ``(B,)`` lanes that XLA fuses and vectorises;
* a larger batched value (a trajectory, a long profile table) is one dense ``(*shape, B)`` array, with
  the same per-variant axes plus the trailing one (elementwise, shape ops, reductions, ``dynamic_slice``);
* ``scan`` is re-emitted with its body evaluated the same way, its carry flattened to those ``(B,)``
  parts (a carry is batched when its initial value or its update is); ``jit`` is inlined,
  ``checkpoint`` re-wrapped with its policy, a ``custom_jvp`` function of scalars (``fastmath.sincos``)
  vmapped over the lanes with its own derivative rule;
* every other primitive (``gather``, ``scatter``, ``cond``, ``while``, random bits, a long ``dot_general``)
  falls back to ``jax.vmap`` of that one primitive on the dense form (``in_axes=-1, out_axes=-1``):
  correct for every primitive, a transpose at worst;
* in each re-emitted scan step, the shared intermediates that XLA's CPU fusion would recompute in every
  kernel reading them are computed once (:mod:`quadswitch_jax.batch_last.fusion`): XLA
  makes one kernel per stored value and copies each cheap elementwise producer into every kernel that
  needs it, which ran the default step's 892 lane-wide operations 3455 times; with the pass ~1600-2100.

An equation whose inputs are all unbatched is bound as it is. The result equals ``jax.vmap``'s up to
the rounding of differently fused sums (float64: 3e-14 of each component's scale; float32: 2e-6, the
rounding of g in z'' = T cos / m - g; ``tests/test_batch_last.py`` checks each rule against
``jax.vmap``); it is differentiable (every emitted operation is a JAX operation) and jittable. Tracing
costs one bind per element per equation: the rollout's step traces in ~1 s.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

from quadswitch_jax.batch_last.fusion import ELEMENTWISE as _ELEMENTWISE
from quadswitch_jax.batch_last.fusion import SHARED_KERNEL_COST, compute_shared_once
from quadswitch_jax.batch_last.fusion import bind as _bind
from quadswitch_jax.batch_last.soa import (
    Parts,
    as_parts,
    dense,
    has_soa_rule,
    is_small,
    per_variant_axis,
    soa_rule,
)

_SAME_AXES = frozenset("""
    reduce_sum reduce_max reduce_min reduce_prod reduce_and reduce_or reduce_xor argmax argmin
    cumsum cumprod cummax cummin cumlogsumexp split
""".split())


def _to_batched(x, size):
    """An unbatched value as a batched one: (*shape) -> (*shape, size)."""
    x = jnp.asarray(x)
    return lax.broadcast_in_dim(x, x.shape + (size,), tuple(range(x.ndim)))


def _vmap_fallback(eqn, vals, flags, size):
    """``jax.vmap`` of the one primitive on its dense operands, the variant axis last in and out."""

    def one(*xs):
        return _bind(eqn, xs)

    in_axes = [-1 if b else None for b in flags]
    return jax.vmap(one, in_axes=in_axes, out_axes=-1, axis_size=size)(*vals)


def _dynamic_slice(eqn, vals, flags, size):
    """Dense ``dynamic_slice``: shared starts slice with the variant axis whole; a per-variant start (a row of
    a table of at most 64 rows) selects the row per lane."""
    operand, starts = vals[0], list(vals[1:])
    sizes = tuple(eqn.params["slice_sizes"])
    shape = eqn.invars[0].aval.shape
    rows = [a for a, b in enumerate(flags[1:]) if b]
    if any(sizes[a] != 1 or shape[a] > 64 for a in rows):
        return _vmap_fallback(eqn, vals, flags, size)
    index_dtype = jnp.asarray(starts[0]).dtype if starts else jnp.int32
    fixed_starts = [jnp.zeros((), index_dtype) if a in rows else jnp.asarray(s, index_dtype) for a, s in enumerate(starts)]
    fixed_sizes = tuple(shape[a] if a in rows else sizes[a] for a in range(len(shape)))
    if flags[0]:
        cut = lax.dynamic_slice(operand, fixed_starts + [jnp.zeros((), index_dtype)], fixed_sizes + (size,))
    else:
        cut = _to_batched(lax.dynamic_slice(operand, fixed_starts, fixed_sizes), size)
    for a in rows:
        index = jnp.clip(starts[a], 0, shape[a] - 1)
        picked = lax.slice_in_dim(cut, 0, 1, axis=a)
        for n in range(1, shape[a]):
            here = lax.broadcast_in_dim(index == n, picked.shape, (picked.ndim - 1,))
            picked = lax.select(here, lax.slice_in_dim(cut, n, n + 1, axis=a), picked)
        cut = picked
    return [cut]


def _scan(eqn, vals, flags, size, shared_cost):
    """``scan`` re-emitted with its body evaluated batch-last, its carry flattened to (B,) parts."""
    p = eqn.params
    n_consts, n_carry = p["num_consts"], p["num_carry"]
    body = p["jaxpr"]
    const_f, carry_f, xs_f = flags[:n_consts], list(flags[n_consts:n_consts + n_carry]), flags[n_consts + n_carry:]
    while True:  # a carry is batched when its initial value or its update is
        out_f = batched_flags(body.jaxpr, list(const_f) + carry_f + list(xs_f))
        new = [a or b for a, b in zip(carry_f, out_f[:n_carry])]
        if new == carry_f:
            break
        carry_f = new
    carry_avals = body.in_avals[n_consts:n_consts + n_carry]
    ys_avals = body.out_avals[n_carry:]
    ys_f = out_f[n_carry:]
    consts = vals[:n_consts]
    init = _flatten(vals[n_consts:n_consts + n_carry], flags[n_consts:n_consts + n_carry], carry_f, carry_avals, size)
    xs = [dense(x, size) for x in vals[n_consts + n_carry:]]

    def step(carry, x):
        args = list(consts) + _unflatten(carry, carry_f, carry_avals) + list(x)
        outs, got = evaluate(body, args, list(const_f) + carry_f + list(xs_f), size, shared_cost)
        new_carry = _flatten(outs[:n_carry], got[:n_carry], carry_f, carry_avals, size)
        return new_carry, _flatten(outs[n_carry:], got[n_carry:], ys_f, ys_avals, size)

    step = compute_shared_once(step, init, [jax.ShapeDtypeStruct(x.shape[1:], x.dtype) for x in xs], shared_cost)
    carry, ys = lax.scan(step, init, xs, length=p["length"], reverse=p["reverse"], unroll=p["unroll"])
    stacked, i = [], 0
    for f, aval in zip(ys_f, ys_avals):  # each (B,) part was stacked to (T, B): back to one (T, *shape, B)
        if f and is_small(aval):
            n = int(np.prod(aval.shape, dtype=np.int64))
            parts = ys[i:i + n]
            whole = (jnp.stack(parts, axis=1) if n else jnp.zeros((p["length"], 0, size), aval.dtype))
            stacked.append(whole.reshape((p["length"],) + tuple(aval.shape) + (size,)))
            i += n
        else:
            stacked.append(ys[i])
            i += 1
    return _unflatten(carry, carry_f, carry_avals) + stacked, carry_f + ys_f


def _checkpoint(eqn, vals, flags, size, shared_cost):
    p = eqn.params
    inner = jcore.ClosedJaxpr(p["jaxpr"], ())
    in_avals = [v.aval for v in p["jaxpr"].invars]
    out_avals = [v.aval for v in p["jaxpr"].outvars]
    out_f = batched_flags(p["jaxpr"], flags)

    def run(*flat):
        outs, got = evaluate(inner, _unflatten(flat, flags, in_avals), flags, size, shared_cost)
        return _flatten(outs, got, out_f, out_avals, size)

    flat_out = jax.checkpoint(run, prevent_cse=p["prevent_cse"], policy=p["policy"])(*_flatten(vals, flags, flags, in_avals, size))
    return _unflatten(list(flat_out), out_f, out_avals), out_f


def _inner(eqn):
    """The closed jaxpr of a call-like equation to inline, or None."""
    if eqn.primitive.name in ("jit", "pjit", "closed_call", "core_call"):
        j = eqn.params.get("jaxpr", eqn.params.get("call_jaxpr"))
        return j if isinstance(j, jcore.ClosedJaxpr) else jcore.ClosedJaxpr(j, ())
    return None


def batched_flags(jaxpr, in_flags) -> list[bool]:
    """Which outputs of ``jaxpr`` carry the variant axis, given which inputs do (no computation)."""
    env = {v: f for v, f in zip(jaxpr.invars, in_flags)}
    env.update({v: False for v in jaxpr.constvars})
    read = lambda v: False if isinstance(v, jcore.Literal) else env[v]  # noqa: E731
    for eqn in jaxpr.eqns:
        f = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        if name == "scan":
            n_c, n_k = eqn.params["num_consts"], eqn.params["num_carry"]
            carry = f[n_c:n_c + n_k]
            while True:
                out = batched_flags(eqn.params["jaxpr"].jaxpr, f[:n_c] + carry + f[n_c + n_k:])
                new = [a or b for a, b in zip(carry, out[:n_k])]
                if new == carry:
                    break
                carry = new
            outs = carry + out[n_k:]
        elif _inner(eqn) is not None:
            outs = batched_flags(_inner(eqn).jaxpr, f)
        elif name == "checkpoint":
            outs = batched_flags(eqn.params["jaxpr"], f)
        else:
            outs = [any(f)] * len(eqn.outvars)
        for v, o in zip(eqn.outvars, outs):
            env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _elementwise(eqn, vals, flags, size):
    shape = tuple(eqn.outvars[0].aval.shape) + (size,)
    full = []
    for v, b in zip(vals, flags):
        v = jnp.asarray(v)
        rank = v.ndim - (1 if b else 0)
        dims = tuple(range(len(shape) - 1 - rank, len(shape) - 1)) + ((len(shape) - 1,) if b else ())
        full.append(v if v.shape == shape else lax.broadcast_in_dim(v, shape, dims))
    return _bind(eqn, full)


def _shape_op(eqn, vals, flags, size):
    """Primitives whose per-variant axes stay where they are and gain the trailing variant axis."""
    name, p = eqn.primitive.name, eqn.params
    if name in ("concatenate", "stack"):
        vals = [v if b else _to_batched(v, size) for v, b in zip(vals, flags)]
        key = "dimension" if name == "concatenate" else "axis"
        rank = len(eqn.outvars[0].aval.shape)
        return _bind(eqn, vals, **{key: per_variant_axis(p[key], rank)})
    (x,) = vals[:1]
    rank = len(eqn.invars[0].aval.shape)
    if name == "broadcast_in_dim":
        shape = tuple(p["shape"])
        return [lax.broadcast_in_dim(x, shape + (size,), tuple(p["broadcast_dimensions"]) + (len(shape),))]
    if name == "reshape" and p.get("dimensions") is None:
        return [lax.reshape(x, tuple(p["new_sizes"]) + (size,))]
    if name == "squeeze":
        return [lax.squeeze(x, tuple(per_variant_axis(d, rank) for d in p["dimensions"]))]
    if name == "slice":
        strides = p["strides"]
        return [lax.slice(x, tuple(p["start_indices"]) + (0,), tuple(p["limit_indices"]) + (size,),
                          None if strides is None else tuple(strides) + (1,))]
    if name == "transpose":
        return [lax.transpose(x, tuple(p["permutation"]) + (rank,))]
    if name == "pad":
        pad_value = vals[1]
        if flags[1]:
            return None
        return [lax.pad(x, jnp.asarray(pad_value, x.dtype), tuple(p["padding_config"]) + ((0, 0, 0),))]
    if name in _SAME_AXES:
        if name == "split":
            return _bind(eqn, [x], axis=per_variant_axis(p["axis"], rank))
        if "axes" in p:
            return _bind(eqn, [x], axes=tuple(per_variant_axis(a, rank) for a in p["axes"]))
        return _bind(eqn, [x], axis=per_variant_axis(p["axis"], rank))
    return None



def evaluate(closed: jcore.ClosedJaxpr, args, flags, size, shared_cost: float = 0):
    """Evaluate ``closed`` on ``args`` (batched ones with the variant axis last, dense or :class:`Parts`).
    Returns (outputs, their flags); a batched output may be dense or Parts (:func:`dense` makes it one array)."""
    jaxpr = closed.jaxpr
    env = {}
    for v, x in zip(jaxpr.constvars, closed.consts):
        env[v] = (x, False)
    for v, x, f in zip(jaxpr.invars, args, flags):
        env[v] = (x, bool(f))

    def read(v):
        return (v.val, False) if isinstance(v, jcore.Literal) else env[v]

    split_cache = {}  # each value split into (B,) parts once, however many equations read it that way

    def parts_of(var, x, batched):
        if isinstance(x, Parts):
            return x.a
        key = None if isinstance(var, jcore.Literal) else var
        if key is None or key not in split_cache:
            got = as_parts(x, batched, tuple(var.aval.shape), var.aval.dtype, size).a
            if key is None:
                return got
            split_cache[key] = got
        return split_cache[key]

    for eqn in jaxpr.eqns:
        vals, fl = zip(*[read(v) for v in eqn.invars]) if eqn.invars else ((), ())
        vals, fl = list(vals), list(fl)
        name = eqn.primitive.name
        outs = None
        if not any(fl) and name != "scan":
            outs, out_f = _bind(eqn, vals), [False] * len(eqn.outvars)
        elif name == "scan":
            outs, out_f = _scan(eqn, vals, fl, size, shared_cost)
        elif _inner(eqn) is not None:
            outs, out_f = evaluate(_inner(eqn), vals, fl, size, shared_cost)
        elif name == "checkpoint":
            outs, out_f = _checkpoint(eqn, vals, fl, size, shared_cost)
        else:
            out_f = [True] * len(eqn.outvars)
            if has_soa_rule(eqn) and all(is_small(v.aval) for v in list(eqn.invars) + list(eqn.outvars)):
                outs = soa_rule(eqn, [parts_of(v, x, f) for v, x, f in zip(eqn.invars, vals, fl)], size)
            if outs is None:
                vals = [dense(v, size) for v in vals]
                if name in _ELEMENTWISE:
                    outs = _elementwise(eqn, vals, fl, size)
                elif name == "dynamic_slice":
                    outs = _dynamic_slice(eqn, vals, fl, size)
                else:
                    outs = _shape_op(eqn, vals, fl, size)
                    if outs is None:
                        outs = _vmap_fallback(eqn, vals, fl, size)
        for v, x, f in zip(eqn.outvars, outs, out_f):
            env[v] = (x, f)
    results = [read(v) for v in jaxpr.outvars]
    return [r[0] for r in results], [r[1] for r in results]


def _flatten(values, have, want, avals, size):
    """Values as a flat list of arrays for a loop carry or a checkpointed call: a small batched value as its
    (B,) parts, a large one dense; a value unbatched where ``want`` says batched is broadcast.
    :func:`_unflatten` is the inverse."""
    flat = []
    for x, h, w, aval in zip(values, have, want, avals):
        if w and is_small(aval):
            flat.extend(as_parts(x, h, tuple(aval.shape), aval.dtype, size).a.reshape(-1))
        elif w:
            flat.append(dense(x, size) if h else _to_batched(x, size))
        else:
            flat.append(x)
    return flat


def _unflatten(flat, flags, avals):
    out, i = [], 0
    for f, aval in zip(flags, avals):
        if f and is_small(aval):
            n = int(np.prod(aval.shape, dtype=np.int64))
            a = np.empty(n, dtype=object)
            for j in range(n):
                a[j] = flat[i + j]
            out.append(Parts(a.reshape(tuple(aval.shape))))
            i += n
        else:
            out.append(flat[i])
            i += 1
    return out


def vmap_batch_last(fun, in_axes, axis_size: int, shared_kernel_cost: float = SHARED_KERNEL_COST):
    """``jax.vmap(fun, in_axes, out_axes=0)`` for in_axes leaves 0 or None, evaluated batch-last.

    ``fun`` takes one pytree argument; ``in_axes`` is a pytree of 0 (mapped over the leading axis) or
    None (shared) of the same structure. Inputs are moved to the variant-last layout once, outside
    any loop; outputs are moved back (and unbatched ones broadcast), so the result is laid out as
    ``jax.vmap``'s.
    """

    def run(tree):
        leaves, treedef = jax.tree.flatten(tree)
        axes = treedef.flatten_up_to(in_axes)
        flags = [a is not None for a in axes]
        per_variant = [jax.ShapeDtypeStruct(jnp.shape(x)[1:] if f else jnp.shape(x), jnp.result_type(x))
                       for x, f in zip(leaves, flags)]
        out_tree = []

        def flat(*xs):
            out = fun(jax.tree.unflatten(treedef, xs))
            out_leaves, tree_out = jax.tree.flatten(out)
            out_tree.append(tree_out)
            return out_leaves

        closed = jax.make_jaxpr(flat)(*per_variant)
        moved = [jnp.moveaxis(jnp.asarray(x), 0, -1) if f else x for x, f in zip(leaves, flags)]
        outs, out_f = evaluate(closed, moved, flags, axis_size, shared_kernel_cost)
        outs = [dense(x, axis_size) for x in outs]
        back = [jnp.moveaxis(x, -1, 0) if f else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))
                for x, f in zip(outs, out_f)]
        return jax.tree.unflatten(out_tree[0], back)

    return run
