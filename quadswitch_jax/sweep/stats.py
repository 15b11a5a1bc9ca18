"""Summary statistics of a sweep: the Wilson interval of the failure rate, quantiles of every
numeric column over the non-diverged variants (:func:`summarize`, the ``summary.json`` core)."""

from __future__ import annotations

import math

import numpy as np

from quadswitch_jax.sweep.metrics import FLAG_COLUMNS


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n (default 95 %)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


QUANTILES = (0.05, 0.5, 0.95, 0.99)


def summarize(columns: dict) -> dict:
    """n, divergences with a Wilson 95 % interval, and quantiles 5/50/95/99 of every numeric column
    over the non-diverged variants (non-finite values, e.g. an unsettled switch's +inf, are counted
    apart and left out of the quantiles). Rows flagged in an ``invalid`` column (variants dropped by
    ``run_sweep(..., invalid="drop")``) are left out of everything and counted as ``n_invalid``."""
    invalid = columns.get("invalid")
    if invalid is not None:
        keep = ~np.asarray(invalid, bool)
        return {**summarize({k: np.asarray(v)[keep] for k, v in columns.items() if k != "invalid"}),
                "n_invalid": int((~keep).sum())}
    div = np.asarray(columns["diverged"], bool)
    n, k = int(div.size), int(div.sum())
    lo, hi = wilson_interval(k, n)
    stats = {}
    for name, v in columns.items():
        v = np.asarray(v)
        if name in FLAG_COLUMNS or v.dtype == bool:
            continue
        x = v[~div].astype(np.float64)
        fin = x[np.isfinite(x)]
        entry = {"n_finite": int(fin.size), "n_nonfinite": int(x.size - fin.size)}
        if fin.size:
            entry.update({f"q{int(q * 100):02d}": float(np.quantile(fin, q)) for q in QUANTILES})
            entry.update({"mean": float(fin.mean()), "min": float(fin.min()), "max": float(fin.max())})
        stats[name] = entry
    adt_ok = np.asarray(columns.get("adt_ok", np.ones(n, bool)), bool)
    by_adt = {}
    for label, mask in (("adt_ok", adt_ok), ("adt_violated", ~adt_ok)):
        m = int(mask.sum())
        if m:
            kk = int((div & mask).sum())
            by_adt[label] = {"n_variants": m, "n_diverged": kk, "failure_rate": kk / m, "failure_rate_ci95": list(wilson_interval(kk, m))}
    return {"n_variants": n, "n_diverged": k, "failure_rate": k / n if n else 0.0, "failure_rate_ci95": [lo, hi],
            "failure_rate_ci_method": "Wilson score, 95 %", "by_schedule_adt": by_adt, "metrics": stats}

