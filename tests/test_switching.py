import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax import sweep as sw
from quadswitch_jax.core.switching import adt_threshold_numpy, validate_schedule
from tests.reference_model import lyapunov_P


def test_adt_threshold_matches_numpy_eigenvalues():
    g = qs.paper_scenario().gains
    Ps = [lyapunov_P(np.asarray(g.k1[s]), np.asarray(g.k2[s]), np.asarray(g.q[s])) for s in range(3)]
    ev = [np.linalg.eigvalsh(P) for P in Ps]
    mu = max(e.max() for e in ev) / min(e.min() for e in ev)
    varrho = min(2.0 / e.max() for e in ev)
    expected = np.log(mu) / (0.9 * varrho)
    adt = qs.adt_threshold(g)
    np.testing.assert_allclose(adt.threshold, expected, rtol=1e-10)
    np.testing.assert_allclose(adt.mu, 298.0, rtol=1e-3)  # docs/model.md: mu = 298.0, varrho = 0.93645
    np.testing.assert_allclose(adt.varrho, 0.93645, rtol=1e-4)
    np.testing.assert_allclose(adt.threshold, 6.7597, rtol=1e-4)  # the formula as printed; the paper says 6.57
    np.testing.assert_allclose(adt_threshold_numpy(g).threshold, expected, rtol=1e-10)  # the checks' NumPy form


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_checks_numpy_bounds_are_the_traced_ones(dtype):
    """validate's (9e) and the ADT check's (10) run the Lyapunov bounds in NumPy (xp=np), the rollout and the tuner
    in JAX: on random positive gains with leading batch axes both give the same numbers in the gains' own dtype."""
    rng = np.random.default_rng(0)
    k1, k2 = (rng.uniform(0.5, 50.0, (5, 3, 4)).astype(dtype) for _ in range(2))
    q = rng.uniform(0.5, 20.0, (5, 3, 8)).astype(dtype)
    with jax.enable_x64(dtype == np.float64):
        traced = jax.jit(qs.lyapunov_bounds)(k1, k2, q)
        host = qs.lyapunov_bounds(k1, k2, q, np)
        for a, b in zip(host, traced):
            assert isinstance(a, np.ndarray) and a.dtype == b.dtype == dtype  # NumPy's own: no program compiled
            np.testing.assert_allclose(a, np.asarray(b), rtol=4 * np.finfo(dtype).eps)
        g = dataclasses.replace(qs.as_dtype(qs.paper_scenario(), dtype).gains, k1=k1[0], k2=k2[0], q=q[0])
        for a, b in zip(adt_threshold_numpy(g), jax.jit(qs.adt_threshold)(g)):
            assert isinstance(a, (np.ndarray, np.generic)) and a.dtype == dtype
            np.testing.assert_allclose(a, np.asarray(b), rtol=8 * np.finfo(dtype).eps)


def _brute_force_adt_ok(times, adt, n0, t_end):
    """Check N(t1, t2) <= N0 + (t2 - t1)/adt on a dense grid of intervals (independent of the formula)."""
    grid = np.unique(np.concatenate([np.linspace(0, t_end, 301), times, times + 1e-9, times - 1e-9]))
    for t1, t2 in itertools.combinations(grid, 2):
        count = np.sum((times >= t1) & (times < t2))
        if count > n0 + (t2 - t1) / adt + 1e-12:
            return False
    return True


def test_schedule_adt_and_definition1():
    times = np.array(qs.sim.scenarios.PAPER_SWITCH_TIMES)
    assert qs.schedule_average_dwell_time(times, 2) == pytest.approx(18.5)  # (45 - 8) / (4 - 2)
    assert qs.schedule_average_dwell_time(times, 1) == pytest.approx(3.0)  # 11 - 8
    assert qs.satisfies_definition1(times, 18.5, 2) and not qs.satisfies_definition1(times, 18.6, 2)
    assert _brute_force_adt_ok(times, 18.5 - 1e-6, 2, 60) and not _brute_force_adt_ok(times, 19.0, 2, 60)
    # the paper schedule violates (10) with N0 = 1 and satisfies it with the default N0 = 2
    threshold = float(qs.adt_threshold(qs.paper_scenario().gains).threshold)
    assert qs.schedule_average_dwell_time(times, 1) < threshold < qs.schedule_average_dwell_time(times)
    assert qs.schedule_average_dwell_time([5.0, 50.0], 2) == np.inf
    # a schedule with ADT between 6.57 and 6.76 s violates (10) (docs/model.md)
    assert not qs.satisfies_definition1([1.0, 7.7, 14.4], threshold, 1)


