"""Side-by-side comparison of sweeps of several controllers (``quadswitch sweep --controller a,b,...``).

A table of failure rates (Wilson 95 % interval) and quantiles of the error metrics per controller,
from each sweep's ``summary.json``; as Markdown for the terminal and README, and JSON.
"""

from __future__ import annotations

import math

from quadswitch_jax.sweep.metrics import METRIC_COLUMNS

_LABELS = {name: label for name, _, label in METRIC_COLUMNS}

# the sweep columns in the table, in its order: (column, scale, unit shown)
_SHOWN = (
    ("rms_e_z_m", 100.0, "cm"),
    ("max_e_z_m", 100.0, "cm"),
    ("rms_e_phi_rad", math.degrees(1.0), "deg"),
    ("max_e_att_rad", math.degrees(1.0), "deg"),
    ("switch_peak_e_z_m", 100.0, "cm"),
    ("switch_peak_e_att_rad", math.degrees(1.0), "deg"),
    ("max_lateral_m", 1.0, "m"),
)

COLUMNS = tuple((column, _LABELS[column], scale, unit) for column, scale, unit in _SHOWN)
"""(column of the sweep, header, scale, unit): the header is the column's label in
:data:`quadswitch_jax.sweep.metrics.METRIC_COLUMNS`."""


def row_key(column: str, unit: str, quantile: str) -> str:
    """The key of a scaled metric in a row: the sweep column with its unit replaced by the shown one
    (``rms_e_z_m`` in cm -> ``rms_e_z_cm_q50``), so that comparison.json says what its numbers are."""
    return f"{column.rsplit('_', 1)[0]}_{unit}_{quantile}"


def comparison_rows(summaries: dict, quantiles=("q50", "q99")) -> list[dict]:
    """One row per controller: n, failures, failure rate and CI, and the chosen quantiles of :data:`COLUMNS`
    in the units of the table (cm, deg, m; see :func:`row_key`)."""
    rows = []
    for name, s in summaries.items():
        row = {"controller": name, "n_variants": s["n_variants"], "n_diverged": s["n_diverged"],
               "failure_rate": s["failure_rate"], "failure_rate_ci95": list(s["failure_rate_ci95"])}
        for col, _, scale, unit in COLUMNS:
            stats = s["metrics"].get(col, {})
            for q in quantiles:
                value = stats.get(q)
                row[row_key(col, unit, q)] = None if value is None else value * scale
        rows.append(row)
    return rows


def markdown_table(rows: list[dict], quantiles=("q50", "q99")) -> str:
    """The rows as a Markdown table (metrics as 'median / 99 %' over the non-diverged variants)."""
    head = ["controller", "diverged (95 % CI)"] + [f"{h} ({u})" for _, h, _, u in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lo, hi = r["failure_rate_ci95"]
        cells = [r["controller"], f"{r['n_diverged']}/{r['n_variants']} ({100 * lo:.2f}-{100 * hi:.2f} %)"]
        for col, _, _, unit in COLUMNS:
            vals = [r.get(row_key(col, unit, q)) for q in quantiles]
            cells.append(" / ".join("-" if v is None else f"{v:.3g}" for v in vals))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + f"\n\nmetrics: {' / '.join(quantiles)} quantiles over the non-diverged variants\n"
