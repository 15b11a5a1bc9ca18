"""``quadswitch analyze``: the design report of a scenario's sampled closed loop (docs/analysis.md):
per payload phase the one-step Jacobian's eigenvalues, spectral radius, slowest and fastest modes,
the largest stable control period, the steady errors and the ADT threshold."""

from __future__ import annotations

import argparse


HELP = "sampled-data stability, modes and the largest stable dt per phase"
"""The one-line help ``quadswitch --help`` lists."""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``analyze`` on the ``quadswitch`` sub-parsers."""
    from quadswitch_jax.analysis import command

    ap = subparsers.add_parser("analyze", help=HELP,
                               description=__doc__.splitlines()[0])
    return command.add_arguments(ap)


def analyze_main(args, argv) -> dict:
    from quadswitch_jax.analysis import command

    return command.analyze_main(args, argv)
