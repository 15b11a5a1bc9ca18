"""The input pipeline every command runs, in one order: the output directory checked (before JAX starts), JAX
started (float width, host devices), the model loaded (preset, ``--scenario``, ``--gains``, the command's own
config options, the model options), validated, and the warnings printed (non-physical parameters, the
stability warning). ``simulate``, ``sweep``, ``tune`` and ``analyze`` call these; what each adds (a sweep's
spec, the tuner's settings) comes between loading and the stability warning."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path


def add_input_arguments(ap, role: str, out_default: str) -> None:
    """The options every command reads through :func:`load_model` and :func:`vacant_out`, one type and help
    each: ``--scenario``, ``--gains``, ``--out``, ``--overwrite`` (``role``: what the files override, e.g.
    ``"the base scenario"``; ``out_default``: the default ``--out``)."""
    from quadswitch_jax.cli.common import output_dir

    ap.add_argument("--scenario", type=Path, default=None,
                    help=f"JSON overriding any parameter of {role} and its config (on top of --scenario-preset)")
    ap.add_argument("--gains", type=Path, default=None,
                    help=f"JSON of {role}'s controller gains (the tuner's tuned_gains.json format)")
    ap.add_argument("--out", type=output_dir, default=None, help=f"output directory (default {out_default})")
    ap.add_argument("--overwrite", action="store_true",
                    help="write into a non-empty --out, replacing a previous run's outputs there (default: refused)")


def vacant_out(out, stem: str, **policy) -> Path:
    """``out``, or ``runs/<stem with the time filled in>`` when not given, checked by :func:`outdir.check_vacant`
    (``policy``: overwrite, resume, resumable, marker) before JAX starts or anything compiles."""
    import datetime

    from quadswitch_jax import outdir

    out = Path(out) if out is not None else Path("runs") / datetime.datetime.now().strftime(stem)
    outdir.check_vacant(out, **policy)
    return out


def start_jax(x64: bool, host_devices=False) -> None:
    """Import JAX, switch to float64 when ``x64``, and split the CPU into ``host_devices`` XLA devices (None: the
    usable cores; False: left as it is) before any computation creates the backend."""
    import jax

    if x64:
        jax.config.update("jax_enable_x64", True)
    if host_devices is not False:
        from quadswitch_jax.cli.common import configure_host_devices

        configure_host_devices(host_devices)


def load_model(args, config_options: dict | None = None, controller: str | None = None, *,
               round_horizon: bool = False):
    """The (scenario, config) a command runs: ``--scenario-preset`` (default the paper's), ``--scenario`` on top,
    ``--gains`` on top of that, then the command's own config options (``{SimConfig field: value}``, a None
    value not given), then the model options (:func:`~quadswitch_jax.cli.options.apply_model_arguments`;
    ``controller`` overrides ``--controller``). A gains file the controller does not read is refused.
    ``round_horizon``: a given ``dt`` also moves ``t_final`` to the nearest whole number of steps."""
    from quadswitch_jax.cli.options import apply_model_arguments
    from quadswitch_jax.sim import scenario_files
    from quadswitch_jax.sim.params import with_controller_group

    scenario, config = scenario_files.load_scenario(args.scenario, args.gains, args.scenario_preset)
    given = {k: v for k, v in (config_options or {}).items() if v is not None}
    if round_horizon and "dt" in given:
        given["t_final"] = round(config.t_final / given["dt"]) * given["dt"]
    scenario, config = apply_model_arguments(args, scenario, dataclasses.replace(config, **given), controller)
    scenario = with_controller_group(scenario, config.controller)
    if args.gains is not None:
        scenario_files.check_gains_file_controller(args.gains, config.controller)
    return scenario, config


def print_warnings(notes) -> None:
    """Each note as a ``warning:`` line on stderr."""
    for note in notes:
        print(f"warning: {note}", file=sys.stderr)


def stability_note(scenario, config) -> str | None:
    """The stability warning (:func:`quadswitch_jax.analysis.stability_warning`: ``config.dt`` beyond, or within
    20 % of, the largest stable control period predicted for a payload phase the schedule visits), printed;
    returned (None when clear). Its result is kept beside the compiled programs (:func:`stability_cache_file`),
    so a command run again on the same inputs does not trace and linearise the loop again."""
    return stability_note_started(scenario, config, thread=False)()


def stability_note_started(scenario, config, *, thread: bool = True):
    """:func:`stability_note` begun now, in a thread (``thread``), for a command that compiles its own program
    meanwhile (``simulate``): XLA compiles mostly without the GIL, so the warning's trace and compile overlap the
    command's on a second core (docs/benchmarks.md). Returns ``wait()``, which joins the thread, prints the warning
    and returns it (None when clear), raising the thread's error if it had one: the caller calls it before its
    run starts, so the warning still comes before the work. A kept warning is read at once, with no thread."""
    import json
    import threading

    cached = stability_cache_file(scenario, config)
    done: dict = {}
    if cached is not None:
        try:
            done["message"] = json.loads(cached.read_text())["warning"]
        except (OSError, ValueError, KeyError, TypeError):  # absent, or unreadable: computed afresh
            pass

    def work():
        try:
            done["message"] = _computed_message(scenario, config, cached)
        except BaseException as err:  # handed to wait(), in the caller's thread
            done["error"] = err

    worker = None
    if "message" not in done:
        if thread:
            worker = threading.Thread(target=work, name="quadswitch-stability-warning")
            worker.start()
        else:
            work()

    def wait() -> str | None:
        if worker is not None:
            worker.join()
        if "error" in done:
            raise done["error"]
        message = done["message"]
        print_warnings([message] if message else [])
        return message

    return wait


def _computed_message(scenario, config, cached) -> str | None:
    """The stability warning computed, and kept in ``cached`` (a path, or None: not kept)."""
    from quadswitch_jax import outdir
    from quadswitch_jax.analysis import stability_warning

    message = stability_warning(scenario, config)
    if cached is not None:
        try:
            cached.parent.mkdir(parents=True, exist_ok=True)
            outdir.write_json(cached, {"warning": message})
        except OSError:  # a read-only cache: the warning is still printed
            pass
    return message


def compilation_cache_root():
    """JAX's persistent compilation cache directory in this process (``--compile-cache``, the environment, or
    the test suite's), or None when it is off."""
    import jax

    root = jax.config.jax_compilation_cache_dir
    return Path(root) if jax.config.jax_enable_compilation_cache and root else None


def stability_cache_file(scenario, config):
    """Where the stability warning of (scenario, config) is kept: ``<compilation cache>/stability_warnings/<key>.json``,
    the key a SHA-256 of the package's source, the JAX and NumPy versions, the float width, the backend and every
    parameter and config field (:func:`~quadswitch_jax.sim.scenario_files.scenario_to_dict`, exact floats); None
    when JAX's persistent compilation cache is off (``--compile-cache off``): then nothing is kept."""
    import hashlib
    import json

    import jax

    from quadswitch_jax import outdir
    from quadswitch_jax.sim import scenario_files
    from quadswitch_jax.sim.provenance import versions

    root = compilation_cache_root()
    if root is None:
        return None
    package = Path(__file__).resolve().parents[1]
    source = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        source.update(path.relative_to(package).as_posix().encode() + b"\0" + path.read_bytes())
    key = json.dumps({"source": source.hexdigest(), "versions": versions(), "x64": bool(jax.config.jax_enable_x64),
                      "backend": jax.default_backend(),
                      "inputs": outdir.jsonable(scenario_files.scenario_to_dict(scenario, config))}, sort_keys=True)
    return root / "stability_warnings" / f"{hashlib.sha256(key.encode()).hexdigest()}.json"
