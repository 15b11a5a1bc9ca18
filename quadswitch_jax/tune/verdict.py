"""The tuner's verdict: a held-out sweep of the mission with the base gains and with the tuned gains on
the same variants, the guards, and the files a user reads (``evaluation.json``, ``evaluation.md``, a figure).

The held-out sweep is literally :func:`quadswitch_jax.sweep.run_sweep` (the spec, seed and config the
user would give ``quadswitch sweep``), touched once, after selection. A guarded metric fails when its
median (q50) or 99 % quantile (q99) with the tuned gains exceeds the base gains' by more than
``tolerance`` (relative) and by more than its absolute floor (:data:`GUARD_FLOORS`: differences below
float32 noise of tiny metrics, e.g. a roll RMS of 2e-5 rad, are not a regression); the failure rate
fails when the tuned gains diverge in more variants than the base gains. A *limit* guard (the
saturation fraction, the peak commanded thrust after the transient) fails when the tuned quantile exceeds
an absolute limit and the base gains' own value, whichever is higher.

Besides the sweep of the options the user tuned with, the verdict by default runs the same held-out
variants under realistic sensing and rotor actuation (:func:`realistic_setup`), where the saturation
limit guards apply, and reports the stability margin of both gains (the analysis' largest stable control
period per payload phase, :mod:`quadswitch_jax.analysis.margin`). :attr:`Verdict.passed` needs all of them.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from quadswitch_jax import outdir
from quadswitch_jax.sweep.metrics import metric_names
from quadswitch_jax.tune import mission

GUARD_FLOORS = mission.GUARD_FLOORS
DEFAULT_GUARDS = mission.DEFAULT_GUARDED
"""Guarded metrics of the verdict (with the failure rate, always guarded): the objective's own."""

REPORTED = metric_names("rms_e_z_m", "max_e_z_m", "rms_e_phi_rad", "rms_e_theta_rad", "rms_e_psi_rad", "max_e_att_rad",
                        "max_thrust_N", "max_thrust_settled_N", "effort_T_N2s", "effort_tau_psi_N2m2s")
"""Metrics in the verdict's table (the guarded ones, height tracking, peak thrust and effort)."""
SATURATION, SETTLED_THRUST = metric_names("saturation_fraction", "max_thrust_settled_N")


def reported_metrics(actuation: str) -> tuple[str, ...]:
    """:data:`REPORTED`, and the saturation fraction where the actuation can saturate (not ``"ideal"``)."""
    return REPORTED if actuation == "ideal" else (*REPORTED, SATURATION)


_SCALE = {"m": (100.0, "cm"), "rad": (math.degrees(1.0), "deg"), "fraction": (100.0, "%")}


def _unit(name: str) -> tuple[float, str]:
    unit = name.rsplit("_", 1)[-1]
    return _SCALE.get(unit, (1.0, unit))


def _quantile(summary: dict, name: str, q: str):
    """A metric's quantile from a sweep summary, or None (no finite live value: the summary omits it)."""
    value = summary["metrics"].get(name, {}).get(q)
    return None if value is None or not math.isfinite(value) else float(value)


def realistic_setup(base, config):
    """(scenario, config) of the realistic verdict, or None where ``config`` is realistic already (noisy
    sensors and rotors): what ``--sensors realistic --actuation rotors`` gives, i.e. the sensor preset
    :func:`~quadswitch_jax.sim.scenarios.realistic_sensors` where the sensors were ideal (noisy sensors keep
    their own parameters) and the scenario's own rotors, mixer and motor lag."""
    if config.sensors == "noisy" and config.actuation == "rotors":
        return None
    if config.sensors == "ideal":
        from quadswitch_jax.sim.scenarios import realistic_sensors

        seed = np.asarray(base.sensor.seed)
        base = dataclasses.replace(base, sensor=realistic_sensors(int(seed) if seed.ndim == 0 else 0))
    return base, dataclasses.replace(config, sensors="noisy", actuation="rotors")


def thrust_limits(rotor_thrust_max: float) -> dict:
    """The limit guard of the peak commanded thrust after the transient: four rotors' worth (q50 and q99);
    the tuner applies it where the actuation is not ``"rotors"`` (there the saturation fraction is the measure)."""
    return {SETTLED_THRUST: {"q50": 4.0 * rotor_thrust_max, "q99": 4.0 * rotor_thrust_max}}


