"""Building blocks of validation and of the parameter pytrees, shared by every subpackage.

Validation runs in plain NumPy on concrete values before anything is traced; each check raises
``ValueError`` naming the parameter, the rule and the value. Leaves may carry leading batch axes
(a batch of variants): the checks apply to every variant. A broken value rule raises
:class:`InvalidValues`, a ``ValueError`` that also carries the mask of the entries that break it, so
that a batch of variants can be checked at once and the invalid ones counted
(:func:`quadswitch_jax.sim.validation.invalid_variants`).
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np


SEED_LIMIT = 2 ** 32
"""Seeds (of sweeps, pools, the CLI's ``--seed``) are integers in [0, SEED_LIMIT): ``jax.random.key`` keeps only
the low 32 bits of a larger seed in float32 mode (2**32 + 5 would draw seed 5's variants) and refuses >= 2**63."""


def pytree_dataclass(cls):
    """A frozen dataclass registered as a pytree whose fields are all array leaves."""
    return jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))


def leaf(value, dtype=None) -> jax.Array:
    """``value`` (a number, list or NumPy array) as a device array of ``dtype`` (default: the default float, float32
    or float64 under ``jax_enable_x64``), strongly typed. Made on the host and put on the device as it is:
    ``jnp.asarray``/``jnp.zeros`` of a Python value run a small conversion program (compiled once per shape and
    dtype, ~20-60 ms each on CPU, ~0.7 s for a preset), ``jax.device_put`` of a NumPy array runs none. The values
    are the same (NumPy rounds a float64 to float32 as XLA does)."""
    return jax.device_put(np.asarray(value, jax.dtypes.canonicalize_dtype(np.float64 if dtype is None else dtype)))


def zeros(*shape):
    """A ``default_factory`` for a zero leaf of ``shape``."""
    return lambda: leaf(np.zeros(shape))


def arr(x) -> np.ndarray:
    """A float64 NumPy copy of a (possibly device) array, for checks."""
    return np.asarray(jax.device_get(x), dtype=np.float64)


class InvalidValues(ValueError):
    """A value rule broken by some entries: the message names the parameter, the rule and the value;
    ``bad`` is the boolean mask of the offending entries (the checked array's shape, leading batch axes
    included), or None where the rule is not per entry."""

    def __init__(self, message: str, bad=None):
        super().__init__(message)
        self.bad = None if bad is None else np.asarray(bad, dtype=bool)


def require(ok, message) -> None:
    """Raise :class:`InvalidValues` (``message``, a string or a function giving it) unless every entry of ``ok`` holds."""
    ok = np.asarray(ok, dtype=bool)
    if not np.all(ok):
        raise InvalidValues(message() if callable(message) else message, ~ok)


def check_shape(name: str, value, trailing: tuple[int, ...]) -> np.ndarray:
    """``value`` as float64 NumPy, after checking its trailing shape and that it is finite."""
    a = arr(value)
    if a.ndim < len(trailing) or (trailing and a.shape[a.ndim - len(trailing):] != trailing):
        raise ValueError(f"{name} must have trailing shape {trailing} (with optional batch axes); got {a.shape}")
    require(np.isfinite(a), lambda: f"{name} must be finite; got {a}")
    return a


def check_positive(name: str, a: np.ndarray, what: str = "> 0") -> None:
    """Every entry of ``a`` > 0."""
    require(a > 0, lambda: f"{name} must be {what} (every entry); got min {a.min():.6g} in {np.array2string(a, precision=6)}")


def differs_from_default(group, skip=()) -> list[str]:
    """Names of the fields of a parameter group (a dataclass with defaults) that differ from the defaults
    (a value of another shape, one that does not broadcast to the default's, differs)."""
    default = type(group)()

    def same(a, b):
        try:
            return np.allclose(a, b, rtol=1e-6, atol=0.0)
        except ValueError:  # shapes that do not broadcast
            return False

    return [f.name for f in dataclasses.fields(group) if f.name not in skip
            and not same(arr(getattr(group, f.name)), arr(getattr(default, f.name)))]
