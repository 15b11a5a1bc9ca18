"""Tests run with float64 available; float32 runs cast their inputs explicitly (``as_dtype``).

Compiled programs go to a persistent cache in ``.jax_cache/`` (git-ignored), which the CLI, notebook
and benchmark subprocesses inherit through the environment: the same program compiled in several
processes of one run (or in a later run) is compiled once; the pytest-xdist workers (``-n 2``) share it
too (an entry read while another worker writes it is a warning and a recompile in JAX, not an error).
"""

import os
from pathlib import Path

_CACHE = Path(__file__).resolve().parent.parent / ".jax_cache"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

LEVEL_ENV = "QUADSWITCH_TEST_XLA_LEVEL"
"""XLA CPU's backend optimisation level the suite compiles at: ``0`` by default, ``default`` for XLA's own (3).
Most of the suite's time is XLA compiling programs that run briefly; level 0 skips LLVM's optimisation passes
(the HLO passes, fusion and the operations' order are the same), so the suite compiles faster and its numbers
differ from level 3's by rounding at most (contracted multiply-adds), within every tolerance here; a program
whose level is its point (the stability warning's, against level 3) names it in ``compiler_options``, which
override this, and the rows' bit-identity at XLA's own level runs in a fresh interpreter without the flag
(``tests/test_shards.py``). Set through ``XLA_FLAGS`` before JAX starts, so the CLI, notebook and benchmark subprocesses
inherit it (docs/testing.md)."""
_level = os.environ.get(LEVEL_ENV, "0")
if _level not in ("0", "1", "2", "3", "default"):
    raise ValueError(f"{LEVEL_ENV} must be one of 0, 1, 2, 3 or default; got {_level!r}")
if _level != "default" and "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level={_level}".strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
# The backend exists before any test: an in-process CLI run of sweep or tune (tests.test_cli_io.cli_in_process)
# sets its default --host-devices (every usable core) before JAX starts, which would otherwise split this
# worker's CPU into several devices for every test after it.
jax.devices()

import quadswitch_jax as qs  # noqa: E402


def tree_allclose(a, b, rtol=0.0, atol=0.0):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(la, lb):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=atol)


@pytest.fixture(scope="session")
def paper():
    return qs.paper_scenario()


@pytest.fixture(scope="session")
def paper_run(paper):
    """The full 60 s paper scenario in float64 at the default step (shared by several tests)."""
    config = qs.paper_config(save_every=100)
    return qs.simulate(paper, config), config


# Long standalone tests (subprocesses and notebook kernels: no in-process programs to share) move to the front
# of the two halves of the collection, the longest first, alternately. With `-n 2 --dist worksteal` each worker
# takes one half from its front and steals from the back of the other's, so the long tests start early and the
# run ends on short ones, not on a notebook that one worker starts when the other is nearly done. Seconds:
# their cold cost on a 2-core AMD EPYC (docs/testing.md, "Where the time goes"); a name that no longer matches
# moves nothing.
SLOW_FIRST = (
    ("test_notebooks.py::test_notebook_runs_and_is_committed_without_outputs[03_gain_tuning.ipynb]", 86),
    ("test_notebooks.py::test_notebook_runs_and_is_committed_without_outputs[02_monte_carlo.ipynb]", 80),
    ("test_notebooks.py::test_notebook_runs_and_is_committed_without_outputs[04_baselines.ipynb]", 74),
    ("test_benchmarks.py::test_benchmark_measuring_functions_run_in_float32", 40),
    ("test_extension.py::test_every_command_accepts_the_toy_controller_and_plant", 36),
    ("test_outputs.py::test_cli_one_writer_and_kill_9_then_resume_on_two_host_devices", 36),
    ("test_cli_options.py::test_simulate_with_every_model_option", 30),
    ("test_benchmarks.py::test_device_check_runs_in_smoke_mode_on_cpu", 22),
)


def pytest_collection_modifyitems(session, config, items):
    """Order the collection for two workers (:data:`SLOW_FIRST`); every other test keeps its place."""
    cost = dict(SLOW_FIRST)
    seconds = {i: cost.get(i.nodeid.split("/")[-1]) for i in items}
    slow = sorted((i for i in items if seconds[i] is not None), key=lambda i: -seconds[i])
    if not slow:
        return
    rest = [i for i in items if seconds[i] is None]
    halves, load = ([], []), [0.0, 0.0]
    for item in slow:  # longest first, each to the lighter half
        k = int(load[1] < load[0])
        halves[k].append(item)
        load[k] += seconds[item]
    first = len(items) // 2 - len(halves[0])  # xdist gives the first worker len // 2 tests
    items[:] = halves[0] + rest[:first] + halves[1] + rest[first:]
