"""``quadswitch tune``: gradient-based gain tuning on the mission, judged by a held-out sweep of it.

Writes into ``--out``: ``tuned_gains.json`` (``{"controller", "<group>": {...}, "tune": summary, ...}``,
loadable by ``quadswitch simulate --gains FILE`` and ``quadswitch sweep --gains FILE``), ``history.json``
(train and validation loss per step, gradient norm, ADT threshold, guards), ``checkpoint.npz``/``.json``
(``--resume``), the verdict ``evaluation.json``, ``evaluation.md``, ``evaluation.png``, and the figures
``loss_curves.png`` and ``tracking_before_after.png`` (the mission's base scenario, one run each).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import warnings
from pathlib import Path

from quadswitch_jax.cli.common import seed_int
from quadswitch_jax.cli.inputs import add_input_arguments, load_model, stability_note, start_jax, vacant_out

def on_off(text: str) -> bool:
    """``on`` / ``off`` as a bool (argparse type)."""
    if text not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"must be on or off; got {text!r}")
    return text == "on"


# (TuneSettings field, option, type, help); the defaults are TuneSettings' own (one place)
_SETTINGS = (
    ("n_train", "--n-train", int, "training pool of variants of the spec (seed --seed)"),
    ("n_val", "--n-val", int, "validation pool (seed --seed + 1): early stopping, guards, the choice of gains"),
    ("n_early", "--n-early", int, "variants (seed --seed + 3) on which the run before the gradient's start (the "
                                  "take-off) must not diverge more than the base gains', for each candidate chosen (0: off)"),
    ("n_test", "--n-test", int, "variants of the held-out verdict sweep (seed --seed + 2; 0: no verdict)"),
    ("steps", "--steps", int, "optimiser steps"),
    ("batch_size", "--batch-size", int, "variants per step, re-drawn from the training pool each step"),
    ("learning_rate", "--lr", float, "peak Adam learning rate in the free (log) parameters"),
    ("clip_norm", "--clip", float, "global-norm gradient clip"),
    ("eval_every", "--eval-every", int, "validation period in steps"),
    ("patience", "--patience", int, "stop after this many validations without a better passing loss (0: off)"),
    ("risk", "--risk", str, "batch aggregate: mean or cvar"),
    ("cvar_fraction", "--cvar-fraction", float, "worst fraction averaged by --risk cvar"),
    ("guard_tolerance", "--guard-tolerance", float, "relative rise allowed of each guarded metric's q50 and q99"),
    ("adt_margin", "--adt-margin", float, "the ADT penalty acts once vartheta* > this x the schedule's ADT"),
    ("margin", "--margin", float, "the chosen gains' largest stable control period must be >= this x dt in every "
                                  "payload phase (quadswitch analyze's edge; 0: not checked)"),
    ("noise_headroom", "--noise-headroom", float, "k of the noise headroom term: each phase's hover rotor commands "
                                                  "+- k x their std under sensor noise must stay in the headroom band (0: off)"),
    ("verdict_realism", "--verdict-realism", on_off, "on: the verdict also runs the held-out variants under realistic "
                                                     "sensing and rotors, with saturation limits (on|off)"),
    ("seed", "--seed", seed_int, "seed of the pools and mini-batches, in [0, 2**32)"),
)

# (MissionWeights field, option, help); the defaults are MissionWeights' own
_WEIGHTS = (
    ("headroom_weight", "--headroom-weight", "weight of both rotor headroom hinges in the objective, the rollout's and "
                                             "the noise term's (0: both off)"),
    ("headroom_fraction", "--headroom-fraction", "the headroom kept below rotor_thrust_max and above 0, as a fraction of it"),
    ("headroom_start", "--headroom-start", "the headroom hinge ignores t < this (s; the take-off step)"),
)


def _description() -> str:
    from quadswitch_jax.tune import MissionWeights, TuneSettings
    from quadswitch_jax.tune.verdict import GUARD_FLOORS

    s = TuneSettings()
    return (
        "Tune a controller's gains by gradient descent through the whole mission (the scenario's own horizon, "
        "schedule, disturbances and transient window), over variants drawn from a sweep spec. "
        f"Objective: {MissionWeights().describe()}. "
        f"Noise headroom: at each phase's hover the rotor commands +- {s.noise_headroom:g} x their std under sensor noise "
        "stay in the headroom band. "
        "Selection: the best validation loss among the evaluations whose guards hold on the validation pool and whose "
        f"largest stable control period is >= {s.margin:g} x dt in every phase. "
        f"Verdict: a held-out sweep ({s.n_test} variants by default) of the base and the tuned gains on the same "
        f"variants, again under realistic sensors and rotors; guards {', '.join(s.guards)} and the failure rate: q50 and "
        f"q99 may rise by at most {100 * s.guard_tolerance:g} % or an absolute floor ({GUARD_FLOORS['rms_e_phi_rad']:.3g} rad "
        "= 1e-3 deg on angles); limits on rotor saturation (5 % / 10 %) and on the commanded thrust (40 N); the stability "
        "margin; the improvement printed last is the sweep's median RMS e_z.")


HELP = "tune gains by gradient descent on the mission, judged by a held-out sweep"
"""The one-line help ``quadswitch --help`` lists."""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``tune`` on the ``quadswitch`` sub-parsers."""
    from quadswitch_jax.cli.options import add_model_arguments
    from quadswitch_jax.tune import TuneSettings

    ap = subparsers.add_parser("tune", help=HELP,
                               description=_description())
    defaults = TuneSettings()
    for field, flag, kind, text in _SETTINGS:
        default = getattr(defaults, field)
        shown = ("on" if default else "off") if isinstance(default, bool) else default
        ap.add_argument(flag, dest=field, type=kind, default=None, help=f"{text} (default {shown})")
    for field, flag, text in _WEIGHTS:
        ap.add_argument(flag, dest=field, type=float, default=None, help=f"{text} (default {getattr(defaults.weights, field):g})")
    ap.add_argument("--leaves", nargs="+", default=None,
                    help="gain leaves to tune (default: k1 k2 d alpha for the adaptive laws, also q, boundary_layer; "
                         "kp kd for pd, kp kd ki for pid)")
    ap.add_argument("--spec", type=Path, default=None, help="sweep spec JSON of the variants (default: masses and inertias +-20 %%)")
    add_input_arguments(ap, "the mission", "runs/tune-<timestamp>/")
    ap.add_argument("--t-final", type=float, default=None, help="mission horizon in s (default: the scenario's, 60)")
    ap.add_argument("--dt", type=float, default=None, help="control step in s (default: the scenario's, 1e-3)")
    ap.add_argument("--transient", type=float, default=None, help="metrics ignore t < this (s; default: the scenario's, 5)")
    ap.add_argument("--resume", action="store_true", help="continue from --out's checkpoint (same settings, spec, config)")
    ap.add_argument("--host-devices", type=int, default=None, help="split the CPU into this many JAX devices for the verdict's sweeps (default: the usable cores)")
    ap.add_argument("--x64", action="store_true", help="run in float64 (default float32)")
    ap.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    ap.add_argument("--no-step-check", action="store_true", help="skip the dt vs dt/2 re-check of the tuned gains")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    ap.add_argument("--pareto", type=int, default=None, metavar="K",
                    help="tune K times with an increasing weight on peak thrust (0, then 0.01 .. 1 geometric), each judged "
                         "by its own held-out sweep: --out/point_<k>/tuned_gains.json, pareto.json, pareto.png")
    return add_model_arguments(ap)


