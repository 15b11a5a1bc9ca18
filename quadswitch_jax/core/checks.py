"""Building blocks of validation and of the parameter pytrees, shared by every subpackage.

Validation runs in plain NumPy on concrete values before anything is traced; each check raises
``ValueError`` naming the parameter, the rule and the value. Leaves may carry leading batch axes
(a batch of variants): the checks apply to every variant.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


def pytree_dataclass(cls):
    """A frozen dataclass registered as a pytree whose fields are all array leaves."""
    return jax.tree_util.register_dataclass(dataclasses.dataclass(frozen=True)(cls))


def zeros(*shape):
    """A ``default_factory`` for a zero leaf of ``shape``."""
    return lambda: jnp.zeros(shape)


def arr(x) -> np.ndarray:
    """A float64 NumPy copy of a (possibly device) array, for checks."""
    return np.asarray(jax.device_get(x), dtype=np.float64)


def check_shape(name: str, value, trailing: tuple[int, ...]) -> np.ndarray:
    """``value`` as float64 NumPy, after checking its trailing shape and that it is finite."""
    a = arr(value)
    if a.ndim < len(trailing) or (trailing and a.shape[a.ndim - len(trailing):] != trailing):
        raise ValueError(f"{name} must have trailing shape {trailing} (with optional batch axes); got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite; got {a}")
    return a


def check_positive(name: str, a: np.ndarray, what: str = "> 0") -> None:
    """Every entry of ``a`` > 0."""
    if not np.all(a > 0):
        raise ValueError(f"{name} must be {what} (every entry); got min {a.min():.6g} in {np.array2string(a, precision=6)}")


def differs_from_default(group, skip=()) -> list[str]:
    """Names of the fields of a parameter group (a dataclass with defaults) that differ from the defaults."""
    default = type(group)()
    return [f.name for f in dataclasses.fields(group) if f.name not in skip
            and not np.allclose(arr(getattr(group, f.name)), arr(getattr(default, f.name)), rtol=1e-6, atol=0.0)]
