"""The checks of a sweep spec against its base scenario and config, before anything is traced:
:func:`validate_spec` (paths, ranges, payloads, schedules; a probe of drawn variants) and
:func:`check_variants` (every variant of a sweep, drawn in blocks: refused or dropped)."""

from __future__ import annotations

import dataclasses
import math
import re

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax.core.checks import InvalidValues
from quadswitch_jax.core.switching import adt_threshold_numpy, dwell_time_suffices
from quadswitch_jax.sim.params import Scenario, SimConfig, custom_groups, parameter_group
from quadswitch_jax.sim.validation import NONNEGATIVE_LEAVES, POSITIVE_LEAVES, invalid_variants, validate, validate_config
from quadswitch_jax.sweep.distributions import check_dist
from quadswitch_jax.sweep.parameter_paths import parse_path, scenario_leaf
from quadswitch_jax.sweep.sampling import SAMPLE_BLOCK, sample_variants
from quadswitch_jax.sweep.spec import GROUPS, ScheduleSpec, SweepSpec, resolve_spec


def validate_spec(spec: SweepSpec, base: Scenario, config: SimConfig, *, probe: int = 8,
                  invalid: str = "refuse") -> SweepSpec:
    """Check a spec against the base scenario before anything runs; return it resolved.

    ``probe`` variants (of seed 0) are drawn and checked as a smoke test; the sweep itself checks every
    one of its variants with :func:`check_variants`. With ``invalid="drop"`` the probe reports only errors
    that hold for the whole spec (a per-variant rule is left to :func:`check_variants`).

    Raises:
        ValueError: unknown parameter path or index, a distribution that can leave a parameter's
            range (e.g. a negative mass), malformed payloads or schedules, a dwell time not above
            vartheta* of (10) when ``require_adt`` is set; then, on ``probe`` sampled variants, any
            error of :func:`quadswitch_jax.validate_scenario` (e.g. (9e), (9f)).
    """
    if invalid not in INVALID_MODES:
        raise ValueError(f"invalid must be one of {INVALID_MODES} (--invalid); got {invalid!r}")
    validate_config(config)
    if config.metrics_start >= config.t_final:
        raise ValueError(
            f"the transient window (SimConfig.metrics_start = {config.metrics_start:g} s, --transient) covers the whole "
            f"horizon (t_final = {config.t_final:g} s): every post-transient metric would be empty; "
            "lower the transient or lengthen the run"
        )
    validate(base, config)
    n_sub = base.n_subsystems
    seen = set()
    for path, d in spec.params:
        group, field, idx = parse_path(path)
        groups = GROUPS + tuple(custom_groups())
        if group not in groups:
            if group in ("plant_schedule", "controller_schedule"):
                raise ValueError(f"parameter {path!r}: schedules are sampled by the 'schedule' section, not 'params'")
            raise ValueError(f"unknown parameter {path!r}: group {group!r} is not one of {list(groups)}")
        if group not in GROUPS and group not in base.custom:
            raise ValueError(f"parameter {path!r}: the base scenario does not hold the {group!r} group; pass "
                             f"with_controller_group(base, <its controller>) (the CLI does)")
        names = [f.name for f in dataclasses.fields(parameter_group(base, group))]
        if field not in names:
            raise ValueError(f"unknown parameter {path!r}: {group} has fields {names}")
        leaf = np.asarray(scenario_leaf(base, group, field))
        try:
            target = leaf[idx] if idx is not None else leaf
        except IndexError:
            raise ValueError(f"parameter {path!r}: index out of range for shape {leaf.shape}") from None
        key = f"{group}.{field}"
        if key == "sensor.seed":
            raise ValueError("parameter 'sensor.seed' cannot be sampled: each variant's noise seed is drawn from the "
                             "base scenario's sensor.seed and the variant index; set sensor.seed in the base scenario")
        entry = (key, None if idx is None else repr(idx))
        if entry in seen:
            raise ValueError(f"parameter {path!r} is given twice")
        whole, entries = (key, None) in seen, sorted(e for k, e in seen if k == key and e is not None)
        if (idx is None and entries) or (idx is not None and whole):
            raise ValueError(f"parameter {path!r} overlaps {key!r} given {'by entries' if idx is None else 'whole'}: "
                             "neither would say which wins; give the leaf whole or by its entries, not both")
        seen.add(entry)
        if spec.payload is not None and key in ("vehicle.mass", "vehicle.inertia"):
            raise ValueError(f"parameter {path!r} conflicts with the payload model, which sets vehicle.mass and vehicle.inertia")
        check_dist(d, f"parameter {path!r}", np.shape(target), positive=key in POSITIVE_LEAVES, nonnegative=key in NONNEGATIVE_LEAVES,
                    nominal=target)
    if spec.payload is not None:
        p = spec.payload
        check_dist(p.airframe_mass, "payload.airframe_mass (kg)", (), positive=True)
        check_dist(p.airframe_inertia, "payload.airframe_inertia (kg m^2)", (3,), positive=True)
        for i, x in enumerate(p.payloads):
            check_dist(x.mass, f"payload.payloads[{i}].mass (kg)", (), positive=True)
            check_dist(x.offset, f"payload.payloads[{i}].offset (m)", (3,))
            check_dist(x.size, f"payload.payloads[{i}].size (m)", (3,), nonnegative=True)
            if not x.phases or any(not (1 <= ph <= n_sub) for ph in x.phases):
                raise ValueError(f"payload.payloads[{i}].phases must be 1-based ids in 1..{n_sub}; got {list(x.phases)}")
            for j, name in ((x.mass, "mass"), (x.offset, "offset"), (x.size, "size"), (p.airframe_mass, "airframe_mass"),
                            (p.airframe_inertia, "airframe_inertia")):
                if j.relative:
                    raise ValueError(f"payload.{name}: relative distributions have no nominal value in the payload model")
    if len(spec.settle_band) != 4 or not all(b > 0 for b in spec.settle_band):
        raise ValueError(f"settle_band must be 4 numbers > 0 (m, rad, rad, rad); got {list(spec.settle_band)}")
    spec = resolve_spec(spec, base)
    s = spec.schedule
    if s is not None:
        if not isinstance(s, ScheduleSpec):
            raise ValueError(f"spec.schedule must be a ScheduleSpec; got {type(s).__name__}")
        for name in ("dwell_time", "dwell_factor", "chatter_bound", "mean_extra_gap"):
            value = getattr(s, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating))):
                raise ValueError(f"schedule.{name} must be a number; got {value!r}")
        for name in ("max_switches", "first_mode"):
            value = getattr(s, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"schedule.{name} must be an integer; got {value!r}")
        if not isinstance(s.require_adt, bool):
            raise ValueError(f"schedule.require_adt must be True or False; got {s.require_adt!r}")
    if s is not None:
        if s.dwell_time is None:
            raise ValueError("schedule needs 'dwell_time' (s) or 'dwell_factor' (multiple of vartheta* of (10))")
        if not (math.isfinite(s.dwell_time) and s.dwell_time > 0):
            raise ValueError(f"schedule.dwell_time must be > 0 (s); got {s.dwell_time}")
        if not s.chatter_bound >= 1:
            raise ValueError(f"schedule.chatter_bound N0 must be >= 1; got {s.chatter_bound}")
        if not (isinstance(s.max_switches, int) and s.max_switches >= 1):
            raise ValueError(f"schedule.max_switches must be an integer >= 1; got {s.max_switches}")
        if s.mean_extra_gap is not None and not s.mean_extra_gap >= 0:
            raise ValueError(f"schedule.mean_extra_gap must be >= 0 (s); got {s.mean_extra_gap}")
        if not 1 <= s.first_mode <= n_sub:
            raise ValueError(f"schedule.first_mode must be a 1-based id in 1..{n_sub}; got {s.first_mode}")
        if n_sub < 2:
            raise ValueError("schedule: random schedules need at least 2 subsystems")
        if s.controller_delay is not None:
            check_dist(s.controller_delay, "schedule.controller_delay (s)", (), nonnegative=True)
        thr = float(adt_threshold_numpy(base.gains).threshold)
        if s.require_adt and not dwell_time_suffices(s.dwell_time, thr):
            raise ValueError(
                f"schedule.dwell_time = {s.dwell_time:.6g} s does not exceed the ADT threshold vartheta* = {thr:.4f} s "
                "of (10) for the base gains, and schedule.require_adt is set (raise dwell_time, or unset require_adt "
                "to study ADT-violating schedules)")
        if s.require_adt and any(p.split(".")[0] == "gains" and p.split(".")[1].split("[")[0] in ("k1", "k2", "q", "kappa_fraction")
                                 for p, _ in spec.params):
            raise ValueError("schedule.require_adt with sampled k1, k2, q or kappa_fraction: vartheta* varies per variant; "
                             "unset require_adt and read the per-variant 'adt_ok' column instead")
    if probe:
        batch = sample_variants(spec, base, jax.random.key(0), jnp.arange(probe))
        try:
            validate(batch, config, batched=True, notes=[])
        except InvalidValues as err:
            if invalid == "refuse":
                raise ValueError(f"sampled variants are invalid: {err}") from None
        except ValueError as err:
            raise ValueError(f"sampled variants are invalid: {err}") from None
    return spec


