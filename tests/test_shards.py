"""Sweeps beyond one process: shards, their merge, a 2-process ``jax.distributed`` sweep on 127.0.0.1, and
rows at the default block width moved to other lanes, block-mates, shards and devices.

The reference is always the same sweep run whole in one process: merged shards must give its rows
bit for bit (a variant's row depends only on its index, the seed and the block width). The command-line
runs are float64 (``--x64``) and run in this process where the process boundary is not what is tested,
so that they use the compiled block executable of the in-process sweep of the same configuration; the
``jax.distributed`` runs (two processes, one of them on two forced host devices) start new interpreters
and read that executable from the persistent compilation cache.
"""

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax import sweep as sw
from quadswitch_jax.sweep import blocks, runner
from tests.test_cli_io import cli_run

ROOT = Path(__file__).resolve().parent.parent
N, SEED, WIDTH = 10, 4, 4
CONFIG = qs.paper_config(t_final=0.5, metrics_start=0.1)
SPEC = sw.spec_from_dict(sw.DEFAULT_SPEC)


def _same_rows(a, b):
    assert list(a.columns) == list(b.columns) and list(a.arrays) == list(b.arrays)
    for k in a.columns:
        np.testing.assert_array_equal(a.columns[k], b.columns[k], err_msg=k)
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)


@pytest.fixture(scope="module")
def whole():
    return sw.run_sweep(SPEC, N, SEED, CONFIG, progress=False, block_width=WIDTH)


@pytest.fixture(scope="module")
def shard_dirs(tmp_path_factory):
    d = tmp_path_factory.mktemp("shards")
    # three shards of unequal sizes (3, 3, 4), each with its own chunk size
    for i, chunk in zip(range(3), (4, 8, 4)):
        sw.run_sweep(SPEC, N, SEED, CONFIG, out=d / f"s{i}", progress=False, block_width=WIDTH, shard=(i, 3), chunk_size=chunk)
    return d


def test_shard_ranges_partition_the_variants():
    for n in (1, 7, 10, 1000):
        for m in range(1, min(n, 9) + 1):
            ranges = [sw.shard_range(n, i, m) for i in range(m)]
            assert ranges[0][0] == 0 and ranges[-1][1] == n
            assert all(a[1] == b[0] for a, b in zip(ranges, ranges[1:]))  # contiguous, disjoint
            sizes = [hi - lo for lo, hi in ranges]
            assert max(sizes) - min(sizes) <= 1 and min(sizes) >= 1


def test_a_shard_holds_the_whole_sweeps_rows(whole):
    res = sw.run_sweep(SPEC, N, SEED, CONFIG, progress=False, block_width=WIDTH, shard=(1, 3))
    lo, hi = sw.shard_range(N, 1, 3)
    assert res.summary["shard"] == {"index": 1, "count": 3, "start": lo, "stop": hi} and res.summary["n_variants"] == hi - lo
    for k in whole.columns:
        np.testing.assert_array_equal(res.columns[k], whole.columns[k][lo:hi], err_msg=k)


def test_merged_shards_equal_the_whole_sweep(whole, shard_dirs):
    merged, manifest = sw.merge_shards([shard_dirs / "s2", shard_dirs / "s0", shard_dirs / "s1"])  # any order
    _same_rows(merged, whole)
    assert merged.summary["metrics"] == whole.summary["metrics"]
    for k in ("n_variants", "n_diverged", "failure_rate", "failure_rate_ci95"):
        assert merged.summary[k] == whole.summary[k], k
    assert merged.summary["n_shards"] == 3 and manifest["shard"] is None and manifest["n_variants"] == N
    again, _ = sw.merge_shards([shard_dirs])  # a directory holding the shards
    _same_rows(again, whole)


