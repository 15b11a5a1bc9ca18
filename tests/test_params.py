import dataclasses
import warnings

import jax.numpy as jnp
import pytest

import quadswitch_jax as qs


def _with(group, **fields):
    scn = qs.paper_scenario()
    return dataclasses.replace(scn, **{group: dataclasses.replace(getattr(scn, group), **fields)})


@pytest.mark.parametrize(
    "group, fields, match",
    [
        ("vehicle", dict(mass=jnp.array([1.5, 0.0, 1.7])), r"vehicle\.mass"),
        ("vehicle", dict(mass=jnp.array([1.5, -1.0, 1.7])), r"vehicle\.mass"),
        ("vehicle", dict(inertia=jnp.array([[1e-5, 1e-5, 0.0]] * 3)), r"vehicle\.inertia"),
        ("vehicle", dict(arm=jnp.asarray(0.0)), r"vehicle\.arm"),
        ("gains", dict(k1=jnp.full((3, 4), 120.0).at[1, 2].set(-1.0)), r"gains\.k1.*positive definite"),
        ("gains", dict(k2=jnp.zeros((3, 4))), r"gains\.k2"),
        ("gains", dict(q=jnp.full((3, 8), 2.0).at[0, 0].set(0.0)), r"gains\.q"),
        ("gains", dict(d=jnp.full((3, 4), -1.0)), r"gains\.d"),
        ("gains", dict(alpha=jnp.full((3, 4), 0.4)), r"gains\.alpha violates \(9e\)"),
        ("gains", dict(boundary_layer=jnp.asarray(0.0)), r"boundary_layer"),
        ("gains", dict(kappa_fraction=jnp.asarray(1.0)), r"kappa_fraction"),
        ("gains", dict(k1=jnp.full((3, 3), 120.0)), r"gains\.k1 must have trailing shape"),
        ("adaptive_init", dict(zeta=jnp.full(3, 0.001)), r"\(9f\) zeta"),
        ("adaptive_init", dict(theta_hat=jnp.zeros((3, 4))), r"theta_hat"),
        ("initial", dict(euler=jnp.array([2.0, 0.0, 0.0])), r"initial\.euler"),
    ],
)
def test_bad_scenarios_raise_named_value_error(group, fields, match):
    with pytest.raises(ValueError, match=match):
        qs.validate_scenario(_with(group, **fields))


def test_alpha_threshold_is_varrho_over_two():
    varrho = float(qs.lyapunov_bounds(*(getattr(qs.paper_scenario().gains, k) for k in ("k1", "k2", "q"))).varrho_sigma.min())
    qs.validate_scenario(_with("gains", alpha=jnp.full((3, 4), varrho / 2 + 0.05)))
    with pytest.raises(ValueError, match="9e"):
        qs.validate_scenario(_with("gains", alpha=jnp.full((3, 4), varrho / 2 - 1e-3)))


def test_paper_inertias_warn_not_raise():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        qs.validate_scenario(qs.paper_scenario())
    msgs = [str(w.message) for w in caught if issubclass(w.category, qs.PhysicalPlausibilityWarning)]
    assert len(msgs) == 1 and "[2, 3]" in msgs[0]


@pytest.mark.parametrize(
    "fields, match",
    [(dict(dt=0.0), "dt"), (dict(dt=-1e-3), "dt"), (dict(dt=float("nan")), "dt"),
     (dict(t_final=1.0, dt=0.3), "whole number"), (dict(integrator="rk45"), "integrator"),
     (dict(timing="async"), "timing"), (dict(save_every=0), "save_every"),
     (dict(substeps=2, timing="continuous"), "substeps")],
)
def test_bad_configs(fields, match):
    with pytest.raises(ValueError, match=match):
        qs.validate_config(qs.paper_config(**fields))


def test_simulate_validates_before_tracing():
    bad = _with("vehicle", mass=jnp.array([1.5, 0.0, 1.7]))
    with pytest.raises(ValueError, match="mass"):
        qs.simulate(bad, qs.paper_config(t_final=0.01))