def _settings(args):
    from quadswitch_jax.tune import TuneSettings

    given = {field: getattr(args, field) for field, *_ in _SETTINGS if getattr(args, field) is not None}
    if args.leaves:
        given["leaves"] = tuple(args.leaves)
    weights = {field: getattr(args, field) for field, *_ in _WEIGHTS if getattr(args, field) is not None}
    try:
        if weights:
            given["weights"] = dataclasses.replace(TuneSettings().weights, **weights)
        settings = dataclasses.replace(TuneSettings(), **given)
        settings.validate()
    except ValueError as err:  # name the option the user typed (--lr), then the setting it fills
        message = str(err)
        for owner, table in (("TuneSettings", _SETTINGS), ("MissionWeights", _WEIGHTS)):
            for field, option, *_ in table:
                message = message.replace(f"{owner}.{field} ", f"{option} ({owner}.{field}) ")
        raise ValueError(message) from None
    return settings


def tune_main(args, argv) -> dict:
    from quadswitch_jax import outdir

    out = vacant_out(args.out, "tune-%Y%m%d-%H%M%S", overwrite=args.overwrite, resume=args.resume, marker=CHECKPOINT)
    start_jax(args.x64, args.host_devices)

    from quadswitch_jax import sweep

    settings = _settings(args)  # every input checked before any work
    if args.pareto is not None:
        from quadswitch_jax.tune.pareto import thrust_weights

        thrust_weights(args.pareto)  # K >= 2
        if settings.n_test < 1:
            raise ValueError(f"--pareto needs a held-out verdict per point: --n-test must be >= 1; got {settings.n_test}")
    base, config = load_model(args, {"t_final": args.t_final, "dt": args.dt, "metrics_start": args.transient})
    spec = sweep.load_spec(args.spec) if args.spec is not None else None
    from quadswitch_jax.tune import check_tune_inputs

    checked = check_tune_inputs(base, config, settings, spec)  # every variant of the pools, before any compile
    stability_note(checked.base, config)  # the starting gains
    with outdir.claim(out, TUNE_OUTPUTS, overwrite=args.overwrite, resume=args.resume, marker=CHECKPOINT):
        if args.resume:
            _check_checkpoint(out)
        try:
            return _tune_into(args, argv, base, config, settings, spec, out, checked)
        except KeyboardInterrupt:
            raise outdir.Interrupted(_interrupted(args, out)) from None


