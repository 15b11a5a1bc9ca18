"""Stability margins from the linearised step: the spectral radius (exact, and a differentiable
surrogate), the largest stable control period by bisection on it, and the same edge found by
simulation from a settled hover (docs/analysis.md). The map, its layout and the Jacobian are
:mod:`quadswitch_jax.analysis.jacobian`."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from quadswitch_jax.analysis.jacobian import (
    StateLayout,
    dt_free_config,
    jacobian_traced,
    checked_layout,
    flat_state,
    full_jacobian,
    modes,
    radius_function,
    state_layout,
)
from quadswitch_jax.analysis.trim import (
    DEFAULT_SETTLE_TIME,
    NULL_OBSERVER,
    Trim,
    check_options,
    check_sigma,
    frozen_scenario,
    settle_run,
    trim_point,
)
from quadswitch_jax.sim.params import Scenario, SimConfig
from quadswitch_jax.sim.rollout import derive, step
from quadswitch_jax.core.state import actuated

# -------------------------------------------------------------------------- differentiable spectral radius


def power_radius(jacobian, iterations: int = 16):
    """Smooth surrogate of the spectral radius: ||J^k||_F^(1/k) with k = 2^iterations.

    J^k is formed by repeated squaring, renormalised at every squaring (so it neither overflows nor
    underflows): with A_0 = J / ||J||, A_i = A_{i-1}^2 / c_i, c_i = ||A_{i-1}^2||,
    ||J^k||^(1/k) = ||J|| prod_i c_i^(2^-i). By Gelfand's formula it tends to rho(J) from above; the
    excess is a factor C^(1/k), C of the order of the dominant modes' multiplicity and eigenvector
    conditioning (k = 4096: a factor 1.0002 for C = 2, 1.0011 for C = 100). Smooth wherever J^k != 0,
    also where eigenvalues coincide or cross (where max |eig| has no derivative).
    """
    norm = jnp.linalg.norm(jacobian)
    a = jacobian / norm
    log_r = jnp.log(norm)
    for i in range(1, iterations + 1):
        a = a @ a
        c = jnp.linalg.norm(a)
        a = a / c
        log_r = log_r + jnp.log(c) / 2.0 ** i
    return jnp.exp(log_r)


def spectral_radius(scenario: Scenario, config: SimConfig, sigma: int, *, dt: float | None = None, adaptive="initial",
                    include_adaptive: bool = False, method: str = "power", power_iterations: int = 16,
                    t_trim: float = 0.0, disturbance: str = "off", settle_time: float = DEFAULT_SETTLE_TIME):
    """The spectral radius of the one-step Jacobian at the trim of phase ``sigma``, as a JAX scalar that
    ``jax.grad`` goes through (with respect to any leaf of ``scenario``: K1, K2, Q, D, the body, ...).

    ``method="power"`` (default): the surrogate ||J^k||_F^(1/k), k = 2^power_iterations
    (:func:`power_radius`): smooth everywhere, slightly above rho (relative excess ~1e-3 or less at
    k = 4096). ``method="eig"``: max |jnp.linalg.eigvals(J)|, exact, but its derivative (JAX's CPU
    eigenvalue JVP) needs simple eigenvalues: it is undefined where eigenvalues coincide (the PD's four
    identical axes, every complex pair's tie in |lambda|) and jumps where the dominant mode changes.
    A tuner's margin constraint: ``spectral_radius(s, config, sigma, dt=dt * (1 + margin)) < 1`` (the
    sampled loop stays stable with the control period stretched by ``margin``).

    Options are checked (``ValueError``) before tracing; the scenario's values are not (validate it
    once, concretely, with ``validate_scenario``). Other arguments as in :func:`linearize`.
    """
    sigma = check_sigma(scenario, sigma)
    dt = config.dt if dt is None else dt
    check_options(adaptive=adaptive, disturbance=disturbance, t_trim=t_trim, settle_time=settle_time, dt=dt,
                  include_adaptive=include_adaptive)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    if not (isinstance(power_iterations, int) and 1 <= power_iterations <= 40):
        raise ValueError(f"power_iterations must be an integer in 1..40 (k = 2^power_iterations); got {power_iterations!r}")
    trim = trim_point(scenario, config, sigma, adaptive=adaptive, t_trim=t_trim, disturbance=disturbance,
                      settle_time=settle_time)
    layout = state_layout(trim.state, config, sigma, include_adaptive=include_adaptive)
    v = flat_state(trim.state)
    j = jacobian_traced(v, jnp.asarray(dt, v.dtype), trim.scenario, trim.state, config=dt_free_config(config))
    kept = jnp.asarray(layout.kept)
    j = j[kept][:, kept]
    if method == "eig":
        return jnp.max(jnp.abs(jnp.linalg.eigvals(j)))
    return power_radius(j, power_iterations)

DEFAULT_DT_BOUNDS = (1e-5, 0.1)
"""s, the bracket of the edge search: the largest stable dt is sought in it."""
METHODS = ("power", "eig")



# ------------------------------------------------------------------------------------ the edge in dt


class StabilityEdge(NamedTuple):
    """The largest stable control period predicted from the spectral radius rho(dt) of the one-step Jacobian.

    Attributes:
        status: ``"edge"`` (found inside the bounds), ``"stable_throughout"`` (rho < 1 on the whole
            grid: the edge is above the upper bound) or ``"unstable_throughout"`` (rho >= 1 at the lower bound).
        dt_edge: s, largest dt with rho < 1 below the first crossing (``None`` if unstable throughout;
            the upper bound if stable throughout).
        dt_unstable: s, smallest dt found with rho >= 1 (``None`` if stable throughout).
        bounds: (lower, upper) s, the bracket searched.
        radius_at_edge: rho(dt_edge).
        regained_at: a grid dt above the first crossing where rho < 1 again (non-monotone), else ``None``.
        evaluations: Jacobians evaluated.
        crossing_axis: the coordinate group of the mode that leaves the unit disc at ``dt_unstable``
            (:attr:`Mode.axis`), when known.
        crossing_eigenvalue: that mode's lambda at ``dt_unstable`` (near -1: a sign-alternating mode).
    """

    status: str
    dt_edge: float | None
    dt_unstable: float | None
    bounds: tuple
    radius_at_edge: float | None
    regained_at: float | None
    evaluations: int
    crossing_axis: str | None = None
    crossing_eigenvalue: complex | None = None


def search_edge(radius: Callable[[float], float], bounds=DEFAULT_DT_BOUNDS, *, n_grid: int = 40,
                rtol: float = 1e-4) -> StabilityEdge:
    """The first crossing of rho(dt) = 1: a log-spaced grid of ``n_grid`` points over ``bounds``, then
    bisection of the first bracket [stable, unstable] to a relative width ``rtol``."""
    lo, hi = check_bounds(bounds)
    if not (isinstance(n_grid, int) and n_grid >= 2):
        raise ValueError(f"n_grid must be an integer >= 2; got {n_grid!r}")
    if not (isinstance(rtol, float) and 0 < rtol < 1):
        raise ValueError(f"rtol must be a float in (0, 1); got {rtol!r}")
    grid = np.geomspace(lo, hi, n_grid)
    rho = []
    first = None
    for i, dt in enumerate(grid):
        rho.append(radius(float(dt)))
        if rho[-1] >= 1.0:
            first = i
            break
    evals = len(rho)
    if first is None:
        return StabilityEdge("stable_throughout", hi, None, (lo, hi), rho[-1], None, evals)
    if first == 0:
        return StabilityEdge("unstable_throughout", None, lo, (lo, hi), None, None, evals)
    a, b, rho_a = float(grid[first - 1]), float(grid[first]), rho[first - 1]
    while (b - a) > rtol * a:
        mid = math.sqrt(a * b)
        r = radius(mid)
        evals += 1
        if r < 1.0:
            a, rho_a = mid, r
        else:
            b = mid
    regained = None
    for dt in grid[first + 1:]:
        evals += 1
        if radius(float(dt)) < 1.0:
            regained = float(dt)
            break
    return StabilityEdge("edge", a, b, (lo, hi), rho_a, regained, evals)


def with_crossing(edge: StabilityEdge, trim: Trim, config: SimConfig, layout: StateLayout) -> StabilityEdge:
    """``edge`` with the mode that leaves the unit disc at ``edge.dt_unstable`` named (its largest |lambda|)."""
    if edge.dt_unstable is None:
        return edge
    j = full_jacobian(trim, config, edge.dt_unstable)[np.ix_(layout.kept, layout.kept)]
    top = modes(j, layout.kept_labels, edge.dt_unstable)[0]
    return edge._replace(crossing_axis=top.axis, crossing_eigenvalue=top.eigenvalue)


def check_bounds(bounds) -> tuple[float, float]:
    try:
        lo, hi = (float(b) for b in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"dt_bounds must be two control periods (lower, upper) in s; got {bounds!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"dt_bounds must satisfy 0 < lower < upper (s, finite); got {bounds!r}")
    return lo, hi


def stability_edge(scenario: Scenario, config: SimConfig, sigma: int, *, adaptive="initial",
                   include_adaptive: bool = False, t_trim: float = 0.0, disturbance: str = "off",
                   settle_time: float = DEFAULT_SETTLE_TIME, dt_bounds=DEFAULT_DT_BOUNDS, n_grid: int = 40,
                   rtol: float = 1e-4, trim: Trim | None = None) -> StabilityEdge:
    """The largest stable control period of phase ``sigma`` (0-based): :func:`search_edge` on the spectral
    radius of the one-step Jacobian (:func:`linearize`) as a function of dt.

    The trim does not depend on dt (e* and the hover command do not; adaptive values from
    ``"settled"``/``"run_end"`` are those found at ``config.dt`` and held for every dt). One compile
    serves every dt (dt is traced through ``step``).
    """
    sigma = check_sigma(scenario, sigma)
    check_options(adaptive=adaptive, disturbance=disturbance, t_trim=t_trim, settle_time=settle_time,
                  include_adaptive=include_adaptive)
    check_bounds(dt_bounds)
    if trim is None:
        trim = trim_point(scenario, config, sigma, adaptive=adaptive, t_trim=t_trim, disturbance=disturbance,
                          settle_time=settle_time)
    layout, _ = checked_layout(trim, config, sigma, include_adaptive=include_adaptive, dt=config.dt)
    edge = search_edge(radius_function(trim, config, layout), dt_bounds, n_grid=n_grid, rtol=rtol)
    return with_crossing(edge, trim, config, layout)


# ------------------------------------------------------------------------------ the edge in simulation


class SimulatedEdge(NamedTuple):
    """The largest stable control period found by simulation, restarting from a settled hover.

    Attributes:
        dt_stable: s, largest dt found stable (``None`` if the lower bound already grows).
        dt_unstable: s, smallest dt found unstable (``None`` if stable up to the upper bound).
        bounds: (lower, upper) s searched.
        n_steps: steps of each restart.
        growth: the rate growth factor that counts as unstable.
        perturbation: the initial offset added to z (m) and to phi, theta, psi (rad) of the settled state.
        settle_time: s, the settling run the restarts begin from (at ``config.dt``).
    """

    dt_stable: float | None
    dt_unstable: float | None
    bounds: tuple
    n_steps: int
    growth: float
    perturbation: float
    settle_time: float


def _growth(dt, scenario, state, config, n_steps):
    """(max ||q'|| over the last quarter of a restart) / (max over its first quarter), and divergence."""
    cfg = dataclasses.replace(config, dt=dt)
    derived = derive(scenario, dt)

    def one(c, _):
        s, _ = step((c, ()), scenario, derived, cfg, NULL_OBSERVER)
        _, q_dot = actuated(s.plant)
        return s, jnp.sqrt(jnp.sum(q_dot * q_dot))

    final, rate = lax.scan(one, state, None, length=n_steps)
    quarter = n_steps // 4
    tiny = jnp.finfo(rate.dtype).tiny
    return (jnp.max(rate[3 * quarter:]) + tiny) / (jnp.max(rate[:quarter]) + tiny), final.diverged


@functools.partial(jax.jit, static_argnames=("config", "n_steps"))
def _restarts(dts, scenario, state, config, n_steps):
    return jax.vmap(lambda dt: _growth(dt, scenario, state, config, n_steps))(dts)


def simulated_edge(scenario: Scenario, config: SimConfig, sigma: int, *, settle_time: float = DEFAULT_SETTLE_TIME,
                   t_trim: float = 0.0, disturbance: str = "off", dt_bounds=(5e-4, 0.05), n_steps: int = 4000,
                   perturbation: float = 1e-3, growth: float = 10.0, n_grid: int = 16,
                   rounds: int = 3) -> SimulatedEdge:
    """The stability edge in dt by simulation, where the linearisation applies: from a settled hover.

    A constant-phase run of ``settle_time`` s at ``config.dt`` from the trim
    (:func:`~quadswitch_jax.analysis.trim.settle_run`) gives a settled state (plant and adaptive gains,
    which keep adapting during the restarts: nothing is frozen here). From it, offset by
    ``perturbation`` in z and in each attitude angle, the closed loop is restarted for ``n_steps``
    steps at each candidate dt (vmapped, one compile). A dt is unstable when the run diverges
    (``SimConfig.divergence_bound``) or the largest ||q'|| of the last quarter of the restart exceeds
    ``growth`` (10) times the largest of its first quarter. (A stable loop's rates decay towards the
    hover whatever its exact offset; a slow, lightly damped mode may still swing its rate up by a
    small factor within a short restart, which is why the test is a factor 10 and not 1. An
    unstable mode is detected once |lambda|^(3 n_steps / 4) exceeds ~10: |lambda| > 1.0008 at 4000 steps.)
    The search: a log-spaced grid of ``n_grid`` over ``dt_bounds``, then ``rounds - 1`` linear grids
    inside the first [stable, unstable] bracket.
    """
    sigma = check_sigma(scenario, sigma)
    check_options(disturbance=disturbance, t_trim=t_trim, settle_time=settle_time)
    if not (isinstance(perturbation, (int, float)) and math.isfinite(perturbation) and perturbation > 0):
        raise ValueError(f"perturbation must be a finite offset > 0 (m and rad); got {perturbation!r}")
    lo, hi = check_bounds(dt_bounds)
    for name, value, least in (("n_steps", n_steps, 8), ("n_grid", n_grid, 2), ("rounds", rounds, 1)):
        if not (isinstance(value, int) and value >= least):
            raise ValueError(f"{name} must be an integer >= {least}; got {value!r}")
    if not (isinstance(growth, (int, float)) and growth > 1):
        raise ValueError(f"growth must be a factor > 1; got {growth!r}")
    settled = settle_run(scenario, config, sigma, t_trim=t_trim, disturbance=disturbance, settle_time=settle_time)
    plant = settled.plant
    plant = dataclasses.replace(plant, position=plant.position.at[2].add(perturbation), euler=plant.euler + perturbation)
    start = dataclasses.replace(settled, plant=plant, step=jnp.zeros_like(settled.step))
    frozen = frozen_scenario(scenario, sigma, t_trim=t_trim, disturbance=disturbance)
    dtype = plant.position.dtype
    grid = np.geomspace(lo, hi, n_grid)
    stable, unstable = None, None
    for _ in range(rounds):
        ratio, diverged = _restarts(jnp.asarray(grid, dtype), frozen, start, config=dt_free_config(config),
                                    n_steps=n_steps)
        bad = np.asarray(diverged) | ~(np.asarray(ratio, np.float64) <= growth)
        if not bad.any():  # only in the first round: the refined grids end at a known unstable dt
            stable = float(grid[-1])
            break
        first = int(np.argmax(bad))
        unstable = float(grid[first])
        if first == 0:  # in a refined grid the first point is the known stable one, so only in the first round
            break
        stable = float(grid[first - 1])
        grid = np.linspace(stable, unstable, n_grid)
    return SimulatedEdge(stable, unstable, (lo, hi), n_steps, float(growth), float(perturbation), float(settle_time))
