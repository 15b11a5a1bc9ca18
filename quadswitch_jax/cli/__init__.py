"""Console script ``quadswitch``: thin argparse over library calls, one module per sub-command.

Each sub-command module has ``add_parser(subparsers)`` and ``<name>_main(args, argv) -> dict``;
:data:`COMMANDS` lists them, :func:`main` parses and runs one through
:func:`~quadswitch_jax.cli.common.run_command` (a ``ValueError`` becomes exit status 2 and one line).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from quadswitch_jax.cli.common import run_command

COMMANDS = {"simulate": "quadswitch_jax.cli.simulate", "sweep": "quadswitch_jax.cli.sweep",
            "tune": "quadswitch_jax.cli.tune", "analyze": "quadswitch_jax.cli.analyze", "merge": "quadswitch_jax.cli.merge"}
"""Sub-command name -> its module (imported when the parser is built; JAX itself only when a command runs)."""


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="quadswitch", description="Switched adaptive control of a payload-switching quadrotor.")
    sub = ap.add_subparsers(dest="command", required=True)
    for module in COMMANDS.values():
        importlib.import_module(module).add_parser(sub)
    return ap


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _parser().parse_args(argv)
    module = importlib.import_module(COMMANDS[args.command])
    return run_command(getattr(module, f"{args.command}_main"), args, argv, f"quadswitch {args.command}")
