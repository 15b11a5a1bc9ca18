"""``quadswitch sweep``: Monte Carlo robustness sweep, a thin argparse layer over :mod:`quadswitch_jax.sweep`.

Writes into ``--out``: ``sweep_manifest.json`` and ``chunks/`` (for ``--resume``), ``metrics.npz``
and ``metrics.csv`` (one row per variant), ``summary.json`` and the figures (histograms, error vs
payload mass, worst-case trajectories re-simulated).

Beyond one process: ``--shard I/M`` runs one of M slices of the sweep (a scheduler's job array; ``quadswitch
merge`` joins them), and ``--coordinator HOST:PORT --num-processes N --process-id I`` (or ``--distributed``,
which lets ``jax.distributed.initialize()`` read a cluster launcher's environment, e.g. SLURM) runs N
cooperating processes: each its shard under ``--out/shards/``, process 0 merging into ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from pathlib import Path

from quadswitch_jax.cli.common import nonnegative_int, positive_float, positive_int, seed_int
from quadswitch_jax.cli.inputs import add_input_arguments, load_model, print_warnings, stability_note, start_jax, vacant_out


def add_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    ap.add_argument("--n", type=positive_int, required=True, help="number of variants")
    ap.add_argument("--seed", type=seed_int, default=0,
                    help="PRNG seed in [0, 2**32) (variant i uses fold_in(key(seed), i)); default 0")
    ap.add_argument("--spec", type=Path, default=None,
                    help="JSON sweep spec (params / payload / schedule / settle_band); default: masses and inertias +-20 %%")
    add_input_arguments(ap, "the base scenario", "runs/sweep-<timestamp>/")
    ap.add_argument("--t-final", type=float, default=None, help="horizon in s (default 60)")
    ap.add_argument("--dt", type=float, default=None, help="control/integration step in s (default 1e-3)")
    ap.add_argument("--transient", type=float, default=None, help="metrics ignore t < this (s; default 5)")
    ap.add_argument("--divergence-bound", type=float, default=None, help="||xi|| above this counts as diverged (default 1e3)")
    ap.add_argument("--chunk-size", type=positive_int, default=None,
                    help="variants per chunk file, rounded up to a multiple of block width x devices (default: one block per device)")
    ap.add_argument("--memory-budget-gb", type=positive_float, default=None,
                    help="memory for the chunks in flight, GiB over all devices (default: half the free memory)")
    ap.add_argument("--resume", action="store_true", help="continue the sweep in --out (refused if spec/seed/version differ)")
    ap.add_argument("--block-width", type=positive_int, default=None,
                    help="variants per device per compiled call (default on CPU 512, or the sweep's size rounded up to "
                         "64 when smaller; 8192 on accelerators); rows are bit-identical whatever --chunk-size and the "
                         "device count, and on batch-last blocks whatever the width")
    ap.add_argument("--block-layout", choices=("batch_last", "vmap"), default=None,
                    help="how a block is evaluated (default batch_last on CPU, vmap elsewhere): the variants on the minor "
                         "axis, or jax.vmap; the two agree to rounding, not bit for bit (part of the sweep's identity)")
    ap.add_argument("--x64", action="store_true", help="run in float64 (default float32)")
    ap.add_argument("--host-devices", type=int, default=None,
                    help="split the CPU into this many JAX devices and shard the variants over them (XLA runs one "
                         "small-batch loop per device; default: the usable cores; the rows do not depend on it)")
    ap.add_argument("--worst", type=nonnegative_int, default=3, help="re-simulate and plot this many worst variants (default 3)")
    ap.add_argument("--worst-metric", default="max_e_z_m", help="column that ranks the worst variants (diverged first)")
    ap.add_argument("--invalid", default="refuse", choices=("refuse", "drop"),
                    help="sampled variants that break a rule (e.g. (9e), a roll beyond pi/2) are found before anything "
                         "runs: refuse the sweep (default), or drop them: left out of every statistic, counted as "
                         "n_invalid, flagged in the 'invalid' column"),
    ap.add_argument("--shard", type=_shard_arg, default=None, metavar="I/M",
                    help="run only slice I of M (I from 0) of the seeded variant set, e.g. one job of a job array; "
                         "its rows are those of the whole sweep; join the M directories with `quadswitch merge`")
    ap.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                    help="jax.distributed coordinator (process 0's host and a free port): run this sweep as one of "
                         "--num-processes cooperating processes")
    ap.add_argument("--num-processes", type=positive_int, default=None, help="processes of the distributed sweep")
    ap.add_argument("--process-id", type=int, default=None, help="this process's index in [0, --num-processes)")
    ap.add_argument("--distributed", action="store_true",
                    help="join a distributed sweep whose coordinator, size and index jax.distributed.initialize() reads "
                         "from the cluster launcher's environment (e.g. SLURM)")
    ap.add_argument("--init-timeout", type=positive_int, default=300,
                    help="seconds a distributed sweep's processes wait for each other to connect (default 300)")
    ap.add_argument("--heartbeat-timeout", type=positive_int, default=100,
                    help="seconds without a heartbeat before a distributed sweep declares a process dead and stops "
                         "every process (default 100)")
    ap.add_argument("--no-plots", action="store_true", help="skip the figures")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    from quadswitch_jax.cli.options import add_model_arguments

    return add_model_arguments(ap, several_controllers=True)


def _shard_arg(text: str) -> tuple[int, int]:
    from quadswitch_jax.sweep.shards import parse_shard

    try:
        return parse_shard(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err).removeprefix("--shard must be ")) from None


def distributed_options(args) -> dict | None:
    """The ``jax.distributed.initialize`` arguments asked for on the command line, checked (None: one process)."""
    given = {k: getattr(args, k) for k in ("coordinator", "num_processes", "process_id") if getattr(args, k) is not None}
    if not given and not args.distributed:
        return None
    if args.distributed and given:
        raise ValueError("--distributed reads the cluster's environment: leave out --coordinator, --num-processes "
                         "and --process-id (or give all three without --distributed)")
    if given and len(given) < 3:
        missing = sorted({"coordinator", "num_processes", "process_id"} - set(given))
        raise ValueError(f"a distributed sweep needs --coordinator, --num-processes and --process-id; missing "
                         f"{', '.join('--' + m.replace('_', '-') for m in missing)}")
    if given:
        host, sep, port = args.coordinator.rpartition(":")
        if not (sep and host and port.isdigit() and 0 < int(port) < 65536):
            raise ValueError(f"--coordinator must be HOST:PORT (port 1-65535); got {args.coordinator!r}")
        if not 0 <= args.process_id < args.num_processes:
            raise ValueError(f"--process-id must be in [0, --num-processes = {args.num_processes}); got {args.process_id}")
    if args.shard is not None:
        raise ValueError("--shard and a distributed sweep exclude each other: the processes of a distributed sweep "
                         "take their shards themselves")
    return {"coordinator_address": given.get("coordinator"), "num_processes": given.get("num_processes"),
            "process_id": given.get("process_id")}


def initialize_distributed(options: dict, timeout_s: int = 300, heartbeat_s: int = 100) -> None:
    """``jax.distributed.initialize`` with CPU collectives (gloo) and the given timeouts, before any JAX work."""
    import inspect

    import jax

    timeouts = {"initialization_timeout": int(timeout_s), "heartbeat_timeout_seconds": int(heartbeat_s)}
    accepted = inspect.signature(jax.distributed.initialize).parameters
    missing = [k for k in timeouts if k not in accepted]
    if missing:  # heartbeat_timeout_seconds came with jax 0.7
        raise ValueError(f"a distributed sweep needs jax.distributed.initialize({', '.join(missing)}=...), which jax "
                         f"{jax.__version__} does not take; install jax >= 0.7 (the constraints pin a newer one)")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(**{k: v for k, v in options.items() if v is not None}, **timeouts)


HELP = "Monte Carlo robustness sweep over payloads, disturbances, schedules"
"""The one-line help ``quadswitch --help`` lists."""


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``sweep`` on the ``quadswitch`` sub-parsers."""
    return add_arguments(subparsers.add_parser("sweep", help=HELP))