INVALID_MODES = ("refuse", "drop")
"""What a sweep does with sampled variants that break a rule: refuse the sweep (the default) or drop them
(left out of every statistic, counted as ``n_invalid``, their rows flagged in the ``invalid`` column)."""


def check_variants(spec: SweepSpec, base: Scenario, config: SimConfig, n: int, seed: int, *, invalid: str = "refuse",
                   what: str = "sampled variants", start: int = 0) -> tuple[np.ndarray, list[dict]]:
    """Check every variant start..n-1 (a shard's; default all) that ``seed`` draws from ``spec`` (vectorised,
    :data:`~quadswitch_jax.sweep.sampling.SAMPLE_BLOCK` at a time: one compiled shape for every n, the last block
    padded with copies of the last variant, and bounded memory) against every rule of :func:`quadswitch_jax.validate`,
    before anything runs.

    Args:
        invalid: ``"refuse"``: raise ``ValueError`` when any variant is invalid, naming how many, an example
            index and the rule; ``"drop"``: return them (the sweep leaves them out of its statistics).
        what: how the message names the variants (e.g. the tuner's pools).

    Returns:
        ``(bad, rules)``: the ``(n - start,)`` mask of invalid variants and the rules they break (``rule``, the
        ``message`` of its first offending variant, ``count``, ``example`` index; a variant counts once,
        under the first rule found broken).
    """
    if invalid not in INVALID_MODES:
        raise ValueError(f"invalid must be one of {INVALID_MODES} (--invalid); got {invalid!r}")
    spec = resolve_spec(spec, base)
    bad, rules = np.zeros(n - start, bool), []
    key = jax.random.key(seed)
    for lo in range(start, n, SAMPLE_BLOCK):
        hi = min(lo + SAMPLE_BLOCK, n)
        idx = np.minimum(np.arange(lo, lo + SAMPLE_BLOCK), n - 1).astype(np.int32)  # one compiled shape
        try:
            mask, found = invalid_variants(sample_variants(spec, base, key, jnp.asarray(idx)), config, rows=hi - lo)
        except ValueError as err:  # a rule that holds for every variant (e.g. an option that ignores a sampled group)
            raise ValueError(f"{what} (seed {seed}) are invalid: {err}") from None
        bad[lo - start:hi - start] = mask[: hi - lo]
        for r in found:  # one entry per rule over all blocks: the message up to its values is the rule
            rule = re.split(r": |; got ", r["message"])[0]
            same = next((x for x in rules if x["rule"] == rule), None)
            if same is None:
                rules.append({**r, "example": r["example"] + lo, "rule": rule})
            else:
                same["count"] += r["count"]
    if bad.any() and invalid == "refuse":
        first = int(np.argmax(bad)) + start
        lead = next(r for r in rules if r["example"] == first)
        others = [r for r in rules if r is not lead]
        more = ("; also " + "; ".join(f"{r['count']} (e.g. variant {r['example']}): {r['message']}" for r in others[:2])
                if others else "")
        raise ValueError(
            f"{int(bad.sum())} of {n - start} {what} (seed {seed}) are invalid, e.g. variant {first}: {lead['message']}{more}. "
            "Keep the spec's distributions inside the valid region, or drop them (quadswitch sweep --invalid drop, "
            "run_sweep(..., invalid='drop')): they are then left out of every statistic and counted")
    return bad, rules