SATURATION_LIMITS = {SATURATION: {"q50": 0.05, "q99": 0.10}}
"""The limit guard of the realistic verdict: at most 5 % of the control steps saturated for the median
variant, 10 % for the 99 % quantile (or the base gains' own, where higher)."""


def guard_check(base_summary: dict, tuned_summary: dict, guards=DEFAULT_GUARDS, tolerance: float = 0.05,
                limits: dict | None = None) -> list[dict]:
    """One row per guard and quantile (and one for the failure rate): values, allowed bound, pass/fail.

    A guard fails when the tuned quantile exceeds :func:`~quadswitch_jax.tune.mission.guard_bound` of the
    base one, or is missing (every tuned variant diverged); with the base quantile missing there is
    nothing to compare against and the failure-rate guard decides.

    Args:
        base_summary, tuned_summary: ``summary.json`` contents of the two sweeps (same variants).
        guards: metric names (sweep columns).
        tolerance: allowed relative rise of q50 and q99 (besides the absolute floors of ``GUARD_FLOORS``).
        limits: ``{metric: {quantile: limit}}`` limit guards: the tuned quantile may reach max(limit, base).
    """
    rows = []
    for name in guards:
        for q in ("q50", "q99"):
            b, t = _quantile(base_summary, name, q), _quantile(tuned_summary, name, q)
            bound = None if b is None else mission.guard_bound(b, tolerance, name)
            ok = b is None or (t is not None and t <= bound)
            rows.append({"metric": name, "quantile": q, "base": b, "tuned": t, "allowed": bound, "pass": bool(ok)})
    for name, by_q in (limits or {}).items():
        for q, limit in by_q.items():
            b, t = _quantile(base_summary, name, q), _quantile(tuned_summary, name, q)
            bound = float(limit) if b is None else max(float(limit), b)
            rows.append({"metric": name, "quantile": q, "base": b, "tuned": t, "allowed": bound,
                         "pass": bool(t is not None and t <= bound), "rule": "limit"})
    nb, nt = base_summary["n_diverged"], tuned_summary["n_diverged"]
    rows.append({"metric": "failure_rate", "quantile": "rate", "base": base_summary["failure_rate"],
                 "tuned": tuned_summary["failure_rate"], "allowed": base_summary["failure_rate"], "pass": bool(nt <= nb)})
    return rows


def relative_change(base: float, tuned: float) -> float | None:
    return None if base in (None, 0) or tuned is None else tuned / base - 1.0


def comparison_rows(base_summary: dict, tuned_summary: dict, metrics=REPORTED) -> list[dict]:
    """q50 / q99 of each metric with both gains and the relative change (None where a value is missing)."""
    rows = []
    for name in metrics:
        if name not in base_summary["metrics"] and name not in tuned_summary["metrics"]:
            continue
        vals = {f"{who}_{q}": _quantile(summ, name, q) for who, summ in (("base", base_summary), ("tuned", tuned_summary))
                for q in ("q50", "q99")}
        rows.append({"metric": name, **vals, **{f"change_{q}": relative_change(vals[f"base_{q}"], vals[f"tuned_{q}"])
                                                for q in ("q50", "q99")}})
    return rows


