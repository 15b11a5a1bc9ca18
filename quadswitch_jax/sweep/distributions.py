"""The distributions a sweep spec can draw from: their parameters (:data:`KINDS`), their support,
the checks of their parameters and the draw itself, side by side, so that a new distribution is
added in this file (and, for a new parameter name, a field of :class:`~quadswitch_jax.sweep.spec.Dist`).

Distributions: ``fixed`` (value), ``uniform`` (low, high), ``normal`` (mean, std),
``lognormal`` (median, sigma of the log), ``choice`` (values). ``relative: true`` multiplies the
nominal leaf instead of replacing it; ``shared: true`` draws one number for the whole (indexed) leaf
instead of one per entry. Bounds broadcast to the leaf's shape.

Every function here takes a :class:`~quadswitch_jax.sweep.spec.Dist` (read by attribute only).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.sweep.spec import Dist

KINDS = {"fixed": ("value",), "uniform": ("low", "high"), "normal": ("mean", "std"), "lognormal": ("median", "sigma"),
         "choice": ("values",)}
"""Distribution name -> the names of its parameters (the JSON keys and :class:`Dist` fields)."""


def dist_support(d: Dist) -> tuple[np.ndarray, np.ndarray]:
    """(lowest, highest) value the distribution can draw (normal: mean -/+ 6 std)."""
    k = d.kind
    if k == "fixed":
        v = np.asarray(d.value, float)
        return v, v
    if k == "uniform":
        return np.asarray(d.low, float), np.asarray(d.high, float)
    if k == "normal":
        m, s = np.asarray(d.mean, float), np.asarray(d.std, float)
        return m - 6 * s, m + 6 * s
    if k == "lognormal":
        m = np.asarray(d.median, float)
        return np.zeros_like(m) + 1e-300, np.full_like(m, np.inf)
    v = np.asarray(d.values, float)
    return v.min(axis=0), v.max(axis=0)


def check_dist(d: Dist, where: str, shape, positive=False, nonnegative=False, nominal=None):
    k = d.kind
    if k not in KINDS:
        raise ValueError(f"{where}: dist must be one of {sorted(KINDS)}; got {k!r}")
    for flag in ("relative", "shared"):
        if not isinstance(getattr(d, flag), (bool, np.bool_)):
            raise ValueError(f"{where}: {flag} must be True or False; got {getattr(d, flag)!r}")
    for name in KINDS[k]:
        try:
            a = np.asarray(getattr(d, name))
            if a.dtype == bool or a.dtype == object or a.size == 0 and k != "choice":
                raise TypeError
            np.asarray(a, float)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: {name} of dist {k!r} must be a number or a list of numbers; got {getattr(d, name)!r}") from None
    if k == "choice" and (np.ndim(d.values) == 0 or np.shape(d.values)[0] < 1):
        raise ValueError(f"{where}: choice needs a list of at least one value; got {d.values!r}")
    try:
        lo, hi = dist_support(d)
        if k == "choice":
            np.broadcast_to(np.asarray(d.values, float)[0], shape)
        else:
            for name in KINDS[k]:
                np.broadcast_to(np.asarray(getattr(d, name), float), shape)
    except ValueError:
        raise ValueError(f"{where}: distribution parameters do not broadcast to the target shape {tuple(shape)}") from None
    for name in KINDS[k]:
        if not np.all(np.isfinite(np.asarray(getattr(d, name), float))):
            raise ValueError(f"{where}: {name} must be finite; got {getattr(d, name)}")
    if k == "uniform" and np.any(np.asarray(d.low, float) > np.asarray(d.high, float)):
        raise ValueError(f"{where}: uniform low must be <= high; got low={d.low}, high={d.high}")
    if k == "normal" and np.any(np.asarray(d.std, float) < 0):
        raise ValueError(f"{where}: normal std must be >= 0; got {d.std}")
    if k == "lognormal":
        if np.any(np.asarray(d.median, float) <= 0) or np.any(np.asarray(d.sigma, float) < 0):
            raise ValueError(f"{where}: lognormal needs median > 0 and sigma >= 0; got median={d.median}, sigma={d.sigma}")
    if positive or nonnegative:
        lo_val = lo * (np.min(np.asarray(nominal, float)) if (d.relative and nominal is not None) else 1.0)
        if d.relative and nominal is not None and np.any(np.asarray(nominal, float) <= 0):
            lo_val = np.minimum(lo_val, 0.0)
        bad = np.any(lo_val <= 0) if positive else np.any(lo_val < 0)
        if bad:
            rel = " (a relative factor)" if d.relative else ""
            need = "> 0" if positive else ">= 0"
            hint = " (normal: mean - 6 std must stay in range; use lognormal or uniform)" if k == "normal" else ""
            raise ValueError(f"{where} must stay {need}: its {k} distribution{rel} reaches {np.min(lo):.6g}{hint}")


def draw_dist(d: Dist, key, shape, dtype, nominal=None):
    """One draw of ``d`` with the target ``shape`` (``relative``: times ``nominal``)."""
    dshape = () if d.shared else tuple(shape)
    def f(x):  # a number or list from the spec, or its traced value (sampling.join_spec): the same float64 rounded
        return jnp.asarray(x).astype(dtype) if isinstance(x, jax.Array) else jnp.asarray(np.asarray(x, np.float64), dtype)

    k = d.kind
    if k == "fixed":
        x = jnp.broadcast_to(f(d.value), shape)
    elif k == "uniform":
        x = f(d.low) + (f(d.high) - f(d.low)) * jax.random.uniform(key, dshape, dtype)
    elif k == "normal":
        x = f(d.mean) + f(d.std) * jax.random.normal(key, dshape, dtype)
    elif k == "lognormal":
        x = jnp.exp(jnp.log(f(d.median)) + f(d.sigma) * jax.random.normal(key, dshape, dtype))
    else:
        values = f(d.values)
        if values.ndim == 1:
            x = values[jax.random.randint(key, dshape, 0, values.shape[0])]
        else:  # each listed value is a whole (indexed) leaf
            x = values[jax.random.randint(key, (), 0, values.shape[0])]
    x = jnp.broadcast_to(x, shape).astype(dtype)
    return x * nominal if d.relative else x