CHECKPOINT = "checkpoint.npz"
"""The file ``--resume`` continues from (``quadswitch_jax.tune.checkpoint.CHECKPOINT_NAME``)."""

TUNE_OUTPUTS = ("tuned_gains.json", "history.json", "checkpoint.npz", "checkpoint.json", "checkpoint.tmp.npz",
                "evaluation.json", "evaluation.md", "*.png", "pareto.json", "point_*", ".*.tmp*")
"""What ``tune`` writes into ``--out`` (what ``--overwrite`` removes first)."""


def _check_checkpoint(out: Path) -> None:
    """A resume's checkpoint must be readable: refused with the file's name, not a traceback."""
    from quadswitch_jax import outdir

    ckpt = out / "checkpoint.npz"
    if not ckpt.exists():
        return
    fix = f"; delete {ckpt} and {ckpt.with_suffix('.json')} to start afresh, or pass --overwrite instead of --resume"
    try:
        outdir.read_npz(ckpt, "tuning checkpoint")
        meta = json.loads(ckpt.with_suffix(".json").read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"cannot resume {out}: {err}{fix}") from None
    if not isinstance(meta, dict) or "step" not in meta:
        raise ValueError(f"cannot resume {out}: {ckpt.with_suffix('.json')} is not a tuning checkpoint{fix}")


def _interrupted(args, out: Path) -> str:
    if args.pareto is not None:
        return f"interrupted: the finished points in {out} are kept (a --pareto run starts afresh)"
    try:
        step = json.loads((out / "checkpoint.json").read_text())["step"]
    except (OSError, ValueError, KeyError, TypeError):
        return f"interrupted before the first checkpoint: nothing to resume in {out}"
    return f"interrupted: the checkpoint at step {step} is kept in {out}; rerun the same command with --resume to continue"


def _tune_into(args, argv, base, config, settings, spec, out: Path, checked=None) -> dict:
    import jax

    import quadswitch_jax as qs
    from quadswitch_jax import outdir, tune
    from quadswitch_jax.sim import scenario_files
    from quadswitch_jax.sim.provenance import provenance

    if not args.quiet:
        print(f"quadswitch tune: {config.controller} controller on the mission ({config.t_final:g} s, dt {config.dt:g} s, "
              f"metrics after {config.metrics_start:g} s); {settings.steps} steps of batch {settings.batch_size} from "
              f"{settings.n_train} training variants, {settings.n_val} validation, {settings.n_test} held-out; "
              f"{len(jax.devices())} device(s), {'float64' if args.x64 else 'float32'}; output in {out}", file=sys.stderr)
    if args.pareto is not None:
        return _pareto(args, base, config, settings, spec, out)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
        result = tune.tune(base, config, settings, spec=spec, out_dir=out, resume=args.resume, progress=not args.quiet,
                           step_check=not args.no_step_check, plots=not args.no_plots, checked=checked)
    wall = time.perf_counter() - t0
    summary = result.summary()
    summary["wall_time_s"] = wall
    record = provenance(argv, config=dataclasses.asdict(config), settings=tune.settings_to_dict(settings))
    with outdir.atomic_path(out / "tuned_gains.json") as tmp:
        scenario_files.save_gains(tmp, result.gains, group=result.group, controller=result.controller, tune=summary,
                      provenance=record)
    outdir.write_json(out / "history.json", {"history": result.history, "summary": summary})
    if not args.no_plots:
        _plots(result, base, config, out)
    v = result.verdict
    print(f"tune: {result.steps_done} steps{' (early stop)' if result.stopped_early else ''} in {wall:.1f} s; "
          f"validation loss {result.val_loss_before:.4g} -> {result.val_loss_after:.4g} (best at step {result.best_step}"
          f"{', the base gains: no evaluation passed the guards' if result.chose_base else ''})")
    if result.group == "gains":
        print(f"ADT threshold (10): {result.adt_threshold_before:.4g} -> {result.adt_threshold_after:.4g} s; schedule ADT "
              f"{result.schedule_adt:.4g} s: " + ("respected" if result.adt_satisfied else
                                                 f"VIOLATED, needs {summary['slower_schedule_needed']}"))
    if result.step_check is not None:
        c = result.step_check
        print(f"step re-check dt={config.dt:g} vs dt/2: stable {c.stable}, accurate {c.accurate} "
              f"(max |e(dt) - e(dt/2)| = {c.max_error_difference:.3g})")
    print(f"wrote {out}/tuned_gains.json, history.json" + ("" if v is None else ", evaluation.json, evaluation.md"))
    if v is not None:
        print("\n".join(v.metrics_table()))
        if v.realistic is not None:
            print("the same variants under realistic sensing and rotors:\n" + "\n".join(v.realistic.metrics_table()))
        print(v.last_line())
    else:
        print("no held-out verdict (--n-test 0 or a stopped run): the gains are unjudged on the mission")
    return summary


