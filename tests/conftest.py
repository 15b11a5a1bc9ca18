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
