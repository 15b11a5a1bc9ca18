"""Monte Carlo robustness sweeps: variant specs, sampling from a key, streaming metrics, chunking,
sharding over devices, resume.

A sweep runs ``n`` *variants* of a base scenario (the paper's by default). Variant ``i`` is drawn
from ``jax.random.fold_in(jax.random.key(seed), i)``, so the same seed gives the same variants on
any device count and chunk size. A :class:`SweepSpec` says what is drawn; it is static (hashable,
no arrays) and has a JSON form (:func:`spec_from_dict`, :func:`spec_to_dict`)::

    {
      "params": {                               # any leaf of the Scenario, "group.field[index]"
        "vehicle.mass":   {"dist": "uniform", "low": 0.8, "high": 1.2, "relative": true},
        "gains.boundary_layer": {"dist": "choice", "values": [0.03, 0.1]},
        "disturbance.pulse_height[3]": {"dist": "uniform", "low": 0, "high": 1e-3},
        "initial.euler":  {"dist": "normal", "mean": 0.1, "std": 0.02}
      },
      "payload": {                              # physical bodies: sets vehicle.mass and .inertia
        "airframe_mass": 1.5, "airframe_inertia": [1.69e-5, 1.69e-5, 3.38e-5],
        "payloads": [{"mass": {"dist": "uniform", "low": 0.05, "high": 0.15},
                      "offset": [0, 0, -0.1], "size": [0.05, 0.05, 0.05], "phases": [2, 3]}]
      },
      "schedule": {"dwell_factor": 1.2, "chatter_bound": 2, "max_switches": 8, "require_adt": true},
      "settle_band": [0.005, 0.0087, 0.0087, 0.0087]
    }

Each variant streams its metrics through the rollout (no trajectory is stored) and gives one row
of scalar columns plus per-switch arrays; :func:`run_sweep` returns them with a summary and
:func:`write_outputs` writes ``metrics.npz``, ``metrics.csv`` and ``summary.json``.

Where things are (every name below is also importable from this package):

- :mod:`~quadswitch_jax.sweep.spec`: the types :class:`SweepSpec`, :class:`Dist`, :class:`PayloadModel`,
  :class:`Payload`, :class:`ScheduleSpec`, :data:`DEFAULT_SPEC`, :func:`resolve_spec`.
- :mod:`~quadswitch_jax.sweep.spec_json`: their JSON form, :func:`spec_from_dict`, :func:`spec_to_dict`,
  :func:`load_spec`.
- :mod:`~quadswitch_jax.sweep.spec_checks`: :func:`validate_spec`, :func:`check_variants` (every sampled
  variant checked before a sweep runs).
- :mod:`~quadswitch_jax.sweep.distributions`: the distributions (:data:`KINDS`), their checks and draws.
- :mod:`~quadswitch_jax.sweep.parameter_paths`: parameter paths ``"group.field[i, j]"``.
- :mod:`~quadswitch_jax.sweep.sampling`: the payload model's bodies, random schedules
  (:func:`sample_schedule`), :func:`sample_variant`, :func:`sample_variants`.
- :mod:`~quadswitch_jax.sweep.metrics`: the metrics every sweep writes: the column table
  :data:`METRIC_COLUMNS` (which the tuner, the verdict, the comparison and the figures read through
  :func:`~quadswitch_jax.sweep.metrics.metric_names`), :class:`SweepMetrics`, the :data:`SWEEP` observer
  (:func:`make_observer`), :func:`settle_reference`, :func:`finalize`.
- :mod:`~quadswitch_jax.sweep.blocks`: a block's computation (batch-last or vmapped) and its one executable
  for all devices.
- :mod:`~quadswitch_jax.sweep.runner`: :func:`run_sweep`, :class:`SweepResult`, chunk sizing, the
  manifest and resume, :func:`shard_range`.
- :mod:`~quadswitch_jax.sweep.shards`: :func:`merge_shards` (the shards of one sweep back into its
  outputs), :func:`run_distributed` (one sweep over the processes of a ``jax.distributed`` job).
- :mod:`~quadswitch_jax.sweep.stats`: :func:`wilson_interval`, :func:`summarize`.
- :mod:`~quadswitch_jax.sweep.files`: :func:`write_outputs`, :func:`load_metrics`,
  :func:`worst_variants`, :func:`resimulate`, :func:`resimulate_many`.
- :mod:`~quadswitch_jax.sweep.compare`: the side-by-side table of several controllers' sweeps.
- :mod:`~quadswitch_jax.sweep.plots`: Matplotlib figures; loaded on first use of ``sweep.plots``
  (it selects the Agg backend), not by ``import quadswitch_jax``.
"""

