"""The tuner's unconstrained parametrisation: gains valid by construction (K1, K2, Q, D, varpi as exp of
free parameters; alpha = varrho_sigma/2 + floor + softplus(u), so (9e) holds for any parameter value)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from quadswitch_jax.controllers import CONTROLLERS
from quadswitch_jax.controllers.baselines import TUNABLE as BASELINE_TUNABLE
from quadswitch_jax.controllers.switched import TUNABLE
from quadswitch_jax.controllers.switched import TUNED_BY_DEFAULT as DEFAULT_LEAVES
from quadswitch_jax.core.linalg import lyapunov_bounds
from quadswitch_jax.sim.params import PARAMETER_GROUPS, GainParams, parameter_group, with_parameter_group

__all__ = ["ALPHA_FLOOR", "BASELINE_TUNABLE", "DEFAULT_LEAVES", "TUNABLE", "check_leaves", "default_leaves",
           "to_gains", "to_unconstrained", "tunable_leaves", "with_tuned"]


def default_leaves(controller_name: str) -> tuple[str, ...]:
    """The leaves tuned by default for a controller (``Controller.tuned_by_default``): the adaptive law's K1, K2,
    D, alpha; the PD's Kp, Kd; the PID's Kp, Kd, Ki."""
    return tuple(CONTROLLERS[controller_name].tuned_by_default)


def tunable_leaves(controller_name: str) -> tuple[str, ...]:
    """The leaves of a controller's group the tuner may move (``Controller.tunable``); ``ValueError`` for a
    controller that declares none."""
    leaves = tuple(CONTROLLERS[controller_name].tunable)
    if not leaves:
        raise ValueError(f"the {controller_name} controller declares no tunable leaves (Controller.tunable): "
                         "nothing for the tuner to move")
    return leaves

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
    allowed = TUNABLE if isinstance(gains, GainParams) else tuple(f.name for f in dataclasses.fields(gains))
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
    :class:`~quadswitch_jax.controllers.BaselineGains` Kp, Kd, Ki > 0 (and any other group's tuned leaves > 0).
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
    if group not in PARAMETER_GROUPS and group not in base.custom:  # else the variants' tree would outgrow base's
        raise ValueError(f"the base scenario does not hold the {group!r} group the tuner replaces; pass "
                         f"with_controller_group(base, <its controller>) (tune() does)")
    current = parameter_group(base, group)
    tuned = to_gains(params, current)
    names = set(params) | ({"alpha"} if group == "gains" and {"k1", "k2", "q"} & set(params) else set())
    new_group = dataclasses.replace(parameter_group(variants, group), **{n: getattr(tuned, n) for n in names})
    return with_parameter_group(variants, group, new_group), tuned