def sweep_main(args, argv) -> dict:
    """Run the sweep; with several ``--controller`` names, one sweep each (same variants, same seed)
    into ``--out/<name>/`` and a comparison table (``comparison.md``, ``comparison.json``) and figure."""
    from quadswitch_jax.cli.options import controller_names

    names = controller_names(args.controller)
    distributed = distributed_options(args)
    if (distributed is not None or args.shard is not None) and len(names) > 1:
        raise ValueError("--shard and distributed sweeps run one --controller at a time (one job per controller)")
    if distributed is not None and args.out is None:
        raise ValueError("a distributed sweep needs --out (a directory every process can reach)")
    if distributed is None:  # before JAX starts or anything compiles (a distributed sweep checks its shard's)
        out = vacant_out(args.out, "sweep-%Y%m%d-%H%M%S", overwrite=args.overwrite, resume=args.resume,
                         marker="sweep_manifest.json" if len(names) == 1 else None)
    else:
        out = args.out
    start_jax(args.x64, args.host_devices)
    if distributed is not None:
        initialize_distributed(distributed, args.init_timeout, args.heartbeat_timeout)
        return _distributed_sweep(args, argv, names[0], args.out)
    if len(names) == 1:
        return _one_sweep(args, argv, names[0], out)
    prepared = [_prepare(args, name) for name in names]  # every controller's options checked before any runs
    with _claim(args, out, marker=None):  # each controller's directory is claimed by its own sweep
        return _compare(args, argv, names, prepared, out)


