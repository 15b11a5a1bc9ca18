"""What the CLI does before JAX starts: the registries (quadswitch_jax/registry.py) give every option's choices,
so parsing, --help and argument errors import no JAX, nor does a refused output directory; and the persistent
compilation cache, whose warm runs equal fresh compiles bit for bit."""

import inspect
import subprocess
import sys

import pytest

import quadswitch_jax as qs
from quadswitch_jax import registry
from quadswitch_jax.controllers import baselines, switched
from quadswitch_jax.core import integrators
from quadswitch_jax.plants import paper, rigid_body


def test_registries_resolve_to_the_objects_the_code_defines():
    assert dict(registry.CONTROLLERS) == {"switched_adaptive": switched.SWITCHED_ADAPTIVE,
                                          "single_mode_adaptive": switched.SINGLE_MODE_ADAPTIVE,
                                          "pd": baselines.PD, "pid": baselines.PID}
    assert all(c.name == name for name, c in registry.CONTROLLERS.items())
    assert dict(registry.PLANTS) == {"paper": (paper.plant_rhs, paper.actuated_acceleration),
                                     "rigid_body": (rigid_body.rigid_body_rhs, rigid_body.rigid_body_acceleration)}
    assert dict(registry.INTEGRATORS) == {"rk2": integrators.rk2, "rk4": integrators.rk4, "euler": integrators.euler}
    assert qs.CONTROLLERS is registry.CONTROLLERS and qs.PRESETS is registry.PRESETS
    for name in registry.PRESETS:  # the CLI's help line is the preset's own docstring (written twice: must agree)
        first = inspect.getdoc(registry.PRESETS[name]).splitlines()[0]
        assert registry.PRESETS.describe(name) == first, name


def test_register_refuses_a_taken_or_malformed_name():
    r = registry.Registry("thing", {"a": "quadswitch_jax.core.integrators:rk2"})
    with pytest.raises(ValueError, match="thing 'a' is already registered"):
        r.register("a", object())
    with pytest.raises(ValueError, match="thing name must be an identifier"):
        r.register("b c", object())
    r.register("b", integrators.euler, "explicit")
    assert list(r) == ["a", "b"] and r["a"] is integrators.rk2 and r.describe("b") == "explicit"


def _main_in_a_fresh_process(argv):
    """(exit status, whether JAX was imported, programs compiled, stdout + stderr) of ``quadswitch <argv>`` run
    in a fresh process."""
    probe = ("import sys\nfrom quadswitch_jax.cli import main\ncompiled = []\n"
             "def listen(event, duration, **kw):\n"
             "    compiled.append(event) if event == '/jax/core/compile/backend_compile_duration' else None\n"
             "if 'jax' in sys.modules:\n    import jax; jax.monitoring.register_event_duration_secs_listener(listen)\n"
             f"try:\n    code = main({argv!r})\nexcept SystemExit as e:\n    code = e.code\n"
             "print('JAX', 'jax' in sys.modules, 'COMPILED', len(compiled), 'CODE', code or 0)")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    *_, jax_word, _, n_compiled, _, code = proc.stdout.split()
    return int(code), jax_word == "True", int(n_compiled), proc.stdout + proc.stderr


@pytest.mark.parametrize("argv, code, says", [
    (["--help"], 0, "simulate"),
    (["simulate", "--help"], 0, "--scenario-preset"),
    (["sweep", "--plant", "nope"], 2, "invalid choice: 'nope'"),
    (["simulate", "--dt", "abc"], 2, "--dt"),
    (["merge"], 2, "required"),
    (["bogus"], 2, "invalid choice"),
])
def test_parsing_and_argument_errors_import_no_jax(argv, code, says):
    status, jax_imported, _, text = _main_in_a_fresh_process(argv)
    assert status == code and not jax_imported, text
    assert says in text


@pytest.mark.parametrize("command", [("simulate",), ("sweep", "--n", "4"), ("sweep", "--n", "4", "--controller", "pd,pid"),
                                     ("tune",), ("tune", "--resume")])