def test_merge_refuses_missing_duplicate_foreign_and_unfinished_shards(tmp_path, shard_dirs):
    with pytest.raises(ValueError, match=r"1 of 3 shards missing \(index 1\)"):
        sw.merge_shards([shard_dirs / "s0", shard_dirs / "s2"])
    with pytest.raises(ValueError, match="shard 0/3 is given twice"):
        sw.merge_shards([shard_dirs / "s0", shard_dirs / "s0", shard_dirs / "s1", shard_dirs / "s2"])
    foreign = tmp_path / "foreign"
    sw.run_sweep(SPEC, N, SEED + 1, CONFIG, out=foreign, progress=False, block_width=WIDTH, shard=(1, 3))
    with pytest.raises(ValueError, match=r"foreign is not a shard of the same sweep .*they differ in: seed\)"):
        sw.merge_shards([shard_dirs / "s0", foreign, shard_dirs / "s2"])
    other_count = tmp_path / "count"
    sw.run_sweep(SPEC, N, SEED, CONFIG, out=other_count, progress=False, block_width=WIDTH, shard=(1, 2))
    with pytest.raises(ValueError, match=r"they differ in: shard count\)"):
        sw.merge_shards([shard_dirs / "s0", other_count])
    whole_dir = tmp_path / "whole"
    sw.run_sweep(SPEC, N, SEED, CONFIG, out=whole_dir, progress=False, block_width=WIDTH)
    with pytest.raises(ValueError, match="a whole sweep, not a shard"):
        sw.merge_shards([whole_dir])
    # an unfinished shard (its process was killed before its last chunk) and a corrupted chunk
    import shutil

    cut = tmp_path / "cut"
    shutil.copytree(shard_dirs / "s2", cut)
    (cut / "chunks" / "chunk_000000.npz").unlink()
    with pytest.raises(ValueError, match=r"unfinished \(chunk 0, variants 6-9, missing\); rerun its job with --resume"):
        sw.merge_shards([shard_dirs / "s0", shard_dirs / "s1", cut])
    bad = tmp_path / "bad"
    shutil.copytree(shard_dirs / "s2", bad)
    chunk = bad / "chunks" / "chunk_000000.npz"
    chunk.write_bytes(chunk.read_bytes()[:-100])
    with pytest.raises(ValueError, match=r"cannot merge .*chunk_000000.npz.*rerun that shard's job with --resume"):
        sw.merge_shards([shard_dirs / "s0", shard_dirs / "s1", bad])
    mixed = tmp_path / "mixed"  # the same shard run with --invalid drop: its statistics would not be the sweep's
    sw.run_sweep(SPEC, N, SEED, CONFIG, out=mixed, progress=False, block_width=WIDTH, shard=(1, 3), invalid="drop")
    with pytest.raises(ValueError, match=r"they differ in: invalid\)"):
        sw.merge_shards([shard_dirs / "s0", mixed, shard_dirs / "s2"])


def test_dropped_variants_merge_as_in_the_whole_sweep(tmp_path):
    # a roll beyond pi/2 breaks (9e): about 13 % of these variants are invalid, in every shard
    spec = sw.spec_from_dict({"params": {"initial.euler[0]": {"dist": "uniform", "low": 0.0, "high": 1.8}}})
    n = 12
    whole = sw.run_sweep(spec, n, 0, CONFIG, progress=False, block_width=WIDTH, invalid="drop")
    assert 0 < whole.summary["invalid_variants"]["n_invalid"] < n
    for i in range(2):
        part = sw.run_sweep(spec, n, 0, CONFIG, out=tmp_path / f"d{i}", progress=False, block_width=WIDTH, shard=(i, 2),
                            invalid="drop")
        lo, hi = sw.shard_range(n, i, 2)
        np.testing.assert_array_equal(part.columns["invalid"], whole.columns["invalid"][lo:hi])
        examples = [v for v in whole.summary["invalid_variants"]["examples"] if lo <= v < hi]
        assert part.summary["invalid_variants"]["examples"] == examples  # the sweep's indices, not the shard's rows
    merged, _ = sw.merge_shards([tmp_path / "d1", tmp_path / "d0"])
    _same_rows(merged, whole)
    assert merged.summary["metrics"] == whole.summary["metrics"]
    assert merged.summary["invalid_variants"] == whole.summary["invalid_variants"]


