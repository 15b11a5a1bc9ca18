"""Differentiable Lyapunov solve for the diagonal-gain error dynamics, eigen-bounds, safe norms.

With K1, K2 and Q diagonal, A_sigma = [[0, I], [-K1, -K2]] couples e_i only with e'_i, so the 8x8
Lyapunov equation A^T P + P A = -Q (used by (4) and (10)) splits into four 2x2 ones with a closed
form. For one coordinate, a = k1_i, b = k2_i, Q block diag(q_i, q_{4+i}):

    p12 = q_i / (2 a),   p22 = (q_{4+i} + 2 p12) / (2 b),   p11 = a p22 + b p12.

P is then block-diagonal after the permutation (e_1, e'_1, ..., e_4, e'_4), its eigenvalues are
those of the four 2x2 blocks, and everything here is smooth in (K1, K2, Q) for jax.grad.

The solve and its bounds take ``xp``, the array namespace (``jax.numpy`` by default; ``numpy`` for concrete
checks outside a trace: the same formulas with no program to compile).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class LyapunovBlocks(NamedTuple):
    """Entries of the 2x2 blocks of P_sigma, each ``(..., 4)``: P restricted to (e_i, e'_i)."""

    p11: jax.Array
    p12: jax.Array
    p22: jax.Array


class LyapunovBounds(NamedTuple):
    """Spectral quantities of (9d), (10), (11), each ``(..., N)`` unless noted.

    Attributes:
        lam_min_p: lambda_min(P_sigma) (varrho_m sigma).
        lam_max_p: lambda_max(P_sigma) (varrho_M sigma).
        lam_min_q: lambda_min(Q_sigma).
        varrho_sigma: lambda_min(Q_sigma) / lambda_max(P_sigma), used in (9d) and (9e).
    """

    lam_min_p: jax.Array
    lam_max_p: jax.Array
    lam_min_q: jax.Array
    varrho_sigma: jax.Array


def lyapunov_blocks(k1, k2, q, xp=jnp) -> LyapunovBlocks:
    """Solve A^T P + P A = -Q for diagonal K1, K2 (``(..., 4)``) and Q (``(..., 8)``) in closed form."""
    k1, k2, q = xp.asarray(k1), xp.asarray(k2), xp.asarray(q)
    q_pos, q_vel = q[..., :4], q[..., 4:]
    p12 = q_pos / (2.0 * k1)
    p22 = (q_vel + 2.0 * p12) / (2.0 * k2)
    p11 = k1 * p22 + k2 * p12
    return LyapunovBlocks(p11, p12, p22)


def lyapunov_matrix(k1, k2, q) -> jax.Array:
    """Assemble the full 8x8 P_sigma (ordering xi = (e, e')) from :func:`lyapunov_blocks`."""
    b = lyapunov_blocks(k1, k2, q)
    top = jnp.concatenate([_diag(b.p11), _diag(b.p12)], axis=-1)
    bottom = jnp.concatenate([_diag(b.p12), _diag(b.p22)], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def _diag(v):
    return v[..., :, None] * jnp.eye(v.shape[-1], dtype=v.dtype)


def _block_eigs(b: LyapunovBlocks, xp=jnp):
    mean = 0.5 * (b.p11 + b.p22)
    radius = xp.sqrt((0.5 * (b.p11 - b.p22)) ** 2 + b.p12**2)
    return mean - radius, mean + radius


def lyapunov_bounds(k1, k2, q, xp=jnp) -> LyapunovBounds:
    """Eigen-bounds of P_sigma and Q_sigma for every subsystem (leading axes are kept)."""
    return bounds_from_blocks(lyapunov_blocks(k1, k2, q, xp), q, xp)


def bounds_from_blocks(blocks: LyapunovBlocks, q, xp=jnp) -> LyapunovBounds:
    """:func:`lyapunov_bounds` from already solved blocks of P (and the diagonal of Q)."""
    lo, hi = _block_eigs(blocks, xp)
    lam_min_p = xp.min(lo, axis=-1)
    lam_max_p = xp.max(hi, axis=-1)
    lam_min_q = xp.min(xp.asarray(q), axis=-1)
    return LyapunovBounds(lam_min_p, lam_max_p, lam_min_q, lam_min_q / lam_max_p)


def safe_norm(x, axis=-1):
    """Euclidean norm whose derivative at x = 0 is 0 instead of NaN."""
    sq = jnp.sum(x * x, axis=axis)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)