@pytest.mark.parametrize("seed", range(5))
def test_random_schedules_satisfy_definition1(seed):
    """The sweep's schedule sampler (JAX) gives schedules that satisfy Definition 1, checked by brute force."""
    spec = sw.ScheduleSpec(dwell_time=6.8, chatter_bound=2, max_switches=10)
    s = sw.sample_schedule(spec, jax.random.key(seed), 3, 60.0, jnp.float64)
    times = qs.finite_switch_times(s)
    assert times.size >= 2
    assert qs.satisfies_definition1(times, 6.8, 2)
    assert _brute_force_adt_ok(times, 6.8, 2, 60.0)
    validate_schedule(s, 3)
    assert s.switch_times.shape == (10,)


@pytest.mark.parametrize("seed", range(6))
def test_jax_average_dwell_time_equals_numpy(seed):
    """The sweep's JAX ADT (vmapped over padded schedules) equals the NumPy one of Definition 1."""
    rng = np.random.default_rng(seed)
    n0 = float(rng.choice([1.0, 2.0, 3.0]))
    k = int(rng.integers(1, 9))
    times = np.sort(rng.uniform(0.0, 60.0, k))
    padded = np.concatenate([times, np.full(10 - k, np.inf)])
    got = float(qs.average_dwell_time(jnp.asarray(padded), n0))
    want = qs.schedule_average_dwell_time(times, n0)
    assert got == pytest.approx(want, rel=1e-12) if np.isfinite(want) else got == np.inf
    batch = jnp.stack([jnp.asarray(padded), jnp.full(10, jnp.inf)])
    both = np.asarray(jax.vmap(lambda t: qs.average_dwell_time(t, n0))(batch))
    assert both[0] == pytest.approx(want, rel=1e-12) if np.isfinite(want) else both[0] == np.inf
    assert both[1] == np.inf


def test_active_mode_piecewise_constant():
    s = qs.make_schedule([1.0, 2.5], [1, 3, 2], pad_to=4)
    f = jax.jit(jax.vmap(lambda t: qs.active_mode(s, t)))
    got = np.asarray(f(jnp.array([0.0, 0.999, 1.0, 2.0, 2.5, 100.0])))
    np.testing.assert_array_equal(got, [0, 0, 2, 2, 1, 1])


@pytest.mark.parametrize(
    "times, ids, match",
    [([1.0, 0.5], [1, 2, 3], "strictly increasing"),
     ([1.0], [1, 4], "unknown subsystem"),
     ([1.0], [1, 1], "change the subsystem"),
     ([-1.0], [1, 2], ">= 0")],
)
def test_bad_schedules(times, ids, match):
    with pytest.raises(ValueError, match=match):
        validate_schedule(qs.make_schedule(times, ids), 3, "plant_schedule")


def test_make_schedule_rejects_zero_based_ids():
    with pytest.raises(ValueError, match="1-based"):
        qs.make_schedule([1.0], [0, 1])


def test_one_adt_rule_for_every_reader():
    """``check_adt`` (simulate's summary, the design report, the tuner) and ``dwell_time_suffices`` (also a
    sweep's traced ``adt_ok`` column): hand-checked values on the paper scenario and the edge cases."""
    from quadswitch_jax.core.switching import check_adt, dwell_time_suffices

    paper = qs.paper_scenario()
    a = check_adt(paper.gains, paper.plant_schedule, 60.0, 2)
    assert a.threshold == pytest.approx(6.7597, abs=1e-3) and a.chatter_bound == 2
    # switches at 8, 11, 30, 45 s: with N0 = 2 the tightest interval holds all 4, (45 - 8) / (4 - 2) = 18.5 s
    assert a.schedule_adt == pytest.approx(18.5) and a.satisfied is True
    one = check_adt(paper.gains, paper.plant_schedule, 60.0, 1)
    assert one.schedule_adt == pytest.approx(3.0) and one.satisfied is False  # 11 - 8 < 6.76 s
    assert check_adt(paper.gains, paper.plant_schedule, 40.0, 2).schedule_adt == pytest.approx(22.0)  # (30 - 8) / 1
    assert check_adt(paper.gains, paper.plant_schedule, 15.0, 2).schedule_adt == np.inf  # 2 switches, not > N0
    assert [bool(dwell_time_suffices(adt, thr)) for adt, thr in [(7.0, 6.0), (6.0, 6.0), (5.0, 6.0), (np.inf, np.inf)]] \
        == [True, False, False, True]
    traced = jax.jit(dwell_time_suffices)(jnp.asarray([7.0, 5.0, jnp.inf]), jnp.asarray([6.0, 6.0, jnp.inf]))
    assert traced.tolist() == [True, False, True]
