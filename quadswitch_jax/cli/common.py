"""What the sub-commands share: exit status 2 and a one-line message for bad input, per-coordinate
summaries, the paper's printed ADT threshold."""

from __future__ import annotations

import sys

PAPER_ADT_S = 6.57  # vartheta* as printed in Sec. 5 (the formula (10) gives 6.7597 s: docs/model.md)


def run_command(command, args, argv, prog: str) -> int:
    """Run one sub-command; a ``ValueError`` (bad input, raised before anything runs) becomes exit
    status 2 with a one-line message instead of a traceback; Ctrl-C becomes exit status 130 and one
    line saying what was kept (finished sweep chunks, the tuner's checkpoint) and how to resume."""
    try:
        command(args, argv)
    except ValueError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        print(f"{prog}: {getattr(err, 'message', None) or 'interrupted'}", file=sys.stderr)
        return 130
    return 0



# ---------------------------------------------------------------- the persistent compilation cache

CACHE_ENV = "QUADSWITCH_COMPILE_CACHE"
"""Environment variable: a directory for the CLI's compiled programs, or ``off``."""


def compile_cache_dir(option: str | None, environ=None):
    """Where the CLI keeps compiled XLA programs between runs, or None for no persistent cache.

    ``--compile-cache`` (a directory or ``off``), else ``$QUADSWITCH_COMPILE_CACHE``, else JAX's own
    ``$JAX_COMPILATION_CACHE_DIR`` when set (returned as None: JAX already reads it), else
    ``$XDG_CACHE_HOME/quadswitch_jax`` (``~/.cache/quadswitch_jax``). A program is keyed by its HLO, the
    JAX/XLA versions, the backend and the compile options, so a stale entry is never used: the results are
    those of a fresh compile, bit for bit (``tests/test_registry.py``). JAX does not bound its size (a
    limit needs the ``filelock`` package): delete the directory to empty it."""
    import os
    from pathlib import Path

    env = os.environ if environ is None else environ
    choice = option if option is not None else env.get(CACHE_ENV)
    if choice is None:
        if env.get("JAX_COMPILATION_CACHE_DIR"):
            return None
        root = env.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        return Path(root) / "quadswitch_jax"
    if choice.strip().lower() in ("off", "0", "none", "no", "false", ""):
        return False
    return Path(choice).expanduser()


def configure_compile_cache(option: str | None) -> None:
    """Point JAX's persistent compilation cache at :func:`compile_cache_dir`, caching every program (also
    the sub-second ones: a command compiles dozens, the stability warning's included). Before JAX is
    imported (the CLI) this sets JAX's environment variables, so the command's own checks still run
    without JAX; in a process that already imported JAX it updates ``jax.config``."""
    import os
    import sys

    where = compile_cache_dir(option)
    if where is None:
        return
    settings = ({"jax_enable_compilation_cache": False} if where is False else
                {"jax_compilation_cache_dir": str(where), "jax_persistent_cache_min_compile_time_secs": 0.0,
                 "jax_persistent_cache_min_entry_size_bytes": 0})
    if "jax" in sys.modules:
        import jax

        for name, value in settings.items():
            jax.config.update(name, value)
    else:
        os.environ.update({name.upper(): str(value) for name, value in settings.items()})


def add_cache_argument(ap) -> None:
    ap.add_argument("--compile-cache", default=None, metavar="DIR|off",
                    help=f"keep compiled programs here between runs, or off (default ${CACHE_ENV}, else "
                         "$JAX_COMPILATION_CACHE_DIR if set, else ~/.cache/quadswitch_jax)")


def per_coordinate(values, valid: bool = True) -> dict:
    import numpy as np

    v = np.asarray(values, dtype=float)
    out = {"z_m": v[0], "phi_deg": np.degrees(v[1]), "theta_deg": np.degrees(v[2]), "psi_deg": np.degrees(v[3])}
    return {k: (float(x) if valid and np.isfinite(x) else None) for k, x in out.items()}


# ---------------------------------------------------------------- argparse types: checked while parsing (exit 2)


def _number(text: str) -> float:
    import argparse
    import math

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number; got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number; got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    import argparse

    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0; got {text!r}")
    return value


def _integer_at_least(text: str, low: int) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer; got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be an integer >= {low}; got {text}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _integer_at_least(text, 1)


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _integer_at_least(text, 0)


def seed_int(text: str) -> int:
    """argparse type: a seed, an integer in [0, 2**32) (:data:`quadswitch_jax.core.checks.SEED_LIMIT`)."""
    import argparse

    from quadswitch_jax.core.checks import SEED_LIMIT

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer; got {text!r}") from None
    if not 0 <= value < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2**32) (jax.random.key keeps 32 bits of a seed in "
                                         f"float32 mode); got {text}")
    return value


def output_dir(text: str):
    """argparse type: an output directory that can exist or be created: not a file, not under a file, and
    under a directory this process may write (checked by creating and removing an empty probe directory
    there, so a read-only file system is caught too); nothing is left behind."""
    import argparse
    import os
    import tempfile
    from pathlib import Path

    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, not a directory")
    parent = path
    while not parent.exists():
        if parent.parent == parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"cannot create {text}: {parent} is a file, not a directory")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".quadswitch-probe-", dir=parent))
    except OSError as err:
        raise argparse.ArgumentTypeError(f"cannot write in {parent} ({err.strerror or err}); choose another --out") from None
    return path


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask; ``os.cpu_count()`` where there is none)."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def configure_host_devices(requested: int | None) -> int | None:
    """Split the CPU into ``requested`` XLA host devices (default: the usable cores), before JAX creates
    its backend. Sweep rows do not depend on the device count (docs/sweeps.md), so using every core changes
    speed, not results. Returns the count set, or None when the backend already exists (the CLI called
    in-process after other JAX work: the devices stay as they are, unless a count was asked for)."""
    import jax

    if requested is not None and not (isinstance(requested, int) and requested >= 1):
        raise ValueError(f"--host-devices must be an integer >= 1; got {requested!r}")
    count = usable_cores() if requested is None else requested
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:
        if requested is not None and len(jax.devices("cpu")) != requested:
            raise ValueError(f"--host-devices {requested}: JAX's backend already exists in this process with "
                             f"{len(jax.devices('cpu'))} CPU device(s); pass it in a fresh process") from None
        return None
    return count