def test_run_distributed_in_one_process_is_the_whole_sweep(tmp_path, whole):
    result = sw.run_distributed(SPEC, N, SEED, CONFIG, out=tmp_path / "one", progress=False, block_width=WIDTH)
    _same_rows(result, whole)
    assert result.summary["n_shards"] == 1 and (sw.shard_dir(tmp_path / "one", 0, 1) / sw.MANIFEST).exists()
    for key in ("steps", "settle_band", "adt_threshold_base_s", "block_width", "transient_window_s"):
        assert result.summary[key] == whole.summary[key], key


def test_csv_values_read_back_exactly_in_both_precisions(tmp_path):
    from quadswitch_jax.sweep.files import _write_csv_rows

    rng = np.random.default_rng(1)
    cols = [np.arange(5), rng.standard_normal(5), rng.standard_normal(5).astype(np.float32),
            np.array([np.nan, np.inf, -np.inf, 1e-300, 5e-324]), np.array([1e38, -3.4e38, np.nan, 1e-45, 0.1], np.float32),
            np.array([True, False, True, True, False]), np.array([0, -1, 7, 2**31 - 1, 3], np.int32)]
    path = tmp_path / "t.csv"
    with open(path, "w") as f:
        _write_csv_rows(f, cols)
    rows = [r.split(",") for r in path.read_text().splitlines()]
    assert len(rows) == 5
    for j, c in enumerate(cols):
        np.testing.assert_array_equal(np.array([float(r[j]) for r in rows]).astype(c.dtype), c, err_msg=str(j))


@pytest.mark.parametrize("shard, message", [((3, 3), "0 <= index < count"), ((0, 0), "0 <= index < count"),
                                            ((-1, 2), "0 <= index < count"), ((0, 11), "exceeds the number of variants"),
                                            ("0/2", "must be \\(index, count\\)"), ((True, 2), "integers")])
def test_bad_shards_are_refused_before_anything_runs(tmp_path, shard, message):
    with pytest.raises(ValueError, match=message):
        sw.run_sweep(SPEC, N, SEED, CONFIG, out=tmp_path / "x", progress=False, shard=shard)
    assert not (tmp_path / "x").exists()


# Rows at the default block width (512 on CPU, batch-last): a variant moved to another lane, among other
# block-mates, into another shard, into a block of another width or onto another device keeps its row bit for
# bit. 1200 variants run whole on one device are blocks 0-511, 512-1023, 1024-1199 (the last padded with copies
# of 1199); the shards, the permuted block and the distributed run (one process on two devices) below put
# variants in other lanes, among other block-mates and on device 1. The command line's runs share this sweep's
# compiled executable.
WIDE_N = 1200
DEFAULT_WIDTH = sw.BLOCK_WIDTH["cpu"]


def _rows_match(got, ref, index):
    """Every column and per-switch array in ``got`` (a dict, or a ``SweepResult``) equals rows ``index`` of the
    ``SweepResult`` ``ref``, bit for bit."""
    got = {**got.columns, **got.arrays} if isinstance(got, sw.SweepResult) else got
    want = {**ref.columns, **ref.arrays}
    assert sorted(got) == sorted(want)
    for k in want:
        np.testing.assert_array_equal(got[k], want[k][index], err_msg=k)


@pytest.fixture(scope="module")
def wide():
    """The 1200-variant sweep whole on one device at the platform's default width and chunk (one block a chunk)."""
    res = sw.run_sweep(SPEC, WIDE_N, SEED, CONFIG, progress=False)
    assert (res.summary["block_width"], res.summary["block_width_source"]) == (DEFAULT_WIDTH, "platform default")
    assert DEFAULT_WIDTH == 512 and res.summary["chunk_size"] == 512 and res.summary["chunk_size_requested"] is None
    return res


