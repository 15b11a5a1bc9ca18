"""The tuner's checkpoint file (one atomic ``.npz`` with its metadata) and the dt vs dt/2 re-check of
chosen gains (:mod:`quadswitch_jax.tune.loop` uses both)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from quadswitch_jax import outdir
from quadswitch_jax.sim.params import Scenario, SimConfig
from quadswitch_jax.sim.rollout import rollout_batch


def save_checkpoint(path: Path, trees: dict, meta: dict) -> None:
    """One atomic checkpoint file: the trees' leaves and the metadata (JSON) together in one ``.npz``,
    written to a temporary file and renamed (a kill leaves the old or the new checkpoint, never a mix);
    the ``.json`` beside it is a readable copy of the metadata."""
    arrays = {"meta": np.asarray(json.dumps(meta))}
    for name, tree in trees.items():
        for i, leaf in enumerate(jax.tree.leaves(tree)):
            arrays[f"{name}/{i}"] = np.asarray(jax.device_get(leaf))
    with outdir.atomic_path(path) as tmp:
        np.savez(tmp, **arrays)
    outdir.write_json(path.with_suffix(".json"), meta)


def load_checkpoint(path: Path, templates: dict) -> tuple[dict, dict]:
    """The trees and metadata of a checkpoint; ``ValueError`` naming the file when it is unreadable or
    does not fit the templates (another run's, truncated, corrupted)."""
    try:
        with np.load(path) as data:
            meta = json.loads(str(data["meta"]))
            out = {}
            for name, template in templates.items():
                leaves, treedef = jax.tree.flatten(template)
                new = []
                for i, t in enumerate(leaves):
                    value = data[f"{name}/{i}"]
                    if value.shape != np.shape(t):
                        raise ValueError(f"{name}/{i} has shape {value.shape}, expected {np.shape(t)}")
                    new.append(jnp.asarray(value, dtype=jnp.asarray(t).dtype))
                out[name] = jax.tree.unflatten(treedef, new)
    except (OSError, KeyError, ValueError, EOFError) as err:
        raise ValueError(f"cannot resume from {path}: not a checkpoint of this tuning run ({err})") from None
    except Exception as err:  # zipfile.BadZipFile and other corruptions
        raise ValueError(f"cannot resume from {path}: the file is corrupted ({type(err).__name__}: {err})") from None
    return out, meta


CHECKPOINT_NAME = "checkpoint.npz"


class StepCheck(NamedTuple):
    """Re-check of gains at dt against dt/2 (issue item 5)."""

    stable: bool  # no variant diverged at dt nor at dt/2
    accurate: bool  # max |e(dt) - e(dt/2)| <= atol + rtol max |e|
    max_error_difference: float
    max_abs_error: float
    diverged_dt: int
    diverged_half_dt: int


def step_size_check(variants: Scenario, base: Scenario, config: SimConfig,
                    rtol: float = 1e-2, atol: float = 1e-4) -> StepCheck:
    """Run ``variants`` (with the gains to check) at ``config.dt`` and at dt/2 (same save instants) and compare."""
    runs = []
    for k in (1, 2):
        cfg = dataclasses.replace(config, dt=config.dt / k, save_every=config.save_every * k, checkpoint=False)
        runs.append(jax.jit(lambda s, c=cfg: rollout_batch(s, c, base))(variants))
    e1, e2 = (np.asarray(r.trajectory.error) for r in runs)
    d1, d2 = (int(np.sum(np.asarray(r.metrics.diverged))) for r in runs)
    n = min(e1.shape[1], e2.shape[1])
    diff = float(np.max(np.abs(e1[:, :n] - e2[:, :n])))
    scale = float(np.max(np.abs(e2[:, :n])))
    stable = d1 == 0 and d2 == 0 and np.all(np.isfinite(e1)) and np.all(np.isfinite(e2))
    return StepCheck(bool(stable), bool(stable and diff <= atol + rtol * scale), diff, scale, d1, d2)