@dataclasses.dataclass
class Verdict:
    """The held-out evaluation (JSON-ready through :meth:`to_dict`)."""

    n_variants: int
    seed: int
    rows: list
    guards: list
    headline: dict  # the improvement the tuner reports: median RMS e_z
    tolerance: float
    adt: dict
    options: dict = dataclasses.field(default_factory=dict)  # sensors and actuation of the sweeps
    realistic: Verdict | None = None  # the same variants under realistic sensing and rotors
    margin: dict | None = None  # the stability margin (:func:`margin_report`)

    @property
    def guards_hold(self) -> bool:
        """This sweep's guards (not the realistic verdict's, not the margin)."""
        return all(g["pass"] for g in self.guards)

    @property
    def passed(self) -> bool:
        return (self.guards_hold and (self.realistic is None or self.realistic.passed)
                and (self.margin is None or self.margin["holds"]))

    def to_dict(self) -> dict:
        return {"n_variants": self.n_variants, "seed": self.seed, "passed": self.passed, "tolerance": self.tolerance,
                "options": self.options, "guards_hold": self.guards_hold,
                "guard_floors": {k: v for k, v in GUARD_FLOORS.items() if any(g["metric"] == k for g in self.guards)},
                "headline": self.headline, "adt": self.adt, "guards": self.guards, "metrics": self.rows,
                "realistic": None if self.realistic is None else self.realistic.to_dict(), "margin": self.margin}

    def _sweep_line(self, what: str) -> str:
        h = self.headline
        text = (f"{what} ({self.n_variants} variants, seed {self.seed}): median {h['metric']} "
                f"{h['base']:.4g} -> {h['tuned']:.4g} ({100 * h['change']:+.1f} %)" if h["change"] is not None
                else f"{what} ({self.n_variants} variants, seed {self.seed}): median {h['metric']} not available "
                     "(no finite value: every variant of one of the sweeps diverged)")
        if self.guards_hold:
            return text + "; every guard holds"
        failed = sorted({g["metric"] for g in self.guards if not g["pass"]})
        return text + f"; GUARD FAILED: {', '.join(failed)}"

    def last_line(self) -> str:
        """The line a user reads: each verdict and whether it holds."""
        parts = [self._sweep_line("held-out sweep")]
        if self.realistic is not None:
            parts.append(self.realistic._sweep_line("realistic sensing + rotors"))
        if self.margin is not None:
            parts.append(margin_line(self.margin))
        return " | ".join(parts)

    def metrics_table(self) -> list[str]:
        """The markdown lines of the base vs tuned table (q50, q99, relative change)."""
        lines = ["| metric | base q50 | tuned q50 | change | base q99 | tuned q99 | change |", "|---|---|---|---|---|---|---|"]
        for r in self.rows:
            scale, unit = _unit(r["metric"])
            fmt = lambda x: "-" if x is None else f"{x * scale:.4g}"  # noqa: E731
            chg = lambda x: "-" if x is None else f"{100 * x:+.1f} %"  # noqa: E731
            lines.append(f"| {r['metric']} ({unit}) | {fmt(r['base_q50'])} | {fmt(r['tuned_q50'])} | {chg(r['change_q50'])} "
                         f"| {fmt(r['base_q99'])} | {fmt(r['tuned_q99'])} | {chg(r['change_q99'])} |")
        return lines

    def to_markdown(self, title: str | None = None) -> str:
        opts = ", ".join(f"{k} {v}" for k, v in self.options.items())
        lines = [title or f"# Held-out verdict: {self.n_variants} variants (seed {self.seed}), base vs tuned gains", "",
                 self.last_line() if title is None else self._sweep_line("sweep"), ""]
        if opts:
            lines += [f"Options of the sweeps: {opts}.", ""]
        lines += self.metrics_table()
        lines += ["", f"Guards (q50 and q99 may rise by at most {100 * self.tolerance:g} % or their absolute floor; "
                  "a limit guard up to its limit or the base value, whichever is higher; "
                  "no more diverged variants than the base gains):", "",
                  "| guard | quantile | base | tuned | allowed | pass |", "|---|---|---|---|---|---|"]
        num = lambda x: "-" if x is None else f"{x:.4g}"  # noqa: E731
        for g in self.guards:
            lines.append(f"| {g['metric']} | {g['quantile']} | {num(g['base'])} | {num(g['tuned'])} | {num(g['allowed'])} "
                         f"| {'yes' if g['pass'] else 'NO'} |")
        a = self.adt
        if a:
            lines += ["", f"ADT threshold vartheta* (10): base {a['base_s']:.4g} s, tuned {a['tuned_s']:.4g} s; "
                      f"the schedule's ADT {a['schedule_s']:.4g} s ({'respected' if a['respected'] else 'VIOLATED'})."]
        if self.margin is not None:
            m = self.margin
            lines += ["", f"Stability margin (largest stable control period per payload phase, linearised about hover; "
                      f"required >= {m['factor']:g} x dt = {1e3 * m['required_s']:.3g} ms):", "",
                      "| phase | base (ms) | tuned (ms) | holds |", "|---|---|---|---|"]
            for k, tuned in m["tuned_edge_s"].items():
                lines.append(f"| {k} | {1e3 * m['base_edge_s'][k]:.3g} | {1e3 * tuned:.3g} | "
                             f"{'yes' if tuned >= m['required_s'] else 'NO'} |")
        text = "\n".join(lines) + "\n"
        if self.realistic is not None:
            text += "\n" + self.realistic.to_markdown(title="## The same variants under realistic sensing and rotors")
        return text


