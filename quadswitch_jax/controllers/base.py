"""The interface every controller implements: what it sees (:class:`Measurement`), what it returns
(:class:`ControlOutput`) and the record the registry keeps of it (:class:`Controller`)."""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from quadswitch_jax.core.linalg import safe_norm


class Measurement(NamedTuple):
    """What the controller sees at t_k (after the sensor model), all ``(4,)`` over q = (z, phi, theta, psi).

    Attributes:
        q: measured q.
        q_dot: measured q'.
        error: e = q - q_d (measured q, the reference of the inner loop).
        error_rate: e' = q' - q_d'.
        qdd_desired: q_d''.
        accel: measured q'' (Assumption 1, Remark 4), possibly delayed, biased and noisy.
    """

    q: jax.Array
    q_dot: jax.Array
    error: jax.Array
    error_rate: jax.Array
    qdd_desired: jax.Array
    accel: jax.Array


class ControlOutput(NamedTuple):
    """One evaluation of a law: the command and what observers record about it.

    Attributes:
        tau: ``(4,)`` commanded (T, tau_phi, tau_theta, tau_psi), held over the control period.
        r_norm: ``()`` ||r_sigma|| of (4) (0 for the baselines).
        rho: ``()`` rho_sigma of (8) (0 for the baselines).
        xi_norm: ``()`` ||xi|| = ||(e, e')|| of the measured error.
    """

    tau: jax.Array
    r_norm: jax.Array
    rho: jax.Array
    xi_norm: jax.Array


class Controller(NamedTuple):
    """A controller as a pure ``(init, step)`` pair, and what the rest of the package needs to know of it.

    Attributes:
        name: the ``SimConfig.controller`` name.
        init: ``scenario -> state``.
        step: ``(state, measurement, scenario, derived, sigma, dt) -> (ControlOutput, state)``.
        switched: True when the law follows the controller's switching signal; False when it
            always uses subsystem 1 (``sigma`` is then 0 for it and in the recorded modes).
        static_error: ``(scenario, plant_mode, controller_mode) -> e_z*``, the height error the law
            settles to under a constant payload (what sweeps measure re-settling around).
        gains_group: the parameter group that holds its design: a ``Scenario`` field (``"gains"``:
            :class:`GainParams` of the paper's law; ``"baseline"``: :class:`BaselineGains`), or the name of
            a group of its own, kept in ``Scenario.custom`` (then ``gains_type`` is set).
        adaptive: True when it runs the adaptive laws (9) (it then has the adaptive states ``scenario.adaptive_init``).
        feeds_back_accel: True when it reads the measured q'' (Remark 4); the baselines do not.
        validate: ``(scenario, config) -> None``, raises ``ValueError`` for parameters it cannot run with
            (checks beyond the core's; called by :func:`quadswitch_jax.sim.validation.validate_options`).
        tunable: the leaves of its group the tuner may move (each > 0, tuned as exp of a free parameter, but
            the adaptive law's alpha, which follows (9e)); empty: not tunable.
        tuned_by_default: the leaves ``quadswitch tune`` moves when ``--leaves`` is not given.
        gains_type: for a group of its own, the pytree dataclass of that group (its defaults are the
            group's defaults wherever a scenario does not set it; files, sweep paths and the tuner read
            it by the group's name); None for a ``Scenario`` field.
        trim_state: ``(scenario, sigma, static_error) -> state``, its state at the hover trim of phase
            ``sigma`` (the linearisation point of :mod:`quadswitch_jax.analysis`); None: ``init(scenario)``.
        rates: ``(state, measurement, scenario, derived, sigma) -> (ControlOutput, state_dot)``, the law and
            the time derivative of its state, for ``SimConfig.timing = "continuous"`` (evaluated in every
            integrator stage); None: the controller runs with the zero-order hold only.
    """

    name: str
    init: Callable[[Any], Any]
    step: Callable[..., tuple[ControlOutput, Any]]
    switched: bool
    static_error: Callable[..., jax.Array]
    gains_group: str
    adaptive: bool
    feeds_back_accel: bool
    validate: Callable[[Any, Any], None]
    tunable: tuple = ()
    tuned_by_default: tuple = ()
    gains_type: type | None = None
    trim_state: Callable[..., Any] | None = None
    rates: Callable[..., tuple[ControlOutput, Any]] | None = None


def xi_norm(error, error_rate):
    """||xi|| = ||(e, e')||."""
    return safe_norm(jnp.concatenate([error, error_rate]))
