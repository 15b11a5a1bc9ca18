"""``quadswitch analyze``: the design report of a scenario's sampled closed loop (docs/analysis.md):
per payload phase the one-step Jacobian's eigenvalues, spectral radius, slowest and fastest modes,
the largest stable control period, the steady errors and the ADT threshold.

Writes ``report.json``, ``report.md`` and ``eigenvalues_phase<k>.png`` into ``--out`` and prints the
markdown report to stdout. Bad input raises ``ValueError`` naming the option (the CLI's
``run_command`` turns it into exit status 2).
"""

from __future__ import annotations

import argparse
import sys

from quadswitch_jax import outdir
from quadswitch_jax.cli.common import positive_float
from quadswitch_jax.cli.inputs import add_input_arguments, load_model, start_jax, vacant_out
from quadswitch_jax.cli.options import add_model_arguments

ANALYZE_OUTPUTS = ("report.json", "report.md", "eigenvalues_phase*.png", ".*.tmp*")
"""What ``analyze`` writes into ``--out`` (what ``--overwrite`` removes first)."""

HELP = "sampled-data stability, modes and the largest stable dt per phase"
"""The one-line help ``quadswitch --help`` lists."""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``analyze`` on the ``quadswitch`` sub-parsers."""
    ap = subparsers.add_parser("analyze", help=HELP, description=__doc__.splitlines()[0])
    return add_arguments(ap)


def add_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The options of ``quadswitch analyze`` (and the shared model options)."""
    from quadswitch_jax.analysis.trim import (
        ADAPTIVE_OPTIONS,
        DEFAULT_SETTLE_TIME,
        DISTURBANCE_OPTIONS,
    )

    add_input_arguments(ap, "the scenario", "runs/analysis-<timestamp>/")
    ap.add_argument("--adaptive", default="initial", choices=ADAPTIVE_OPTIONS,
                    help="adaptive states at the trim: initial (9f), settled (end of a constant-phase run from the "
                         "trim) or run_end (end of the scenario's own run)")
    ap.add_argument("--include-adaptive", action="store_true",
                    help="make the moving adaptive gains states of the map (default: frozen)")
    ap.add_argument("--phase", type=int, default=None, help="analyse only this payload phase (1-based)")
    ap.add_argument("--dt", type=positive_float, default=None, help="control period in s (default: the scenario's, 1e-3)")
    ap.add_argument("--t-trim", type=float, default=0.0, help="time at which the reference is frozen (s, default 0)")
    ap.add_argument("--disturbance", default="off", choices=DISTURBANCE_OPTIONS,
                    help="disturbance at the trim: off, or held at its value at --t-trim")
    ap.add_argument("--settle-time", type=float, default=DEFAULT_SETTLE_TIME,
                    help=f"length of the settling run in s (default {DEFAULT_SETTLE_TIME:g})")
    ap.add_argument("--simulate-edges", action="store_true",
                    help="also find each phase's stability edge by simulation from a settled hover")
    ap.add_argument("--x64", action="store_true", help="run in float64 (default float32; float64 recommended)")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    add_model_arguments(ap)
    return ap


def analyze_main(args, argv) -> dict:
    """Run the analysis for parsed ``args``; print the markdown report, write the files; return the JSON dict."""
    out = vacant_out(args.out, "analysis-%Y%m%d-%H%M%S", overwrite=args.overwrite, resumable=False)
    start_jax(args.x64)

    from quadswitch_jax.analysis.report import design_report, save_figures
    from quadswitch_jax.sim import scenario_files
    from quadswitch_jax.sim.provenance import provenance

    scenario, config = load_model(args, {"dt": args.dt}, round_horizon=True)
    n = scenario.n_subsystems
    sigmas = None
    if args.phase is not None:
        if not 1 <= args.phase <= n:
            raise ValueError(f"--phase must be a payload phase id in 1..{n} (1-based); got {args.phase}")
        sigmas = [args.phase - 1]
    report = design_report(scenario, config, sigmas=sigmas, adaptive=args.adaptive,
                           include_adaptive=args.include_adaptive, t_trim=args.t_trim, disturbance=args.disturbance,
                           settle_time=args.settle_time, simulate_edges=args.simulate_edges)
    data = report.to_dict()
    data["provenance"] = provenance(argv, scenario=scenario_files.scenario_to_dict(scenario, config))
    markdown = report.to_markdown()
    with outdir.claim(out, ANALYZE_OUTPUTS, overwrite=args.overwrite, resumable=False):  # refused inputs write nothing
        outdir.write_json(out / "report.json", data, infinity_as_null=True)
        outdir.write_text(out / "report.md", markdown)
        figures = [] if args.no_plots else save_figures(report, out)
    print(markdown)
    print(f"wrote {out}/report.json, report.md" + (f", {len(figures)} figure(s)" if figures else ""), file=sys.stderr)
    return data