def test_a_taken_output_directory_is_refused_before_anything_compiles(command, tmp_path):
    """Refused first: no JAX at all for simulate and sweep; tune's options read defaults from modules that import
    JAX (jax is imported when its parser is built), but nothing is compiled."""
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("x")
    code, jax_imported, n_compiled, text = _main_in_a_fresh_process([*command, "--out", str(taken)])
    assert code == 2 and n_compiled == 0 and jax_imported == (command[0] == "tune"), text
    assert ("holds no checkpoint.npz" if "--resume" in command else "output directory") in text and str(taken) in text


def test_compile_cache_location_follows_option_then_environment():
    from pathlib import Path

    from quadswitch_jax.cli.common import compile_cache_dir

    home = {"XDG_CACHE_HOME": "/x"}
    assert compile_cache_dir(None, home) == Path("/x/quadswitch_jax")
    assert compile_cache_dir(None, {**home, "JAX_COMPILATION_CACHE_DIR": "/j"}) is None  # JAX's own setting stays
    assert compile_cache_dir(None, {**home, "QUADSWITCH_COMPILE_CACHE": "/q"}) == Path("/q")
    assert compile_cache_dir(None, {**home, "QUADSWITCH_COMPILE_CACHE": "off"}) is False
    assert compile_cache_dir("/o", {**home, "QUADSWITCH_COMPILE_CACHE": "off", "JAX_COMPILATION_CACHE_DIR": "/j"}) == Path("/o")
    assert compile_cache_dir("off", {"JAX_COMPILATION_CACHE_DIR": "/j"}) is False


def test_a_warm_compile_cache_gives_the_fresh_compiles_run_bit_for_bit(tmp_path):
    """Two simulate runs with the CLI's default cache (in $XDG_CACHE_HOME, as a user gets it): the first fills
    it, the second reads every program from it and writes the same trajectory, bit for bit."""
    import os

    import numpy as np

    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "QUADSWITCH_COMPILE_CACHE",
                                                           "JAX_ENABLE_X64")}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    runs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        proc = subprocess.run([sys.executable, "-m", "quadswitch_jax", "simulate", "--t-final", "0.3", "--no-plots",
                               "--out", str(out)], capture_output=True, text=True, env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        entries = list((tmp_path / "cache" / "quadswitch_jax").iterdir())
        assert entries, "the first run wrote no cache entries"
        runs.append((len(entries), dict(np.load(out / "trajectory.npz"))))
    (n0, first), (n1, second) = runs
    assert n1 == n0  # the second run compiled nothing new
    assert first.keys() == second.keys()
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key)


def test_an_interrupted_command_ends_its_process_without_waiting_for_helper_threads():
    """``cli.entry`` (the console script and ``python -m quadswitch_jax``): after Ctrl-C (status 130) the process
    ends at once, although a non-daemon helper thread is still busy (the tuner's gradient compiling in one: 19 s
    from Ctrl-C to exit before); other statuses leave as ``sys.exit`` does, after the threads. The thread here
    sleeps 600 s, so a process that waited for it would meet the 60 s timeout (a hang detector, not a timing)."""
    probe = ("import threading, time, sys\nfrom quadswitch_jax import cli\n"
             "threading.Thread(target=time.sleep, args=(600,)).start()\n"
             "def main():\n    print('interrupted', file=sys.stderr)\n    return 130\n"
             "cli.main = main\ncli.entry()\n")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 130 and proc.stderr.strip() == "interrupted"  # the message flushed before the exit
    waits = ("import threading, time, sys\nfrom quadswitch_jax import cli\n"
             "threading.Thread(target=lambda: (time.sleep(0.5), print('thread done'))).start()\n"
             "cli.main = lambda: 2\ncli.entry()\n")
    proc = subprocess.run([sys.executable, "-c", waits], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stdout.strip() == "thread done"
