"""``quadswitch tune``: gradient-based gain tuning over payload variants (thin argparse over ``tune``).

Writes into ``--out``: ``tuned_gains.json`` (``{"gains": {...}, "tune": summary, ...}``, loadable by
``quadswitch simulate --gains FILE``), ``history.json`` (train/test cost per step, gradient norm,
ADT threshold), ``checkpoint.npz``/``checkpoint.json`` (resume with ``--resume``) and the figures
``cost_curves.png``, ``tracking_before_after.png``, ``test_cost_distribution.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import json
import platform
import sys
import time
import warnings
from pathlib import Path


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``tune`` sub-command to an ``argparse`` sub-parsers object and return its parser."""
    ap = subparsers.add_parser("tune", help="tune gains by gradient descent through the simulator over payload variants",
                               description=__doc__.splitlines()[0])
    _arguments(ap)
    return ap


def _arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--n-train", type=int, default=64, help="training pool of payload variants (default 64)")
    ap.add_argument("--n-test", type=int, default=32, help="held-out test variants, never trained on (default 32)")
    ap.add_argument("--steps", type=int, default=100, help="optimiser steps (default 100)")
    ap.add_argument("--out", type=Path, default=None, help="output directory (default runs/tune-<timestamp>/)")
    ap.add_argument("--t-final", type=float, default=5.0, help="horizon of the training cost in s (default 5)")
    ap.add_argument("--dt", type=float, default=1e-3, help="step of the training rollouts in s (default 1e-3)")
    ap.add_argument("--seed", type=int, default=0, help="PRNG seed of variants and mini-batches (default 0)")
    ap.add_argument("--resume", action="store_true", help="continue from --out's checkpoint (same settings)")
    ap.add_argument("--batch-size", type=int, default=16, help="variants per step, re-drawn each step (default 16)")
    ap.add_argument("--lr", type=float, default=0.05, help="peak Adam learning rate in the free parameters (default 0.05)")
    ap.add_argument("--clip", type=float, default=1.0, help="global-norm gradient clip (default 1)")
    ap.add_argument("--spread", type=float, default=0.2, help="payload variants: masses/inertias within +-spread (default 0.2)")
    ap.add_argument("--leaves", nargs="+", default=None, help="gain leaves to tune (default k1 k2 d alpha; also q, boundary_layer)")
    ap.add_argument("--risk", choices=("mean", "cvar"), default="mean", help="batch aggregate of the cost (default mean)")
    ap.add_argument("--cvar-fraction", type=float, default=0.2, help="worst fraction averaged by --risk cvar (default 0.2)")
    ap.add_argument("--eval-every", type=int, default=5, help="test-set evaluation period in steps (default 5)")
    ap.add_argument("--patience", type=int, default=4, help="early stop after this many evaluations without improvement (0: off)")
    ap.add_argument("--boundary-layer", type=float, default=None, help="varpi of the base scenario (default the paper scenario's)")
    ap.add_argument("--schedule-scale", type=float, default=None,
                    help="training schedule = paper switch times x this (default t_final/60: all phases inside the horizon); "
                         "the ADT constraint always uses the unscaled paper schedule")
    ap.add_argument("--check-t-final", type=float, default=60.0,
                    help="horizon of the before/after run of the paper scenario in s (default 60)")
    ap.add_argument("--x64", action="store_true", help="run in float64 (default float32)")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    ap.add_argument("--no-step-check", action="store_true", help="skip the dt vs dt/2 re-check of the tuned gains")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    from quadswitch_jax.cli.options import add_model_arguments

    add_model_arguments(ap)