SWEEP_OUTPUTS = ("sweep_manifest.json", "chunks", "metrics.npz", "metrics.csv", "summary.json", "*.png",
                 "comparison.json", "comparison.md", ".*.tmp*")
"""What ``sweep`` writes into ``--out`` (what ``--overwrite`` removes first; with several controllers also
their ``<name>/`` directories)."""


def _claim(args, out, marker="sweep_manifest.json"):
    """Hold ``out`` while this process writes it (each process of a distributed sweep holds its own shard's)."""
    from quadswitch_jax import outdir
    from quadswitch_jax.controllers import CONTROLLERS

    return outdir.claim(out, SWEEP_OUTPUTS + tuple(CONTROLLERS), overwrite=args.overwrite, resume=args.resume,
                        marker=marker)


def _compare(args, argv, names, prepared, out) -> dict:
    from quadswitch_jax import outdir

    summaries = {name: _one_sweep(args, argv, name, out / name, prepared=p) for name, p in zip(names, prepared)}
    from quadswitch_jax.sweep import compare

    rows = compare.comparison_rows(summaries)
    table = compare.markdown_table(rows)
    outdir.write_json(out / "comparison.json", rows)
    outdir.write_text(out / "comparison.md", table)
    if not args.no_plots:
        import numpy as np

        from quadswitch_jax.sweep import plots as sweep_plots

        columns = {name: dict(np.load(out / name / "metrics.npz")) for name in names}
        sweep_plots.save_comparison_figure(columns, out / "comparison.png")
    print(table)
    return {"comparison": rows, "summaries": summaries}


def _prepare(args, controller, out=None):
    import quadswitch_jax as qs
    from quadswitch_jax import sweep

    base, config = load_model(args, {"t_final": args.t_final, "dt": args.dt, "metrics_start": args.transient,
                                     "divergence_bound": args.divergence_bound}, controller)
    spec = sweep.load_spec(args.spec) if args.spec is not None else sweep.spec_from_dict(sweep.DEFAULT_SPEC)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", qs.PhysicalPlausibilityWarning)  # warned once, and kept, by the sweep itself
        spec = sweep.validate_spec(spec, base, config, probe=0)  # the variants themselves: check_variants below
    try:
        lo, hi = sweep.variant_range(args.n, sweep.check_shard(args.shard, args.n))
    except ValueError as err:
        raise ValueError(f"--shard {args.shard[0]}/{args.shard[1]}: {err}") from None
    if args.resume and out is not None:  # the recorded sweep's identity first: nothing compiled yet
        sweep.check_resumable(out, spec, args.n, args.seed, config, base, shard=args.shard, invalid=args.invalid,
                              layout=args.block_layout)
    sweep.check_variants(spec, base, config, hi, args.seed, invalid=args.invalid, start=lo)  # every variant, before any work
    columns = sweep.column_names(spec, base, config)
    if args.worst_metric not in columns:
        raise ValueError(f"--worst-metric {args.worst_metric!r} is not a column of this sweep; columns: {', '.join(columns)}")
    stability_note(base, config)  # the base scenario's phases
    return base, config, spec


