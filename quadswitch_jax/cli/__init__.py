"""Console script ``quadswitch``: thin argparse over library calls, one module per sub-command.

Each sub-command module has ``HELP`` (its line in ``quadswitch --help``), ``add_parser(subparsers)`` and
``<name>_main(args, argv) -> dict``; :data:`COMMANDS` lists them, :func:`main` parses and runs one through
:func:`~quadswitch_jax.cli.common.run_command` (a ``ValueError`` becomes exit status 2 and one line); :func:`entry`
is the process's entry point (the console script, ``python -m quadswitch_jax``).

Only the named sub-command's options are built (the others are listed by their ``HELP``), and the modules
import JAX only when a command runs: ``quadswitch --help`` and the ``simulate``, ``sweep`` and ``merge``
options, their help and their argument errors cost no JAX start-up (``tune`` and ``analyze`` read their
defaults from modules that import it).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from quadswitch_jax.cli.common import add_cache_argument, configure_compile_cache, run_command

COMMANDS = {"simulate": "quadswitch_jax.cli.simulate", "sweep": "quadswitch_jax.cli.sweep",
            "tune": "quadswitch_jax.cli.tune", "analyze": "quadswitch_jax.cli.analyze", "merge": "quadswitch_jax.cli.merge"}
"""Sub-command name -> its module (imported when the parser is built; JAX itself only when a command runs)."""


def _parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``quadswitch`` parser with every sub-command listed and ``command``'s options (None: none)."""
    ap = argparse.ArgumentParser(prog="quadswitch", description="Switched adaptive control of a payload-switching quadrotor.")
    sub = ap.add_subparsers(dest="command", required=True)
    for name, module in COMMANDS.items():
        m = importlib.import_module(module)
        if name == command:
            add_cache_argument(m.add_parser(sub))
        else:
            sub.add_parser(name, help=m.HELP)
    return ap


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser(argv[0] if argv and argv[0] in COMMANDS else None)
    for token in argv:  # argparse drops a value of "--" given as --opt=-- and passes the option on unconverted
        if token.startswith("--") and token.endswith("=--"):
            parser.error(f"{token}: an option's value cannot be '--'")
    args = parser.parse_args(argv)
    module = importlib.import_module(COMMANDS[args.command])
    configure_compile_cache(args.compile_cache)
    return run_command(getattr(module, f"{args.command}_main"), args, argv, f"quadswitch {args.command}")


def entry() -> None:
    """The process's entry (the ``quadswitch`` console script, ``python -m quadswitch_jax``): :func:`main`, then exit
    with its status. After Ctrl-C (status 130: its message printed, what was kept already on disk) the process ends at
    once (``os._exit``) rather than waiting at interpreter exit for a helper thread's compile (the tuner compiles its
    gradient in one during its set-up: 19 s measured between Ctrl-C and exit). Library and test callers use :func:`main`,
    which returns."""
    status = main()
    if status == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)