def margin_report(base_edges: dict, tuned_edges: dict, dt: float, factor: float) -> dict:
    """The verdict's margin record: each phase's largest stable control period with both gains (s) and
    whether every tuned one is at least ``factor`` x dt."""
    required = factor * dt
    key = lambda d: {str(k): float(v) for k, v in d.items()}  # noqa: E731  (JSON keys)
    return {"factor": float(factor), "dt_s": float(dt), "required_s": required, "base_edge_s": key(base_edges),
            "tuned_edge_s": key(tuned_edges), "holds": bool(all(v >= required for v in tuned_edges.values()))}


def margin_line(m: dict) -> str:
    worst = min(m["tuned_edge_s"].values())
    return (f"stability margin: tuned edge {1e3 * worst:.3g} ms (worst phase) "
            f"{'>=' if m['holds'] else 'BELOW'} {m['factor']:g} x dt = {1e3 * m['required_s']:.3g} ms")


def verdict_from_summaries(base_summary: dict, tuned_summary: dict, *, seed: int, guards=DEFAULT_GUARDS,
                           tolerance: float = 0.05, adt: dict | None = None, headline_metric: str = "rms_e_z_m",
                           metrics=REPORTED, limits: dict | None = None, options: dict | None = None) -> Verdict:
    """The verdict of one pair of sweeps (same variants): the table, the guards (``limits``: limit guards,
    :func:`guard_check`) and the headline, median ``headline_metric``."""
    b, t = _quantile(base_summary, headline_metric, "q50"), _quantile(tuned_summary, headline_metric, "q50")
    headline = {"metric": headline_metric, "quantile": "q50", "base": b, "tuned": t, "change": relative_change(b, t)}
    return Verdict(int(base_summary["n_variants"]), seed, comparison_rows(base_summary, tuned_summary, metrics),
                   guard_check(base_summary, tuned_summary, guards, tolerance, limits), headline, tolerance, adt or {},
                   options or {})


def write_verdict(verdict: Verdict, base_columns: dict, tuned_columns: dict, out: Path, plots: bool = True) -> list[Path]:
    """``evaluation.json``, ``evaluation.md`` and (``plots``) ``evaluation.png`` in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "evaluation.json", out / "evaluation.md"]
    outdir.write_json(paths[0], verdict.to_dict())
    outdir.write_text(paths[1], verdict.to_markdown())
    if plots:
        paths.append(_figure(verdict, base_columns, tuned_columns, out / "evaluation.png"))
    return paths


def _figure(verdict: Verdict, base_columns: dict, tuned_columns: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["metric"] for r in verdict.rows if r["metric"] in base_columns][:6]
    fig, axes = plt.subplots(1, len(names), figsize=(3.0 * len(names), 3.2))
    ok_b = ~np.asarray(base_columns["diverged"], bool)
    ok_t = ~np.asarray(tuned_columns["diverged"], bool)
    for ax, name in zip(np.atleast_1d(axes), names):
        scale, unit = _unit(name)
        data = [np.asarray(base_columns[name])[ok_b] * scale, np.asarray(tuned_columns[name])[ok_t] * scale]
        ax.boxplot(data, tick_labels=["base", "tuned"], showfliers=False)
        ax.set_title(f"{name}\n({unit})", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(verdict.last_line(), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _quantiles(x: np.ndarray) -> tuple[float, float]:
    x = x[np.isfinite(x)]
    return (float(np.quantile(x, 0.5)), float(np.quantile(x, 0.99))) if x.size else (math.nan, math.nan)


def validation_guards(metrics: np.ndarray, diverged: np.ndarray, ref: np.ndarray, ref_diverged: np.ndarray,
                      guards, tolerance: float) -> list[str]:
    """Names of the guards the validation pool breaks: the verdict's rule (:func:`~quadswitch_jax.tune.mission.guard_bound`
    on q50 and q99 of the live variants against the base gains' on the same pool; more divergences than the base)."""
    failed = [] if int(diverged.sum()) <= int(ref_diverged.sum()) else ["failure_rate"]
    for g in guards:
        i = mission.OBJECTIVE_METRICS.index(g)
        for t, b in zip(_quantiles(metrics[~diverged, i]), _quantiles(ref[~ref_diverged, i])):
            if math.isfinite(b) and not t <= mission.guard_bound(b, tolerance, g):
                failed.append(g)
                break
    return failed