from __future__ import annotations

from quadswitch_jax.sweep import compare
from quadswitch_jax.sweep.distributions import KINDS
from quadswitch_jax.sweep.files import (
    first_variant,
    load_metrics,
    resimulate,
    resimulate_many,
    worst_variants,
    write_outputs,
)
from quadswitch_jax.sweep.metrics import (
    COORDS,
    FLAG_COLUMNS,
    METRIC_COLUMNS,
    SWEEP,
    UNITS,
    SweepMetrics,
    finalize,
    column_names,
    make_observer,
    settle_reference,
)
from quadswitch_jax.sweep.chunks import FORMAT_VERSION
from quadswitch_jax.sweep.blocks import BLOCK_LAYOUT
from quadswitch_jax.sweep.runner import (
    BLOCK_WIDTH,
    MANIFEST,
    SweepResult,
    available_memory_bytes,
    block_width_for_budget,
    bytes_per_variant,
    chunk_size_for_budget,
    check_resumable,
    check_shard,
    run_sweep,
    shard_range,
    sweep_config,
    variant_range,
)
from quadswitch_jax.sweep.sampling import payload_bodies, sample_schedule, sample_variant, sample_variants
from quadswitch_jax.sweep.spec import (
    DEFAULT_SETTLE_BAND,
    DEFAULT_SPEC,
    GROUPS,
    Dist,
    Payload,
    PayloadModel,
    ScheduleSpec,
    SweepSpec,
    resolve_spec,
)
from quadswitch_jax.sweep.spec_checks import INVALID_MODES, check_variants, validate_spec
from quadswitch_jax.sweep.spec_json import load_spec, spec_from_dict, spec_to_dict
from quadswitch_jax.sweep.shards import merge_shards, run_distributed, shard_dir
from quadswitch_jax.sweep.stats import QUANTILES, summarize, wilson_interval

__all__ = [
    "COORDS", "DEFAULT_SETTLE_BAND", "DEFAULT_SPEC", "FLAG_COLUMNS", "FORMAT_VERSION", "GROUPS", "INVALID_MODES", "KINDS",
    "MANIFEST",
    "METRIC_COLUMNS", "QUANTILES", "SWEEP", "UNITS", "Dist", "Payload", "PayloadModel", "ScheduleSpec", "SweepMetrics",
    "BLOCK_LAYOUT", "BLOCK_WIDTH", "SweepResult", "SweepSpec", "available_memory_bytes", "block_width_for_budget", "bytes_per_variant", "check_variants", "chunk_size_for_budget",
    "column_names", "compare",
    "finalize", "load_metrics", "load_spec", "make_observer", "payload_bodies", "resimulate", "resimulate_many", "resolve_spec",
    "check_resumable", "check_shard", "first_variant", "merge_shards", "run_distributed", "run_sweep", "sample_schedule", "sample_variant", "sample_variants", "settle_reference", "spec_from_dict",
    "shard_dir", "shard_range", "spec_to_dict", "summarize", "sweep_config", "variant_range", "validate_spec", "wilson_interval", "worst_variants", "write_outputs",
]


def __getattr__(name: str):
    if name == "plots":  # Matplotlib only when asked for
        import importlib

        return importlib.import_module("quadswitch_jax.sweep.plots")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