def _distributed_sweep(args, argv, controller, out) -> dict:
    """One process of a distributed sweep: every variant and ``--out`` checked on every process, then this
    process's shard under ``out/shards/`` and, on process 0, the merge into ``out``
    (:func:`quadswitch_jax.sweep.shards.distributed_steps`). Process 0 holds ``out`` throughout."""
    import contextlib

    import jax

    from quadswitch_jax import outdir
    from quadswitch_jax.sweep import shards

    me, count = jax.process_index(), jax.process_count()
    prepared = _prepare(args, controller)  # every variant, on every process: an invalid one refuses the whole job
    _refuse_sweep_dir(out, "a distributed sweep's --out")
    outdir.check_vacant(out, overwrite=args.overwrite, resume=args.resume, marker=shards.SHARDS_DIR)
    shards.barrier(f"quadswitch-checked-{count}", max(600.0, float(args.init_timeout)))  # nothing written before
    holder = (outdir.claim(out, shards.MERGED_OUTPUTS, overwrite=args.overwrite, resume=not args.overwrite)
              if me == 0 else contextlib.nullcontext())

    def run_shard(own, shard):
        args.shard = shard
        with _claim(args, own):
            _sweep_into(args, argv, own, *prepared, plots=False)
        print(f"[process {me}/{count}] shard {me}/{count} done; waiting for the others", file=sys.stderr)

    def merge(dirs):
        return merge_into(argparse.Namespace(dirs=dirs, out=out, overwrite=args.overwrite, no_plots=args.no_plots,
                                             worst=args.worst, worst_metric=args.worst_metric), argv, held=True)

    with holder:
        merged = shards.distributed_steps(out, run_shard, merge, 24 * 3600.0)
    return merged if merged is not None else {"process": me, "shard": [me, count]}


def _refuse_sweep_dir(out, what: str) -> None:
    from quadswitch_jax.sweep import MANIFEST

    if (Path(out) / MANIFEST).exists():
        raise ValueError(f"{what} {out} holds a sweep or a shard of its own ({MANIFEST}); choose another directory")


def merge_into(args, argv, held: bool = False) -> dict:
    """``quadswitch merge``: the shards in ``args.dirs`` joined into ``args.out``, written as one run writes it.
    ``held``: ``out`` is already claimed by the caller (process 0 of a distributed sweep, whose ``out``
    holds the shards: only the merged outputs are written there)."""
    from quadswitch_jax import outdir
    from quadswitch_jax.sweep import shards

    out = Path(args.out)
    _refuse_sweep_dir(out, "merge --out")
    with outdir.claim(out, shards.MERGED_OUTPUTS, overwrite=args.overwrite and not held, resume=held, resumable=False):
        result, manifest = shards.merge_shards(args.dirs)
        if not args.no_plots and args.worst and args.worst_metric not in result.columns:
            raise ValueError(f"--worst-metric {args.worst_metric!r} is not a column of this sweep; columns: "
                             f"{', '.join(result.columns)}")
        from quadswitch_jax.sim.provenance import command_line

        result.summary["provenance"]["command"] = command_line(argv)
        spec, seed, _, config, base = shards.sweep_inputs(manifest)
        _write_results(args, result, out, spec, seed, config, base)
    summary = result.summary
    print(f"merged {summary['n_shards']} shards: {summary['n_variants']} variants, diverged {summary['n_diverged']} "
          f"= {summary['failure_rate']:.4f}; wrote {out}/summary.json, metrics.npz, metrics.csv"
          + ("" if args.no_plots else ", figures"))
    return summary


