"""The tuner's unconstrained parametrisation: gains valid by construction (K1, K2, Q, D, varpi as exp of
free parameters; alpha = varrho_sigma/2 + floor + softplus(u), so (9e) holds for any parameter value)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from quadswitch_jax.core.linalg import lyapunov_bounds
from quadswitch_jax.sim.params import (
    GainParams,
)

TUNABLE = ("k1", "k2", "q", "d", "alpha", "boundary_layer")
"""Gain leaves of the adaptive law the tuner can move (eps, eps_bar and kappa_fraction stay fixed)."""

DEFAULT_LEAVES = ("k1", "k2", "d", "alpha")
"""The default for the adaptive law: K1, K2 per subsystem, D and alpha."""

BASELINE_TUNABLE = ("kp", "kd", "ki")
"""Gain leaves of the PD/PID baselines the tuner can move (all > 0, by exp; the nominal body stays)."""

TUNABLE_BY_GROUP = {"gains": TUNABLE, "baseline": BASELINE_TUNABLE}
"""The Scenario group a controller reads its design from (``Controller.gains_group``) -> its tunable leaves."""


def default_leaves(controller_name: str) -> tuple[str, ...]:
    """The leaves tuned by default for a controller: the adaptive law's K1, K2, D, alpha; the PD's Kp, Kd;
    the PID's Kp, Kd, Ki."""
    return {"pd": ("kp", "kd"), "pid": ("kp", "kd", "ki")}.get(controller_name, DEFAULT_LEAVES)

ALPHA_FLOOR = 1e-6
"""alpha - varrho/2 >= this (strict (9e) even where softplus underflows)."""


# ----------------------------------------------------------------------------------------------
# Unconstrained parametrisation
# ----------------------------------------------------------------------------------------------


def _softplus_inv(x):
    return x + jnp.log(-jnp.expm1(-x))


def _half_varrho(gains: GainParams):
    return 0.5 * lyapunov_bounds(gains.k1, gains.k2, gains.q).varrho_sigma[..., None]


def check_leaves(leaves, allowed: tuple = TUNABLE) -> tuple[str, ...]:
    leaves = tuple(leaves)
    bad = [x for x in leaves if x not in allowed]
    if bad or not leaves or len(set(leaves)) != len(leaves):
        raise ValueError(f"tuned leaves must be a non-empty set of distinct names from {allowed}; got {leaves}")
    return leaves


def to_unconstrained(gains, leaves=DEFAULT_LEAVES) -> dict:
    """Free parameters ``{leaf: array}`` whose :func:`to_gains` image is ``gains``.

    Positive leaves map by ``log``; alpha by ``softplus^-1(alpha - varrho/2 - floor)``, which needs
    ``gains`` to satisfy (9e) with margin above ``ALPHA_FLOOR``.
    """
    allowed = BASELINE_TUNABLE if not isinstance(gains, GainParams) else TUNABLE
    leaves = check_leaves(leaves, allowed)
    out = {}
    for name in leaves:
        if name == "alpha":
            excess = jnp.asarray(gains.alpha) - _half_varrho(gains) - ALPHA_FLOOR
            if not bool(jnp.all(excess > 0)):
                raise ValueError("gains.alpha violates (9e) alpha > varrho/2 (+ floor): cannot parametrise it")
            out[name] = _softplus_inv(excess)
        else:
            out[name] = jnp.log(jnp.asarray(getattr(gains, name)))
    return out


def to_gains(params: dict, base):
    """Gains from free parameters: the tuned leaves replace those of ``base`` (see module docstring).

    Every output satisfies K1, K2, Q, D > 0 (diagonal) and (9e), whatever ``params`` is; for
    :class:`~quadswitch_jax.controllers.BaselineGains` Kp, Kd, Ki > 0.
    """
    changes = {name: jnp.exp(u) for name, u in params.items() if name != "alpha"}
    new = dataclasses.replace(base, **changes)
    if not isinstance(base, GainParams):
        return new
    if "alpha" in params:
        u_alpha = params["alpha"]
    else:  # keep alpha's excess over varrho/2 at the base value, so (9e) survives K1, K2, Q moves
        u_alpha = jax.lax.stop_gradient(_softplus_inv(jnp.asarray(base.alpha) - _half_varrho(base) - ALPHA_FLOOR))
        if not any(k in params for k in ("k1", "k2", "q")):
            return new
    alpha = _half_varrho(new) + ALPHA_FLOOR + jax.nn.softplus(u_alpha)
    return dataclasses.replace(new, alpha=alpha)


def with_tuned(params: dict, variants, base, group: str):
    """``variants`` with the tuned leaves (free parameters ``params``) of ``group`` replaced, and the tuned
    gains; alpha is replaced too when K1, K2 or Q move (it follows varrho/2, see :func:`to_gains`)."""
    current = getattr(base, group)
    tuned = to_gains(params, current)
    names = set(params) | ({"alpha"} if group == "gains" and {"k1", "k2", "q"} & set(params) else set())
    new_group = dataclasses.replace(getattr(variants, group), **{n: getattr(tuned, n) for n in names})
    return dataclasses.replace(variants, **{group: new_group}), tuned
