"""Cross-check of one trajectory against the independent vectorised NumPy implementation in benchmarks/."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import quadswitch_jax as qs

_spec = importlib.util.spec_from_file_location("numpy_baseline", Path(__file__).resolve().parent.parent / "benchmarks" / "numpy_baseline.py")
numpy_baseline = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(numpy_baseline)


@pytest.mark.parametrize("integrator", ["rk2", "rk4"])
def test_numpy_baseline_matches_jax_rollout_through_a_switch(integrator):
    dt, t_final = 1e-3, 9.0  # through the first switch at 8 s
    prm = numpy_baseline.paper_arrays(2, np.float64)
    x, theta, zeta, gamma, errors = numpy_baseline.simulate(prm, dt, int(round(t_final / dt)), record_every=100,
                                                            integrator=integrator)
    res = qs.simulate(qs.paper_scenario(), qs.paper_config(t_final=t_final, save_every=100, integrator=integrator))
    p = res.final.plant
    x_jax = np.concatenate([np.asarray(p.position), np.asarray(p.euler), np.asarray(p.velocity), np.asarray(p.euler_rates)])
    # same discrete algorithm in float64: agreement to accumulated round-off; the unactuated x, y
    # (indices 0, 1, 6, 7) integrate the drift and amplify it to ~3e-9 relative
    lateral = [0, 1, 6, 7]
    actuated = [i for i in range(12) if i not in lateral]
    np.testing.assert_allclose(x[0, actuated], x_jax[actuated], rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(x[0, lateral], x_jax[lateral], rtol=1e-7)
    np.testing.assert_allclose(theta[0], res.final.adaptive.theta_hat, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(zeta[0], res.final.adaptive.zeta, rtol=1e-9)
    np.testing.assert_allclose(gamma[0], res.final.adaptive.gamma, rtol=1e-9)
    np.testing.assert_allclose(errors[:, 0], np.asarray(res.trajectory.error)[:-1], rtol=1e-9, atol=1e-11)
