"""Useful flops of a function, counted from its jaxpr (the source, not XLA's optimised HLO).

Arithmetic primitives count one flop per output element (an FMA is two ops in the source: a mul and
an add); reductions one per input element; ``dot_general`` 2 M N K; transcendentals (sin, cos, exp,
expm1, log, sqrt, ...) count ``transcendental_flops`` each (20 by default: roughly the cost of a
vectorised polynomial evaluation). Data movement (slices, broadcasts, concatenates, gathers, casts)
and comparisons/selects count zero. Nested jaxprs (pjit, custom_jvp, scan bodies times their length)
are recursed into.
"""

from __future__ import annotations

import math
from collections import Counter

from jax.extend import core as jex_core

ARITH = {"add", "sub", "mul", "div", "neg", "max", "min", "abs", "sign", "square", "integer_pow", "pow", "rem",
         "add_any", "floor", "ceil", "round"}
TRANSCENDENTAL = {"sin", "cos", "tan", "exp", "exp2", "expm1", "log", "log1p", "sqrt", "rsqrt", "cbrt", "tanh",
                  "logistic", "atan2", "asin", "acos", "atan", "erf", "erf_inv", "sinh", "cosh"}
REDUCE = {"reduce_sum", "reduce_max", "reduce_min", "reduce_prod", "argmax", "argmin", "cumsum"}


def _size(aval) -> int:
    return int(math.prod(getattr(aval, "shape", ())))


def count(closed_jaxpr, transcendental_flops: float = 20.0) -> dict:
    """Flop count and per-primitive tally of a ``ClosedJaxpr``."""
    tally: Counter = Counter()
    flops = _count(closed_jaxpr.jaxpr, tally, 1, transcendental_flops)
    trans = sum(v for k, v in tally.items() if k in TRANSCENDENTAL)
    arith = sum(v for k, v in tally.items() if k in ARITH or k in REDUCE or k == "dot_general")
    return {"flops": flops, "arithmetic_ops": arith, "transcendental_ops": trans,
            "transcendental_flops_each": transcendental_flops, "by_primitive": dict(tally.most_common())}


def _count(jaxpr, tally, mult, tw) -> float:
    total = 0.0
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        sub = [v for v in eqn.params.values() if isinstance(v, (jex_core.Jaxpr, jex_core.ClosedJaxpr))]
        if name == "scan":
            body = eqn.params["jaxpr"]
            total += _count(body.jaxpr, tally, mult * eqn.params["length"], tw)
            continue
        if name in ("cond", "switch"):
            # count the most expensive branch
            branches = eqn.params["branches"]
            total += max(_count(b.jaxpr, Counter(), mult, tw) for b in branches)
            continue
        if sub:
            for s in sub:
                total += _count(s.jaxpr if isinstance(s, jex_core.ClosedJaxpr) else s, tally, mult, tw)
            continue
        out = sum(_size(v.aval) for v in eqn.outvars)
        if name in ARITH:
            tally[name] += mult * out
            total += mult * out
        elif name in TRANSCENDENTAL:
            tally[name] += mult * out
            total += mult * out * tw
        elif name in REDUCE:
            n_in = sum(_size(v.aval) for v in eqn.invars)
            tally[name] += mult * n_in
            total += mult * n_in
        elif name == "dot_general":
            (lc, _), _ = eqn.params["dimension_numbers"]
            k = math.prod(eqn.invars[0].aval.shape[d] for d in lc) if lc else 1
            tally[name] += mult * out * k
            total += mult * 2 * out * k
    return total