def tune_main(args, argv) -> dict:
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import numpy as np

    import quadswitch_jax as qs
    from quadswitch_jax import io, tune
    from quadswitch_jax.cli.options import apply_model_arguments

    warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
    paper = qs.paper_scenario() if args.boundary_layer is None else qs.paper_scenario(args.boundary_layer)
    scale = args.t_final / 60.0 if args.schedule_scale is None else args.schedule_scale
    if not scale > 0:
        raise ValueError(f"--schedule-scale must be > 0; got {scale}")
    sched = qs.make_schedule(np.asarray(qs.scenarios.PAPER_SWITCH_TIMES) * scale, qs.scenarios.PAPER_SUBSYSTEMS)
    train_base = dataclasses.replace(paper, plant_schedule=sched, controller_schedule=sched)
    config = tune.tune_config(t_final=args.t_final, dt=args.dt)
    train_base, config = apply_model_arguments(args, train_base, config)
    qs.validate_config(config)
    qs.validate_scenario(train_base)
    qs.validate_options(train_base, config)
    settings = tune.TuneSettings(
        leaves=tuple(args.leaves) if args.leaves else tune.DEFAULT_LEAVES, n_train=args.n_train, n_test=args.n_test,
        batch_size=min(args.batch_size, args.n_train), steps=args.steps, learning_rate=args.lr, clip_norm=args.clip,
        spread=args.spread, eval_every=args.eval_every, patience=args.patience, risk=args.risk,
        cvar_fraction=args.cvar_fraction, seed=args.seed)

    out = args.out or Path("runs") / _dt.datetime.now().strftime("tune-%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    if not args.quiet:
        print(f"quadswitch tune: {config.n_steps} steps of {config.dt:g} s per rollout, batch {settings.batch_size} of "
              f"{settings.n_train} training variants, {settings.n_test} test variants, {settings.steps} optimiser steps, "
              f"leaves {list(settings.leaves)}, {'float64' if args.x64 else 'float32'}; output in {out}", file=sys.stderr)
    t0 = time.perf_counter()
    result = tune.tune(train_base, config, settings, out_dir=out, resume=args.resume, progress=not args.quiet,
                       step_check=not args.no_step_check, adt_schedule=paper.plant_schedule)
    wall = time.perf_counter() - t0
    summary = result.summary()
    summary["wall_time_s"] = wall

    # The paper scenario (its own 60 s schedule) before and after, at the training step.
    check_cfg = qs.paper_config(t_final=args.check_t_final, dt=args.dt,
                                save_every=max(1, int(round(args.check_t_final / args.dt / 600))))
    paper, check_cfg = apply_model_arguments(args, paper, check_cfg)
    before = qs.simulate(paper, check_cfg)
    after = qs.simulate(dataclasses.replace(paper, gains=result.gains), check_cfg)
    summary["paper_scenario"] = {
        "t_final_s": args.check_t_final,
        "rms_error_before": np.asarray(qs.rms_error(before.metrics)).tolist(),
        "rms_error_after": np.asarray(qs.rms_error(after.metrics)).tolist(),
        "diverged_before": bool(before.metrics.diverged), "diverged_after": bool(after.metrics.diverged),
    }
    provenance = {"command": ["quadswitch", "tune"] + list(argv), "package_version": qs.__version__,
                  "jax_version": jax.__version__, "python": platform.python_version(),
                  "dtype": "float64" if args.x64 else "float32", "config": dataclasses.asdict(config),
                  "settings": tune.settings_to_dict(settings)}
    io.save_gains(out / "tuned_gains.json", result.gains, tune=summary, provenance=provenance)
    (out / "history.json").write_text(json.dumps({"history": result.history, "summary": summary}, indent=1))
    if not args.no_plots:
        _plots(result, before, after, out)
    step = summary["step_check"]
    print(f"test cost {summary['test_cost_before']:.5g} -> {summary['test_cost_after']:.5g} "
          f"({100 * summary['relative_improvement']:.1f} % lower) after {summary['steps_done']} steps"
          f"{' (early stop)' if summary['stopped_early'] else ''}, {wall:.1f} s")
    print(f"ADT threshold (10): {summary['adt_threshold_before_s']:.4g} -> {summary['adt_threshold_after_s']:.4g} s; "
          f"paper schedule ADT {summary['schedule_adt_s']} s: "
          + ("feasible" if summary["adt_satisfied"] else f"VIOLATED, needs {summary['slower_schedule_needed']}"))
    if step is not None:
        print(f"step re-check dt={args.dt:g} vs dt/2: stable {step['stable']}, accurate {step['accurate']} "
              f"(max |e(dt) - e(dt/2)| = {step['max_error_difference']:.3g})")
    print(f"wrote {out}/tuned_gains.json, history.json, checkpoint.npz" + ("" if args.no_plots else ", figures"))
    return summary


def _plots(result, before, after, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    h = result.history
    fig, ax = plt.subplots(figsize=(6, 3.5))
    tr = [(r["step"], r["train_cost"]) for r in h if "train_cost" in r]
    te = [(r["step"], r["test_cost"]) for r in h if "test_cost" in r]
    if tr:
        ax.plot(*zip(*tr), lw=1, label="train (mini-batch)")
    ax.plot(*zip(*te), "o-", label="test (held out)")
    ax.set(xlabel="optimiser step", ylabel="cost", yscale="log", title="Tuning cost")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "cost_curves.png", dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(4, 1, figsize=(7, 7), sharex=True)
    labels = ("$e_z$ (m)", r"$e_\phi$ (deg)", r"$e_\theta$ (deg)", r"$e_\psi$ (deg)")
    for run, name in ((before, "paper gains"), (after, "tuned gains")):
        t, e = np.asarray(run.trajectory.t), np.asarray(run.trajectory.error).copy()
        e[:, 1:] = np.degrees(e[:, 1:])
        for i, a in enumerate(axes):
            a.plot(t, e[:, i], lw=1, label=name)
    for i, a in enumerate(axes):
        a.set_ylabel(labels[i])
        a.grid(alpha=0.3)
    axes[0].legend()
    axes[0].set_title("Paper scenario: tracking before / after tuning")
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out / "tracking_before_after.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    lo = min(result.test_costs_before.min(), result.test_costs_after.min())
    hi = max(result.test_costs_before.max(), result.test_costs_after.max())
    bins = np.geomspace(max(lo, 1e-12), max(hi, lo * 1.01, 1e-12), 25)
    ax.hist(result.test_costs_before, bins=bins, alpha=0.6, label="paper gains")
    ax.hist(result.test_costs_after, bins=bins, alpha=0.6, label="tuned gains")
    ax.set(xscale="log", xlabel="per-variant cost", ylabel="test variants", title="Test-set cost distribution")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "test_cost_distribution.png", dpi=120)
    plt.close(fig)
