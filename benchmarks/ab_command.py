"""Interleaved A/B wall time of a whole ``quadswitch`` command: this working tree or ``--candidate REF`` (A) against a git revision (B).

What a user feels is the command's wall time, imports, checks, warnings, compiles and writes included; this
times exactly that. B is exported from git (``--baseline REF``) as ``ab.py`` does; each run is a fresh
process ``python -m quadswitch_jax <command...>`` with that tree first on ``PYTHONPATH``, in the order
A B B A A B ... (``--rounds``), so that a drift of the machine falls on both sides. ``{out}`` in the command
is replaced by a fresh output directory per run.

``--cache`` says what each process finds of compiled programs:

* ``cold`` (default): none (``QUADSWITCH_COMPILE_CACHE=off``, ``JAX_COMPILATION_CACHE_DIR`` unset): every
  program compiled, as on a fresh machine;
* ``warm``: each side's *default* behaviour after one untimed run of the same command: A's CLI keeps its
  programs in its cache directory (``$XDG_CACHE_HOME/quadswitch_jax``, a temporary one here); a revision
  without that cache compiles again, which is what its users got.

Where a run writes ``{out}/summary.json`` (a sweep), its ``variants_per_s``, ``compile_time_s`` and
``wall_time_s`` (the sweep's own, inside the command) are recorded per run as well, with their medians.

Prints a JSON object (every run's wall time, the medians, the ratio of medians and the median of the
per-round ratios B/A, i.e. the speed-up) and a table::

    python benchmarks/ab_command.py --baseline 0ef2edb --rounds 5 -- --help
    python benchmarks/ab_command.py --baseline 0ef2edb --cache warm -- simulate --no-plots --out {out}
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit_json, machine  # noqa: E402
from ab import ROOT, export  # noqa: E402


SUMMARY_KEYS = ("variants_per_s", "compile_time_s", "wall_time_s")


def run_once(tree: Path, command: list[str], work: Path, env: dict, tag: str) -> tuple[float, dict]:
    """Wall seconds of one fresh process running ``command`` from ``tree`` (exit status 0 required), and
    :data:`SUMMARY_KEYS` of the ``summary.json`` it wrote in ``{out}``, if any."""
    out = work / f"out-{tag}"
    argv = [a.replace("{out}", str(out)) for a in command]
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "quadswitch_jax", *argv], cwd=work, env=env, capture_output=True,
                          text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"`quadswitch {' '.join(argv)}` failed from {tree} (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    summary = out / "summary.json"
    fields = {}
    if summary.is_file():
        recorded = json.loads(summary.read_text())
        fields = {k: recorded[k] for k in SUMMARY_KEYS if isinstance(recorded.get(k), (int, float))}
    return wall, fields


def side_env(tree: Path, cache: str, cache_home: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "JAX_ENABLE_X64",
                                                           "QUADSWITCH_COMPILE_CACHE", "XLA_FLAGS")}
    env["PYTHONPATH"] = str(tree)
    if cache == "cold":
        env["QUADSWITCH_COMPILE_CACHE"] = "off"
    else:
        env["XDG_CACHE_HOME"] = str(cache_home)
    return env


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="main", help="git revision B (default main)")
    ap.add_argument("--candidate", default=None, help="git revision A (default: this working tree as it is)")
    ap.add_argument("--rounds", type=int, default=5, help="runs per side, alternated (default 5)")
    ap.add_argument("--cache", choices=("cold", "warm"), default="cold", help="compiled programs each run finds")
    ap.add_argument("--json", help="also write the JSON object here")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="the quadswitch command, after --")
    args = ap.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        ap.error("give the command after --, e.g. -- simulate --no-plots --out {out}")
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "a").mkdir()
        trees = {"A": ROOT if args.candidate is None else export(args.candidate, d / "a"),
                 "B": export(args.baseline, d)}
        envs = {s: side_env(t, args.cache, d / f"cache-{s}") for s, t in trees.items()}
        for s in trees:
            (d / s).mkdir()
            where = subprocess.run([sys.executable, "-c", "import quadswitch_jax; print(quadswitch_jax.__file__)"],
                                   cwd=d / s, env=envs[s], capture_output=True, text=True).stdout.strip()
            if not where or not Path(where).resolve().is_relative_to(trees[s].resolve()):
                raise SystemExit(f"side {s} imports the package from {where!r}, not from {trees[s]}")
            if args.cache == "warm":
                run_once(trees[s], command, d / s, envs[s], "warmup")
        walls, fields = {"A": [], "B": []}, {"A": [], "B": []}
        order = [("A", "B") if r % 2 == 0 else ("B", "A") for r in range(args.rounds)]
        for r, pair in enumerate(order):
            for s in pair:
                wall, got = run_once(trees[s], command, d / s, envs[s], f"{r}")
                walls[s].append(wall)
                fields[s].append(got)
                print(f"round {r + 1}/{args.rounds} {s}: {walls[s][-1]:.2f} s", file=sys.stderr)
    med = {s: statistics.median(w) for s, w in walls.items()}
    out = {"machine": machine(), "command": command, "baseline": args.baseline,
           "candidate": args.candidate or "working tree", "cache": args.cache,
           "rounds": args.rounds, "order": order, "wall_s": walls, "median_wall_s": med,
           "speedup_ratio_of_medians": med["B"] / med["A"],
           "speedup_median_of_round_ratios": statistics.median(b / a for a, b in zip(walls["A"], walls["B"]))}
    if any(fields["A"]) or any(fields["B"]):
        out["summary_fields"] = fields
        out["summary_medians"] = {s: {k: statistics.median(f[k] for f in fields[s] if k in f)
                                      for k in SUMMARY_KEYS if any(k in f for f in fields[s])} for s in fields}
    emit_json(out, args.json)
    print(f"\n`quadswitch {' '.join(command)}`, cache {args.cache}, {args.rounds} rounds\n"
          f"| side | median wall |\n|---|---|\n| A ({out['candidate']}) | {med['A']:.2f} s |\n"
          f"| B ({args.baseline}) | {med['B']:.2f} s |\n"
          f"speed-up B/A: {out['speedup_ratio_of_medians']:.2f}x (ratio of medians), "
          f"{out['speedup_median_of_round_ratios']:.2f}x (median of round ratios)", file=sys.stderr)
    for s, m in out.get("summary_medians", {}).items():
        print(f"{s}: the sweep's own medians " + ", ".join(f"{k} {v:.3g}" for k, v in m.items()), file=sys.stderr)
    return out


if __name__ == "__main__":
    main()
