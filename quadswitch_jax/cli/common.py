"""What the sub-commands share: exit status 2 and a one-line message for bad input, per-coordinate
summaries, the paper's printed ADT threshold."""

from __future__ import annotations

import sys

PAPER_ADT_S = 6.57  # vartheta* as printed in Sec. 5 (the formula (10) gives 6.7597 s: docs/model.md)


def run_command(command, args, argv, prog: str) -> int:
    """Run one sub-command; a ``ValueError`` (bad input, raised before anything runs) becomes exit
    status 2 with a one-line message instead of a traceback."""
    try:
        command(args, argv)
    except ValueError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return 2
    return 0



def per_coordinate(values, valid: bool = True) -> dict:
    import numpy as np

    v = np.asarray(values, dtype=float)
    out = {"z_m": v[0], "phi_deg": np.degrees(v[1]), "theta_deg": np.degrees(v[2]), "psi_deg": np.degrees(v[3])}
    return {k: (float(x) if valid and np.isfinite(x) else None) for k, x in out.items()}


def warn_if_near_stability_edge(scenario, config) -> str | None:
    """Print a one-line warning when ``config.dt`` is beyond, or within 20 % of, the largest stable
    control period the linearised sampled loop predicts for a payload phase the schedule visits
    (:func:`quadswitch_jax.analysis.stability_warning`); returns the message (None when clear)."""
    from quadswitch_jax.analysis import stability_warning

    message = stability_warning(scenario, config)
    if message:
        print(f"warning: {message}", file=sys.stderr)
    return message