def _write_results(args, result, out, spec, seed, config, base, plots: bool = True) -> None:
    """metrics.npz/.csv, the figures (unless ``--no-plots``) and summary.json of a sweep's result; with
    ``plots=False`` (a distributed sweep's shard, merged afterwards) summary.json only."""
    import time

    from quadswitch_jax import outdir, sweep

    summary = result.summary
    t0 = time.perf_counter()
    if plots:
        sweep.write_outputs(result, out)
        summary["output_write_s"] = time.perf_counter() - t0  # metrics.npz, metrics.csv, summary.json
    if plots and not args.no_plots:
        from concurrent.futures import ThreadPoolExecutor

        from quadswitch_jax.sweep import plots as sweep_plots

        first = sweep.first_variant(summary)  # rows of a shard keep the sweep's variant indices
        worst = sweep.worst_variants(result.columns, args.worst_metric, args.worst)
        cfg = dataclasses.replace(config, save_every=max(1, config.n_steps // 2000))
        # one thread draws (Python, Matplotlib used by it alone): the sweep's figures while the worst cases' replay
        # compiles and is dispatched here (XLA, mostly without the GIL), then each worst case as soon as its own
        # run is done, while the next ones run
        with ThreadPoolExecutor(1) as pool:
            jobs = [pool.submit(sweep_plots.save_sweep_figures, result.columns, out)]
            try:
                trajectories = sweep_plots.replay_worst_cases(spec, seed, worst, cfg, base, first)
            finally:
                jobs[0].exception()  # the sweep's figures finished (their error, if any, raised below) before leaving
            jobs.append(pool.submit(sweep_plots.save_worst_cases, spec, seed, worst, cfg, base, out, result.columns,
                                    first=first, trajectories=trajectories))
            errors = [job.exception() for job in jobs]  # both waited for; the first error raised
        for error in errors:
            if error is not None:
                raise error
        summary["worst_variants"] = [first + i for i in worst]
    outdir.write_json(out / "summary.json", summary)


def _one_sweep(args, argv, controller, out, prepared=None) -> dict:
    base, config, spec = prepared if prepared is not None else _prepare(args, controller, out)
    with _claim(args, out):  # after every check: refused inputs write nothing
        return _sweep_into(args, argv, out, base, config, spec)


def _sweep_into(args, argv, out, base, config, spec, plots: bool = True) -> dict:
    import jax

    from quadswitch_jax import sweep

    budget = None if args.memory_budget_gb is None else int(args.memory_budget_gb * (1 << 30))
    print(f"quadswitch sweep: {args.n} variants, seed {args.seed}, {config.controller} controller, {config.plant} plant, "
          f"{config.actuation} actuation, {config.sensors} sensors{', lateral loop' if config.lateral else ''}; "
          f"{config.n_steps} steps of {config.dt:g} s, "
          f"{'float64' if args.x64 else 'float32'}, {len(jax.local_devices())} device(s)"
          f"{'' if args.shard is None else ', shard %d/%d' % tuple(args.shard)}, output in {out}", file=sys.stderr)
    import quadswitch_jax as qs

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", qs.PhysicalPlausibilityWarning)  # e.g. the paper's base: kept in the summary
        result = sweep.run_sweep(spec, args.n, args.seed, config, base, out=out, chunk_size=args.chunk_size,
                                 memory_budget=budget, resume=args.resume, progress=not args.no_progress,
                                 block_width=args.block_width, invalid=args.invalid, shard=args.shard,
                                 layout=args.block_layout)
    summary = result.summary
    from quadswitch_jax.sim.provenance import command_line

    summary["provenance"]["command"] = command_line(argv)
    summary["warnings"] = sorted({str(w.message) for w in caught if issubclass(w.category, qs.PhysicalPlausibilityWarning)})
    print_warnings(summary["warnings"])
    _write_results(args, result, out, spec, args.seed, config, base, plots=plots)
    lo, hi = summary["failure_rate_ci95"]
    asked = summary["chunk_size_requested"]
    rounded = (f" (--chunk-size {asked} rounded up to a multiple of block width {summary['block_width']} x "
               f"{len(summary['devices'])} device(s))" if asked is not None and asked != summary["chunk_size"] else "")
    print(f"[{config.controller}] diverged {summary['n_diverged']}/{summary['n_variants']} = {summary['failure_rate']:.4f} "
          f"(95 % CI {lo:.4f} - {hi:.4f}); chunk {summary['chunk_size']}{rounded}, compile {summary['compile_time_s'] or 0:.1f} s, "
          f"wall {summary['wall_time_s']:.1f} s, {summary['variants_per_s'] or 0:.1f} variants/s"
          + (f"; tables written in {summary['output_write_s']:.1f} s" if "output_write_s" in summary else ""))
    q = summary["metrics"].get("max_e_z_m", {})
    if "q50" in q:
        print(f"max |e_z| after transient: median {q['q50'] * 100:.2f} cm, 95 % {q['q95'] * 100:.2f} cm, "
              f"99 % {q['q99'] * 100:.2f} cm; wrote {out}/summary.json"
              + (", metrics.npz, metrics.csv" if plots else " (the merge writes the tables)")
              + ("" if args.no_plots or not plots else ", figures"))
    return summary