def _pareto(args, base, config, settings, spec, out: Path) -> dict:
    import quadswitch_jax as qs
    from quadswitch_jax.tune import pareto

    pareto.thrust_weights(args.pareto)  # refuses K < 2 before any work
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
        rows = pareto.pareto_front(base, config, settings, spec=spec, out_dir=out, points=args.pareto,
                                   progress=not args.quiet, plots=not args.no_plots)
    print("| point | thrust weight | RMS e_z q50 (cm) | peak thrust q50 (N) | max e_att q50 (deg) | vartheta* (s) "
          "| realistic: RMS e_z q50 (cm), saturated q50 | verdicts | front |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        real = (f"{100 * r['realistic_rms_e_z_m_q50']:.3g}, {100 * r['realistic_saturation_fraction_q50']:.3g} %"
                if "realistic_rms_e_z_m_q50" in r else "-")
        print(f"| {r['point']} | {r['thrust_weight']:.3g} | {100 * r['rms_e_z_m_q50']:.3g} | {r['max_thrust_N_q50']:.4g} | "
              f"{math.degrees(r['max_e_att_rad_q50']):.3g} | {r['adt_threshold_s']:.4g} | {real} | "
              f"{'pass' if r['guards_pass'] else 'FAIL'} | {'yes' if r['on_front'] else ''} |")
    b = rows[0]
    print(f"base gains: RMS e_z q50 {100 * b['base_rms_e_z_m_q50']:.3g} cm, peak thrust q50 {b['base_max_thrust_N_q50']:.4g} N; "
          f"wrote {out}/pareto.json" + ("" if args.no_plots else ", pareto.png") + f" and {len(rows)} gains files")
    return {"pareto": rows}


def _plots(result, base, config, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import quadswitch_jax as qs
    from quadswitch_jax.sim.params import with_parameter_group

    h = result.history
    fig, ax = plt.subplots(figsize=(6, 3.5))
    tr = [(r["step"], r["train_loss"]) for r in h if "train_loss" in r]
    va = [(r["step"], r["validation_loss"]) for r in h if "validation_loss" in r]
    if tr:
        ax.plot(*zip(*tr), lw=1, label="train (mini-batch)")
    ax.plot(*zip(*va), "o-", label="validation")
    ax.set(xlabel="optimiser step", ylabel="mission loss (1 = base gains per term)", yscale="log", title="Tuning loss")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "loss_curves.png", dpi=120)
    plt.close(fig)

    cfg = dataclasses.replace(config, save_every=max(1, config.n_steps // 3000))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)
        runs = [(qs.simulate(base, cfg), "base gains"),
                (qs.simulate(with_parameter_group(base, result.group, result.gains), cfg), "tuned gains")]
    fig, axes = plt.subplots(4, 1, figsize=(7, 7), sharex=True)
    labels = ("$e_z$ (m)", r"$e_\phi$ (deg)", r"$e_\theta$ (deg)", r"$e_\psi$ (deg)")
    for run, name in runs:
        t, e = np.asarray(run.trajectory.t), np.asarray(run.trajectory.error).copy()
        e[:, 1:] = np.degrees(e[:, 1:])
        for i, a in enumerate(axes):
            a.plot(t, e[:, i], lw=1, label=name)
    for i, a in enumerate(axes):
        a.set_ylabel(labels[i])
        a.grid(alpha=0.3)
    axes[0].legend()
    axes[0].set_title("The mission's base scenario: tracking with the base and the tuned gains")
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out / "tracking_before_after.png", dpi=120)
    plt.close(fig)