def test_rows_at_the_default_width_do_not_depend_on_lane_block_mates_or_shard(wide):
    """Three shards of 400 (variant 400 moves from lane 400 of block 0 to lane 0, variant 800 from lane 288 of
    block 1 to lane 0, all among other block-mates, the last block of each shard padded), with chunk sizes 1,
    37 and 640 rounded up to multiples of the width, the last shard in blocks of 128 (batch-last rows do not
    depend on the block width); and a block of 512 variants in random order from all 1200 through the sweep's
    own compiled executable: every row bit-identical to the whole sweep's."""
    for i, chunk, width in zip(range(3), (1, 37, 640), (None, None, 128)):
        res = sw.run_sweep(SPEC, WIDE_N, SEED, CONFIG, progress=False, shard=(i, 3), chunk_size=chunk, block_width=width)
        width = width or DEFAULT_WIDTH
        assert res.summary["block_width"] == width and res.summary["chunk_size_requested"] == chunk
        assert res.summary["chunk_size"] == -(-chunk // width) * width
        lo, hi = sw.shard_range(WIDE_N, i, 3)
        assert (lo, hi) == (400 * i, 400 * (i + 1))
        _rows_match(res, wide, slice(lo, hi))
    base = qs.paper_scenario()
    compiled = len(blocks.EXECUTABLES)
    exe = blocks.executable(sw.resolve_spec(SPEC, base), runner.sweep_config(CONFIG), base, DEFAULT_WIDTH,
                             jax.local_devices())
    assert len(blocks.EXECUTABLES) == compiled  # the sweep's own executable, not a new one
    index = np.random.default_rng(0).permutation(WIDE_N)[:DEFAULT_WIDTH].astype(np.int32)
    assert np.mean(index % DEFAULT_WIDTH != np.arange(DEFAULT_WIDTH)) > 0.9  # nearly every variant in another lane
    rows = jax.tree.map(np.asarray, exe(base, jax.random.key(SEED), index))
    _rows_match({**rows["columns"], **rows["arrays"]}, wide, index)


def _env():
    env = dict(os.environ)
    env.pop("JAX_ENABLE_X64", None)
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache"))
    return env


# the command line: float64 (--x64), the default block width, the configuration of `wide`
SWEEP_ARGS = ["sweep", "--n", str(WIDE_N), "--seed", str(SEED), "--t-final", "0.5", "--transient", "0.1",
              "--no-progress", "--worst", "1", "--x64"]
SWEEP = [sys.executable, "-m", "quadswitch_jax", *SWEEP_ARGS]


@pytest.fixture(scope="module")
def cli_whole(tmp_path_factory, wide):
    """The sweep run whole by the command line (one process, one device, float64, chunks of 64 rounded up to
    512): the reference of the CLI tests. Its rows are those of ``run_sweep`` (the same executable) bit for bit."""
    out = tmp_path_factory.mktemp("cli") / "whole"
    code, stdout, err = cli_run(*SWEEP_ARGS, "--host-devices", "1", "--chunk-size", "64", "--out", str(out))
    assert code == 0, err[-2000:]
    assert "--chunk-size 64 rounded up to a multiple of block width 512" in stdout
    s = json.loads((out / "summary.json").read_text())
    assert (s["chunk_size_requested"], s["chunk_size"], s["block_width"], len(s["devices"])) == (64, 512, 512, 1)
    z = sw.load_metrics(out)
    np.testing.assert_array_equal(z.pop("variant"), np.arange(WIDE_N))
    _rows_match(z, wide, slice(None))
    return out


def test_cli_shards_and_merge_write_what_one_run_writes(tmp_path, cli_whole):
    for i in range(2):
        code, _, err = cli_run(*SWEEP_ARGS, "--host-devices", "1", "--shard", f"{i}/2", "--out", str(tmp_path / f"s{i}"),
                                 "--no-plots")
        assert code == 0, err[-2000:]
    merge = ["merge", str(tmp_path / "s1"), str(tmp_path / "s0"), "--out", str(tmp_path / "merged"), "--worst", "1"]
    code, out, err = cli_run(*merge)
    assert code == 0, err[-2000:]
    assert f"merged 2 shards: {WIDE_N} variants" in out
    assert (tmp_path / "merged" / "metrics.csv").read_bytes() == (cli_whole / "metrics.csv").read_bytes()
    a, b = (json.loads((d / "summary.json").read_text()) for d in (tmp_path / "merged", cli_whole))
    assert a["metrics"] == b["metrics"] and a["worst_variants"] == b["worst_variants"]
    assert (tmp_path / "merged" / f"worst_1_variant{a['worst_variants'][0]}_errors.png").exists()
    # a shard's own table keeps the sweep's variant indices
    first = (tmp_path / "s1" / "metrics.csv").read_text().splitlines()[1].split(",")[0]
    assert int(first) == sw.shard_range(WIDE_N, 1, 2)[0]
    code, _, err = cli_run(*merge)  # --out now holds a merge
    assert code == 2 and "is not empty" in err
    into_shard = merge[:-4] + ["--out", str(tmp_path / "s0"), "--overwrite"]
    code, _, err = cli_run(*into_shard)
    assert code == 2 and "holds a sweep or a shard of its own" in err
    code, _, err = cli_run(*SWEEP_ARGS, "--shard", "2/2", "--out", str(tmp_path / "no"))
    assert code == 2 and "--shard" in err and "0 <= I < M" in err and not (tmp_path / "no").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _distributed(out, resume=False, timeout=300):
    """Two processes of one sweep on 127.0.0.1 (gloo, short timeouts, no figures): process 0 on two forced host
    devices, process 1 on one."""
    port, env = _free_port(), _env()
    cmd = SWEEP + ["--out", str(out), "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                   "--init-timeout", "60", "--heartbeat-timeout", "10", "--no-plots"] + (["--resume"] if resume else [])
    procs = [subprocess.Popen(cmd + ["--process-id", str(i), "--host-devices", str(2 - i)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for i in range(2)]
    outs = [p.communicate(timeout=timeout) for p in procs]
    for p, (o, e) in zip(procs, outs):
        assert p.returncode == 0, e[-3000:]
    return outs


def test_two_process_distributed_sweep_equals_one_process(tmp_path, cli_whole):
    """jax.distributed, 2 processes at the default width: process 0 on two forced host devices runs shard 0 as one
    chunk of two blocks (variants 0-511 on its device 0, 512-599 on its device 1); process 1 on one device runs
    shard 1 from variant 600 (lane 0 of its first block; lane 88 of block 1 in the one-process sweep) in chunks of 512;
    merged by process 0: the rows and metrics.csv of the one-process sweep bit for bit. Then a process killed
    before its last chunk: the job rerun with --resume recomputes that chunk only."""
    out = tmp_path / "dist"
    outs = _distributed(out)
    assert "merged 2 shards" in outs[0][0] and "merged" not in outs[1][0]  # process 0 merges
    z, one = sw.load_metrics(out), sw.load_metrics(cli_whole)
    assert sorted(z) == sorted(one)
    for k in one:
        np.testing.assert_array_equal(z[k], one[k], err_msg=k)
    assert (out / "metrics.csv").read_bytes() == (cli_whole / "metrics.csv").read_bytes()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_shards"] == 2 and summary["n_variants"] == WIDE_N
    shards = [json.loads((sw.shard_dir(out, i, 2) / "summary.json").read_text()) for i in range(2)]
    for s, (devices, chunk, chunks, start) in zip(shards, ((2, 1024, 1, 0), (1, 512, 2, 600))):
        assert (len(s["devices"]), s["chunk_size"], s["n_chunks"], s["shard"]["start"]) == (devices, chunk, chunks, start), s
        assert s["block_width"] == DEFAULT_WIDTH
    assert not set(shards[0]["devices"]) & set(shards[1]["devices"])  # each process its own devices
    shard1 = sw.shard_dir(out, 1, 2)
    (shard1 / "chunks" / "chunk_000001.npz").unlink()  # shard 1 holds variants 600-1199: chunks of 512 and 88
    before = (out / "metrics.csv").read_bytes()
    _distributed(out, resume=True)
    assert (out / "metrics.csv").read_bytes() == before
    runs = [json.loads((sw.shard_dir(out, i, 2) / "summary.json").read_text()) for i in range(2)]
    assert [(r["variants_run"], r["variants_resumed"]) for r in runs] == [(0, 600), (88, 512)]
    merged = json.loads((out / "summary.json").read_text())
    assert (merged["variants_run"], merged["variants_resumed"]) == (88, 1112)


def test_a_distributed_sweep_without_its_peer_fails_in_seconds(tmp_path):
    port = _free_port()
    cmd = SWEEP + ["--out", str(tmp_path / "alone"), "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                   "--process-id", "0", "--init-timeout", "1", "--heartbeat-timeout", "1"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=_env(), timeout=120)
    assert p.returncode != 0 and time.perf_counter() - t0 < 60
    assert not (tmp_path / "alone" / "metrics.csv").exists()


@pytest.mark.parametrize("extra, message", [
    (["--coordinator", "127.0.0.1:1234"], "missing --num-processes, --process-id"),
    (["--coordinator", "nohost", "--num-processes", "2", "--process-id", "0"], "HOST:PORT"),
    (["--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "2"], "--process-id must be in"),
    (["--distributed", "--num-processes", "2"], "--distributed reads the cluster's environment"),
    (["--distributed", "--shard", "0/2"], "exclude each other"),
    (["--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "0", "--worst", "-1"],
     "--worst: must be an integer >= 0"),
])
def test_distributed_options_are_checked_before_connecting(tmp_path, capsys, extra, message):
    from quadswitch_jax.cli import main

    try:
        code = main(["sweep", "--n", "4", "--out", str(tmp_path / "x"), "--no-progress"] + extra)
    except SystemExit as exit_:  # argparse's own refusals
        code = exit_.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not (tmp_path / "x").exists()


# The suite compiles at XLA CPU's backend level 0 (tests/conftest.py); the rows' independence of lane, block-mates,
# chunk and width is a claim about the programs users run, at XLA's own level and in float32: checked here in a
# fresh interpreter without the suite's level flag. The script restates this module's spec, config and row comparison:
# importing the test modules there would import tests/conftest.py (float64, level 0), which is what it must not have.
_LEVEL3_SCRIPT = """
import os
assert "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", "")
import jax, numpy as np
import quadswitch_jax as qs
from quadswitch_jax import sweep as sw
from quadswitch_jax.sweep import blocks, runner
assert not jax.config.jax_enable_x64
n, seed, width = 1100, 4, sw.BLOCK_WIDTH["cpu"]
spec, config = sw.spec_from_dict(sw.DEFAULT_SPEC), qs.paper_config(t_final=0.5, metrics_start=0.1)
whole = sw.run_sweep(spec, n, seed, config, progress=False)
want = {**whole.columns, **whole.arrays}
assert whole.summary["block_width"] == width and want["rms_e_z_m"].dtype == np.float32
def same(got, index):
    assert sorted(got) == sorted(want)
    for k in want:
        np.testing.assert_array_equal(got[k], want[k][index], err_msg=k)
for shard, chunk, w in ((0, 1, None), (1, 640, 128)):
    res = sw.run_sweep(spec, n, seed, config, progress=False, shard=(shard, 2), chunk_size=chunk, block_width=w)
    lo, hi = sw.shard_range(n, shard, 2)
    same({**res.columns, **res.arrays}, slice(lo, hi))
base = qs.paper_scenario()
exe = blocks.executable(sw.resolve_spec(spec, base), runner.sweep_config(config), base, width, jax.local_devices())
index = np.random.default_rng(0).permutation(n)[:width].astype(np.int32)
rows = jax.tree.map(np.asarray, exe(base, jax.random.key(seed), index))
same({**rows["columns"], **rows["arrays"]}, index)
print("rows equal", len(want["rms_e_z_m"]))
"""


def test_rows_do_not_depend_on_lane_chunk_or_width_at_xlas_own_level_in_float32():
    """Two shards (chunks of 1 and 640 rounded up, the second in blocks of 128) and a block of 512 variants in
    random order, float32, compiled at XLA's default backend level: every row bit-identical to the whole sweep's."""
    env = _env()
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                                if not f.startswith("--xla_backend_optimization_level"))
    done = subprocess.run([sys.executable, "-c", _LEVEL3_SCRIPT], env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "rows equal 1100" in done.stdout
