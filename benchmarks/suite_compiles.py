"""Where the test suite's time goes: every XLA compile of a run of the suite, by test and by program.

Nearly all of the suite's time is compiling (docs/testing.md). This runs the suite (``pytest -n 2
--dist worksteal`` by default, extra pytest arguments after ``--``) with a fresh compilation cache and a
``sitecustomize`` on ``PYTHONPATH`` that, in every Python process of the run (the workers, the CLI and
benchmark subprocesses, the notebook kernels), logs each compile's duration (``jax.monitoring``) and each
persistent-cache hit or miss, with the test that caused it (``PYTEST_CURRENT_TEST``, inherited by the
subprocesses). It then prints a JSON object and tables: per test, the seconds of XLA compiling that missed the
cache, of cache loads and of tracing and lowering; per program, the compiles that missed. The profiler
imports JAX in every process, so the tests that assert JAX is *not* imported (``tests/test_cli_startup.py``)
fail under it; their time is unaffected.

    python benchmarks/suite_compiles.py --top 30              # the whole suite
    python benchmarks/suite_compiles.py -- tests/test_sweep.py
"""

from __future__ import annotations

import argparse
import collections
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import emit_json, machine  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

SITECUSTOMIZE = r'''
import os
if os.environ.get("SUITE_COMPILES_LOG"):
    import logging, time
    _f = open(os.path.join(os.environ["SUITE_COMPILES_LOG"], f"{os.getpid()}.tsv"), "a", buffering=1)
    def _test():
        return os.environ.get("PYTEST_CURRENT_TEST", "-").split(" ")[0]
    import jax.monitoring
    def _duration(event, seconds, **kw):
        if "/jax/core/compile/" in event:
            _f.write(f"{_test()}\t{event.rsplit('/', 1)[-1]}\t{kw.get('fun_name', '')}\t{seconds:.4f}\n")
    jax.monitoring.register_event_duration_secs_listener(_duration)
    class _Cache(logging.Handler):
        def emit(self, record):
            message = record.getMessage()
            if "Persistent compilation cache hit" in message:
                _f.write(f"{_test()}\thit\t-\t0\n")
            elif "compilation cache miss" in message.lower():
                _f.write(f"{_test()}\tmiss\t-\t0\n")
    _logger = logging.getLogger("jax._src.compiler")
    _logger.setLevel(logging.DEBUG)
    _logger.addHandler(_Cache(level=logging.DEBUG))
'''


def aggregate(lines) -> dict:
    """Per test and per program from the log lines (``test \\t event \\t program \\t seconds``, in each
    process's order): a backend compile right after a cache hit is a load, any other one compiled."""
    tests = collections.defaultdict(lambda: {"compile_s": 0.0, "compiles": 0, "load_s": 0.0, "loads": 0, "trace_lower_s": 0.0})
    programs = collections.defaultdict(lambda: {"compile_s": 0.0, "compiles": 0, "tests": set()})
    last = None
    for line in lines:
        parts = line.rstrip("\n").split("\t")
        if len(parts) != 4:
            continue
        test, event, name, seconds = parts[0], parts[1], parts[2], float(parts[3])
        if event in ("hit", "miss"):
            last = event
            continue
        row = tests[test]
        if event == "backend_compile_duration":
            if last == "hit":
                row["load_s"] += seconds
                row["loads"] += 1
            else:
                row["compile_s"] += seconds
                row["compiles"] += 1
                p = programs[name]
                p["compile_s"] += seconds
                p["compiles"] += 1
                p["tests"].add(test)
            last = None
        elif event in ("jaxpr_trace_duration", "jaxpr_to_mlir_module_duration"):
            row["trace_lower_s"] += seconds
    return {"tests": dict(tests), "programs": {k: {**v, "tests": len(v["tests"])} for k, v in programs.items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--top", type=int, default=25, help="rows of each table (default 25)")
    ap.add_argument("--json", default=None, help="also write the JSON object here")
    ap.add_argument("pytest_args", nargs=argparse.REMAINDER, help="after --: pytest's arguments (default the whole suite)")
    args = ap.parse_args()
    extra = [a for a in args.pytest_args if a != "--"] or ["-q", "-n", "2", "--dist", "worksteal"]
    with tempfile.TemporaryDirectory() as tmp:
        site, log, cache = Path(tmp, "site"), Path(tmp, "log"), Path(tmp, "cache")
        for d in (site, log, cache):
            d.mkdir()
        (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
        env = dict(os.environ, SUITE_COMPILES_LOG=str(log), JAX_COMPILATION_CACHE_DIR=str(cache),
                   PYTHONPATH=os.pathsep.join([str(site)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", *extra], cwd=ROOT, env=env)
        wall = time.perf_counter() - t0
        lines = [line for f in sorted(log.glob("*.tsv")) for line in f.read_text().splitlines()]
    agg = aggregate(lines)
    tests, programs = agg["tests"], agg["programs"]
    total = {k: sum(r[k] for r in tests.values()) for k in ("compile_s", "compiles", "load_s", "loads", "trace_lower_s")}
    out = {"machine": machine(), "pytest_args": extra, "pytest_exit_status": proc.returncode, "wall_s": wall,
           "total": total, "tests": tests, "programs": programs}
    emit_json(out, args.json)
    print(f"\nsuite wall {wall:.0f} s (pytest exit {proc.returncode}); over all processes: {total['compile_s']:.0f} s compiling "
          f"({total['compiles']} programs), {total['load_s']:.0f} s loading ({total['loads']}), "
          f"{total['trace_lower_s']:.0f} s tracing and lowering", file=sys.stderr)
    print("| compile s | compiles | load s | trace+lower s | test |\n|---|---|---|---|---|", file=sys.stderr)
    for name, r in sorted(tests.items(), key=lambda kv: -(kv[1]["compile_s"] + kv[1]["trace_lower_s"]))[:args.top]:
        print(f"| {r['compile_s']:.1f} | {r['compiles']} | {r['load_s']:.1f} | {r['trace_lower_s']:.1f} | {name} |", file=sys.stderr)
    print("\n| compile s | compiles | tests | program |\n|---|---|---|---|", file=sys.stderr)
    for name, r in sorted(programs.items(), key=lambda kv: -kv[1]["compile_s"])[:args.top]:
        print(f"| {r['compile_s']:.1f} | {r['compiles']} | {r['tests']} | {name} |", file=sys.stderr)


if __name__ == "__main__":
    main()
