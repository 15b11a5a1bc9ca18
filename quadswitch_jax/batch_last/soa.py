"""The batch-last evaluator's struct-of-arrays values: a batched value of a few elements per variant held
as one ``(B,)`` array per element (:class:`Parts`), and the rules that evaluate a primitive on them
element by element (:func:`soa_rule`), so that no kernel of the step builds a ``(k, B)`` array by
concatenation (:mod:`.evaluator` uses them)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from quadswitch_jax.batch_last.fusion import ELEMENTWISE as _ELEMENTWISE
from quadswitch_jax.batch_last.fusion import bind as _bind


def per_variant_axis(axis, rank):
    return axis + rank if axis < 0 else axis


SOA_LIMIT = 64
"""A batched value of at most this many elements per variant is held as separate (B,) arrays, one per
element (struct of arrays), so that no kernel of the step builds a (k, B) array by concatenation."""


class Parts:
    """A batched value as a NumPy object array (the per-variant shape) of (B,) arrays."""

    __slots__ = ("a",)

    def __init__(self, a):
        self.a = a


def is_small(aval) -> bool:
    return 0 < int(np.prod(aval.shape, dtype=np.int64)) <= SOA_LIMIT


def dense(x, size):
    """A batched value as one (*shape, B) array."""
    if not isinstance(x, Parts):
        return x
    flat = [p for p in x.a.reshape(-1)]
    if x.a.ndim == 0:
        return flat[0]
    return jnp.stack(flat).reshape(x.a.shape + (size,))


def as_parts(x, batched, shape, dtype, size):
    """A value (batched dense, Parts, or unbatched) as Parts of per-variant ``shape``."""
    if isinstance(x, Parts):
        return x
    out = np.empty(shape, dtype=object)
    if batched:
        for idx in np.ndindex(*shape):
            out[idx] = x[idx] if idx else x
    else:
        x = jnp.asarray(x, dtype)
        for idx in np.ndindex(*shape):
            out[idx] = lax.broadcast(x[idx] if idx else x, (size,))
    return Parts(out)


def _fold(op, items):
    acc = items[0]
    for it in items[1:]:
        acc = op(acc, it)
    return acc


_REDUCERS = {"reduce_sum": lax.add, "reduce_max": lax.max, "reduce_min": lax.min, "reduce_prod": lax.mul,
             "reduce_and": lax.bitwise_and, "reduce_or": lax.bitwise_or, "reduce_xor": lax.bitwise_xor}
_SOA_SHAPE_OPS = frozenset("broadcast_in_dim reshape squeeze slice concatenate stack transpose pad "
                           "dynamic_slice dot_general".split()) | frozenset(_REDUCERS)


def has_soa_rule(eqn) -> bool:
    name = eqn.primitive.name
    return name in _ELEMENTWISE or name in _SOA_SHAPE_OPS or name == "custom_jvp_call"


def soa_rule(eqn, arrs, size):
    """The struct-of-arrays rule of ``eqn`` on its operands as object arrays of (B,) parts, or None."""
    name, p = eqn.primitive.name, eqn.params
    out_aval = eqn.outvars[0].aval
    if name in _ELEMENTWISE:
        shape = tuple(out_aval.shape)
        arrs = [np.broadcast_to(a, shape) for a in arrs]
        out = np.empty(shape, dtype=object)
        for idx in np.ndindex(*shape):
            out[idx] = _bind(eqn, [a[idx] for a in arrs])[0]
        return [Parts(out)]
    if name == "custom_jvp_call":  # e.g. fastmath.sincos on one angle: its own rule, vmapped over the (B,) lanes
        if any(a.ndim for a in arrs) or any(v.aval.shape for v in eqn.outvars):
            return None
        outs = jax.vmap(lambda *xs: _bind(eqn, xs), axis_size=size)(*[a[()] for a in arrs])
        return [scalar_parts(o) for o in outs]
    a = arrs[0]
    if name == "broadcast_in_dim":
        shape, dims = tuple(p["shape"]), tuple(p["broadcast_dimensions"])
        tmp = [1] * len(shape)
        for i, d in enumerate(dims):
            tmp[d] = a.shape[i]
        return [Parts(np.broadcast_to(a.reshape(tmp), shape))]
    if name == "squeeze" or (name == "reshape" and p.get("dimensions") is None):
        return [Parts(a.reshape(tuple(out_aval.shape)))]
    if name == "slice":
        strides = p["strides"] or (1,) * a.ndim
        return [Parts(a[tuple(slice(lo, hi, st) for lo, hi, st in zip(p["start_indices"], p["limit_indices"], strides))])]
    if name == "concatenate":
        return [Parts(np.concatenate(arrs, axis=p["dimension"]))]
    if name == "stack":
        return [Parts(np.stack(arrs, axis=p["axis"]))]
    if name == "transpose":
        return [Parts(a.transpose(tuple(p["permutation"])))]
    if name == "pad":
        config = p["padding_config"]
        if any(lo < 0 or hi < 0 or inner for lo, hi, inner in config):
            return None
        out = np.empty(tuple(out_aval.shape), dtype=object)
        for idx in np.ndindex(*out.shape):
            out[idx] = arrs[1][()]
        out[tuple(slice(lo, lo + n) for (lo, _, _), n in zip(config, a.shape))] = a
        return [Parts(out)]
    if name in _REDUCERS:
        axes = tuple(sorted(per_variant_axis(ax, a.ndim) for ax in p["axes"]))
        kept = [d for d in range(a.ndim) if d not in axes]
        moved = a.transpose(kept + list(axes)).reshape(tuple(a.shape[d] for d in kept) + (-1,))
        out = np.empty(moved.shape[:-1], dtype=object)
        for idx in np.ndindex(*out.shape):
            out[idx] = _fold(_REDUCERS[name], list(moved[idx]))
        return [Parts(out)]
    if name == "dynamic_slice":
        sizes = tuple(p["slice_sizes"])
        starts = [x[()] for x in arrs[1:]]
        ranges = [a.shape[d] - sizes[d] + 1 for d in range(a.ndim)]
        if int(np.prod(ranges)) > 64:
            return None
        # clamp every start as dynamic_slice does, then one n-ary select over the possible starts
        clamped = [lax.clamp(jnp.zeros((), jnp.int32), s.astype(jnp.int32), jnp.full((), r - 1, jnp.int32))
                   for s, r in zip(starts, ranges)]
        which = None
        for c, r in zip(clamped, ranges):
            which = c if which is None else which * r + c
        combos = list(np.ndindex(*ranges))
        out = np.empty(sizes, dtype=object)
        for idx in np.ndindex(*sizes):
            cases = [a[tuple(s + i for s, i in zip(combo, idx))] for combo in combos]
            out[idx] = cases[0] if len(cases) == 1 else lax.select_n(which, *cases)
        return [Parts(out)]
    if name == "dot_general":
        (lc, rc), (lb, rb) = p["dimension_numbers"]
        dtype = out_aval.dtype
        sides = []
        for x, contract, batch in ((arrs[0], lc, lb), (arrs[1], rc, rb)):
            free = [d for d in range(x.ndim) if d not in contract and d not in batch]
            t = x.transpose(list(batch) + free + list(contract))
            sides.append(t.reshape(tuple(x.shape[d] for d in batch) + tuple(x.shape[d] for d in free) + (-1,)))
        lhs, rhs = sides
        n_b = len(lb)
        out = np.empty(tuple(out_aval.shape), dtype=object)
        for idx in np.ndindex(*out.shape):
            bi, rest = idx[:n_b], idx[n_b:]
            li, ri = rest[:lhs.ndim - n_b - 1], rest[lhs.ndim - n_b - 1:]
            terms = [lax.mul(lax.convert_element_type(u, dtype), lax.convert_element_type(w, dtype))
                     for u, w in zip(lhs[bi + li], rhs[bi + ri])]
            out[idx] = _fold(lax.add, terms)
        return [Parts(out)]
    return None


def scalar_parts(x):
    out = np.empty((), dtype=object)
    out[()] = x
    return Parts(out)
