"""Shared helpers of the benchmark scripts: machine description, timing with medians."""

from __future__ import annotations

import os
import platform
import statistics
import time

import jax
import numpy as np


def machine() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "numpy": np.__version__,
        "jax_devices": [str(d) for d in jax.devices()],
        "backend": jax.default_backend(),
    }


def time_call(fn, *args, repeats: int = 3) -> dict:
    """Median (and all) wall times of ``fn(*args)`` after ``block_until_ready``; excludes compilation
    when ``fn`` is an already compiled executable."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "runs_s": times}


def emit_json(obj: dict, path: str | None = None) -> None:
    """Print the benchmark's JSON object on stdout and, with ``path`` (``--json``), write it there too."""
    import json
    from pathlib import Path

    text = json.dumps(obj, indent=1)
    print(text)
    if path:
        Path(path).write_text(text)
