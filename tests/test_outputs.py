"""Output integrity and determinism: rows bit-identical across chunk sizes and device counts (CLI), resume
refusing foreign, truncated or corrupted chunks, one writer per directory, non-empty --out refused
unless --overwrite, no manifest from a failed start, Ctrl-C and kill -9 followed by --resume."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

import quadswitch_jax as qs
from quadswitch_jax import outdir
from quadswitch_jax import sweep as sw
from quadswitch_jax.sweep import runner
from tests.test_cli_io import cli_in_process

N, SEED, WIDTH = 70, 4, 16
CONFIG = qs.paper_config(t_final=1.0, metrics_start=0.5)  # what `sweep --t-final 1 --transient 0.5` runs
SPEC = sw.spec_from_dict(sw.DEFAULT_SPEC)
SWEEP_ARGS = ["sweep", "--n", str(N), "--seed", str(SEED), "--t-final", "1", "--transient", "0.5", "--block-width",
              str(WIDTH), "--no-plots", "--no-progress"]


def _equal_rows(a, b):
    for part in ("columns", "arrays"):
        x, y = getattr(a, part), getattr(b, part)
        assert list(x) == list(y)
        for k in x:
            assert np.array_equal(x[k], y[k], equal_nan=True), k


@pytest.fixture(scope="module")
def reference():
    return sw.run_sweep(SPEC, N, SEED, CONFIG, chunk_size=WIDTH, block_width=WIDTH, progress=False)


def test_rows_are_bit_identical_for_every_chunk_size(reference):
    """Chunk sizes 1, 37, 64, 640 and the default at block width 16: each rounded up to a multiple of the
    width, the chunks joined in order into the same rows. (Every chunk size runs the same blocks: a row's
    independence of its lane, block-mates, shard and device at the default width 256, and the rounding at that
    width, are tests/test_shards.py's.)"""
    for chunk, expect in ((1, 16), (37, 48), (64, 64), (640, 640), (None, 16)):
        res = sw.run_sweep(SPEC, N, SEED, CONFIG, chunk_size=chunk, block_width=WIDTH, progress=False)
        assert res.summary["block_width"] == WIDTH and res.summary["chunk_size_requested"] == chunk
        assert res.summary["chunk_size"] == expect and res.summary["n_chunks"] == -(-N // expect)
        _equal_rows(res, reference)


def test_resume_refuses_foreign_truncated_and_corrupted_chunks(tmp_path, reference):
    a, b = tmp_path / "a", tmp_path / "b"
    first = sw.run_sweep(SPEC, N, SEED, CONFIG, out=a, block_width=WIDTH, progress=False)
    _equal_rows(first, reference)
    sw.run_sweep(SPEC, N, SEED + 1, CONFIG, out=b, block_width=WIDTH, progress=False)
    name = "chunk_000002.npz"
    good = (a / "chunks" / name).read_bytes()

    def refused(match):
        with pytest.raises(ValueError, match=match):
            sw.run_sweep(SPEC, N, SEED, CONFIG, out=a, resume=True, progress=False)
        code, err = cli_in_process(*SWEEP_ARGS, "--out", str(a), "--resume")  # the CLI: exit 2, one line
        assert code == 2 and name in err and "Traceback" not in err, err

    (a / "chunks" / name).write_bytes((b / "chunks" / name).read_bytes())  # another seed's chunk
    refused(rf"{name} belongs to another sweep \(seed {SEED + 1} vs {SEED}")
    (a / "chunks" / name).write_bytes(good[: len(good) // 2])  # truncated
    refused(rf"{name} is unreadable .*delete it to recompute variants 32-47")
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0xFF  # one byte of a column: the zip's CRC
    (a / "chunks" / name).write_bytes(bytes(flipped))
    refused(rf"{name} is unreadable \(BadZipFile")
    with np.load(a / "chunks" / "chunk_000001.npz") as z:
        data = {k: z[k] for k in z.files}
    header = json.loads(data["__header__"].tobytes().decode())
    data["c/max_e_z_m"] = data["c/max_e_z_m"] * 1.5  # a valid file with other numbers: our CRC
    np.savez(a / "chunks" / name, **{**data, "__header__": np.frombuffer(json.dumps({**header, "chunk": 2, "start": 32,
                                                                                       "stop": 48}).encode(), np.uint8)})
    refused(rf"{name}: column max_e_z_m fails its checksum")
    short = {"columns": {k[2:]: v[:5] for k, v in data.items() if k.startswith("c/")},
             "arrays": {k[2:]: v[:5] for k, v in data.items() if k.startswith("a/")}}
    runner.write_chunk(a / "chunks" / name, short, header["identity"], 2, 32, 48)  # consistent header, 5 rows
    refused(rf"{name}: column \w+ has \(5,\) rows, expected 16 \(truncated\)")
    (a / "chunks" / name).write_bytes(good)
    (a / "chunks" / "chunk_000004.npz").unlink()
    again = sw.run_sweep(SPEC, N, SEED, CONFIG, out=a, resume=True, progress=False)
    assert again.summary["variants_resumed"] == 64 and again.summary["variants_run"] == 6
    _equal_rows(again, reference)


def test_a_second_writer_is_refused_and_a_dead_ones_lock_taken_over(tmp_path):
    d = tmp_path / "held"
    d.mkdir()
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        time.sleep(0.2)
        lock = {"pid": other.pid, "host": socket.gethostname(), "start": outdir._proc_start(other.pid),
                "since": "now", "command": "quadswitch sweep"}
        (d / outdir.LOCK_NAME).write_text(json.dumps(lock))
        with pytest.raises(ValueError, match=rf"is being written by pid {other.pid}"):
            sw.run_sweep(SPEC, N, SEED, CONFIG, out=d, block_width=WIDTH, progress=False)
        assert not (d / sw.MANIFEST).exists()
        code, err = cli_in_process("simulate", "--t-final", "0.2", "--no-plots", "--out", str(d))
        assert code == 2 and f"pid {other.pid}" in err
    finally:
        other.kill()
        other.wait()
    res = sw.run_sweep(SPEC, N, SEED, CONFIG, out=d, block_width=WIDTH, progress=False)  # stale: taken over
    assert res.summary["variants_run"] == N and not (d / outdir.LOCK_NAME).exists()
    with outdir.locked(d):  # re-entrant in one process: the CLI holds --out, run_sweep holds it again
        outdir.acquire(d)
        outdir.release(d)
        assert (d / outdir.LOCK_NAME).exists()
    assert not (d / outdir.LOCK_NAME).exists()


def test_non_empty_out_is_refused_without_overwrite(tmp_path, monkeypatch):
    d = tmp_path / "someone"
    d.mkdir()
    (d / "metrics.csv").write_text("someone's table\n")
    (d / "notes.txt").write_text("keep me\n")
    commands = {"simulate": ["simulate", "--t-final", "0.2", "--no-plots"],
                "sweep": SWEEP_ARGS,
                "tune": ["tune", "--steps", "1", "--n-train", "4", "--n-val", "2", "--n-test", "0", "--batch-size", "2", "--quiet",
                         "--no-plots"]}
    for name, args in commands.items():
        code, err = cli_in_process(*args, "--out", str(d))
        assert code == 2 and "is not empty" in err and "--overwrite" in err, (name, err)
        assert ("--resume" in err) == (name != "simulate"), (name, err)  # only suggested where the command has it
        assert sorted(p.name for p in d.iterdir()) == ["metrics.csv", "notes.txt"], name  # nothing written
    code, err = cli_in_process(*SWEEP_ARGS, "--out", str(d), "--overwrite", "--resume")
    assert code == 2 and "exclude each other" in err
    # --overwrite: this command's previous outputs go, the rest stays
    code, err = cli_in_process(*SWEEP_ARGS, "--out", str(d), "--overwrite")
    assert code == 0, err
    assert (d / "notes.txt").read_text() == "keep me\n" and (d / "chunks").is_dir()
    assert len((d / "metrics.csv").read_text().splitlines()) == N + 1
    code, err = cli_in_process(*SWEEP_ARGS, "--out", str(d))
    assert code == 2 and "is not empty" in err
    code, err = cli_in_process("simulate", "--t-final", "0.2", "--no-plots", "--out", str(d), "--overwrite")
    assert code == 0, err
    assert (d / "metrics.csv").exists() and (d / "notes.txt").exists()  # not simulate's outputs: left
    from quadswitch_jax.cli import tune as cli_tune

    (d / "history.json").write_text("{}")
    (d / "point_1").mkdir()
    monkeypatch.setattr(cli_tune, "_tune_into", lambda *a: {})  # the policy, not a tuning run
    code, err = cli_in_process(*commands["tune"], "--out", str(d), "--overwrite")
    assert code == 0, err
    assert not (d / "history.json").exists() and not (d / "point_1").exists() and (d / "summary.json").exists()
    code, err = cli_in_process(*commands["tune"], "--out", str(d), "--resume")  # no checkpoint to continue
    assert code == 2 and "holds no checkpoint.npz" in err
    (d / "checkpoint.npz").write_bytes(b"PK\x03\x04 not a zip")
    code, err = cli_in_process(*commands["tune"], "--out", str(d), "--resume")
    assert code == 2 and "checkpoint.npz is unreadable" in err and "Traceback" not in err


def test_a_failed_start_leaves_no_manifest(tmp_path, monkeypatch, reference):
    d = tmp_path / "start"

    def fail(*a, **k):
        raise ValueError("the executable did not compile")

    monkeypatch.setattr(runner, "executable", fail)
    with pytest.raises(ValueError, match="did not compile"):
        sw.run_sweep(SPEC, N, SEED, CONFIG, out=d, block_width=WIDTH, progress=False)
    assert not d.exists()
    d.mkdir()
    with pytest.raises(ValueError, match="did not compile"):
        sw.run_sweep(SPEC, N, SEED, CONFIG, out=d, block_width=WIDTH, progress=False)
    assert list(d.iterdir()) == []  # no manifest, no chunks, no lock
    monkeypatch.undo()
    _equal_rows(sw.run_sweep(SPEC, N, SEED, CONFIG, out=d, block_width=WIDTH, progress=False), reference)


def test_ctrl_c_keeps_finished_chunks_and_resumes(tmp_path, monkeypatch, reference):
    d = tmp_path / "interrupted"
    calls = []
    real = runner._run_chunk

    def interrupted(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(runner, "_run_chunk", interrupted)
    code, err = cli_in_process(*SWEEP_ARGS, "--out", str(d))
    assert code == 130 and "Traceback" not in err
    assert err.strip().splitlines()[-1] == (f"quadswitch sweep: interrupted: 2 of 5 chunks kept in {d}; "
                                            "rerun the same command with --resume to continue")
    assert sorted(p.name for p in (d / "chunks").iterdir()) == ["chunk_000000.npz", "chunk_000001.npz"]
    assert not (d / outdir.LOCK_NAME).exists()
    monkeypatch.undo()
    code, err = cli_in_process(*SWEEP_ARGS, "--out", str(d), "--resume")
    assert code == 0, err
    got = sw.load_metrics(d)
    for k, v in reference.columns.items():
        assert np.array_equal(got[k], v, equal_nan=True), k


def _cli(*args):
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    return subprocess.Popen([sys.executable, "-m", "quadswitch_jax", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def test_cli_one_writer_and_kill_9_then_resume_on_two_host_devices(tmp_path):
    """float32 CLI, 100 variants: two sweeps started into one --out on one device (one refused); a sweep (chunks
    of 32: two blocks) killed with SIGKILL after its first chunk, resumed with --host-devices 2 (each remaining
    chunk of 32: one block on device 0, one on device 1): the same rows as the uninterrupted one-device sweep
    with chunks of 37 (rounded to 48), metrics.csv byte for byte."""
    args = ["sweep", "--n", "100", "--seed", str(SEED), "--t-final", "10", "--block-width", str(WIDTH), "--no-plots",
            "--no-progress", "--host-devices", "1"]  # one device (the default is every core); the resume below asks for two
    one, killed = tmp_path / "one", tmp_path / "killed"
    pair = [_cli(*args, "--chunk-size", "37", "--out", str(one)) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in pair]
    assert sorted(p.returncode for p in pair) == [0, 2], outs
    loser = outs[[p.returncode for p in pair].index(2)][1]
    assert "is being written by pid" in loser or "is not empty" in loser, loser
    assert "float32, 1 device(s)" in outs[[p.returncode for p in pair].index(0)][1]
    s = json.loads((one / "summary.json").read_text())
    assert s["chunk_size"] == 48 and len(s["devices"]) == 1 and s["provenance"]["dtype"] == "float32"
    proc = _cli(*args, "--chunk-size", "32", "--out", str(killed))
    while proc.poll() is None and not (killed / "chunks" / "chunk_000000.npz").exists():
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    kept = sorted(p.name for p in (killed / "chunks").glob("chunk_*.npz"))
    assert proc.returncode == -signal.SIGKILL and 1 <= len(kept) < 3, kept  # killed mid-sweep: a chunk of 32 (or two) left
    assert (killed / outdir.LOCK_NAME).exists()  # left behind by the killed writer
    proc = _cli(*args, "--chunk-size", "32", "--out", str(killed), "--resume", "--host-devices", "2")
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0 and "took over the stale lock" in err and "float32, 2 device(s)" in err, err
    s = json.loads((killed / "summary.json").read_text())
    assert s["variants_resumed"] == 32 * len(kept) and s["chunk_size"] == 32 and len(s["devices"]) == 2
    assert s["variants_run"] >= 32  # a chunk ran after the resume, its two blocks spread over the two devices
    assert (killed / "metrics.csv").read_bytes() == (one / "metrics.csv").read_bytes()
    a, b = sw.load_metrics(one), sw.load_metrics(killed)
    assert list(a) == list(b)
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


def test_jsonable_writes_strict_json_of_every_kind_the_package_records(tmp_path):
    """The one JSON normaliser (``outdir.jsonable``, behind ``outdir.write_json``): NumPy and JAX values as Python
    numbers, containers and records as lists and dicts, no NaN/Infinity tokens; hand-written expectations."""
    import dataclasses
    import json
    from typing import NamedTuple

    import jax.numpy as jnp

    from quadswitch_jax import outdir

    class Pair(NamedTuple):
        a: float
        b: tuple

    @dataclasses.dataclass
    class Record:
        x: object
        y: object = None

    class Custom:
        def json_record(self):
            return {"kind": "custom", "value": np.float32(0.5)}

    obj = {1: np.float64(1.5), "i": np.int32(-3), "b": np.bool_(True), "arr": np.arange(3.0).reshape(3, 1),
           "jax": jnp.asarray([2.0, float("nan")]), "nan": float("nan"), "inf": float("inf"), "-inf": -np.inf,
           "c": complex(1.0, float("inf")), "tup": (Pair(1.0, (2, 3)), Record(np.float32(0.25))), "custom": Custom()}
    expected = {"1": 1.5, "i": -3, "b": True, "arr": [[0.0], [1.0], [2.0]], "jax": [2.0, None], "nan": None,
                "inf": "inf", "-inf": "-inf", "c": [1.0, "inf"], "tup": [{"a": 1.0, "b": [2, 3]}, {"x": 0.25, "y": None}],
                "custom": {"kind": "custom", "value": 0.5}}
    assert outdir.jsonable(obj) == expected
    assert outdir.jsonable([np.inf, complex(0, -np.inf)], infinity_as_null=True) == [None, [0.0, None]]
    outdir.write_json(tmp_path / "x.json", obj)
    text = (tmp_path / "x.json").read_text()
    assert json.loads(text) == expected and "NaN" not in text and "Infinity" not in text
    assert text == json.dumps(expected, indent=1)  # the same text as json.dumps of plain values


def test_files_with_an_infinite_value_read_back_through_the_packages_readers(tmp_path):
    """What ``write_json`` writes as ``"inf"`` (strict JSON) the package reads back as the number: a scenario
    file, and a sweep's manifest with ``divergence_bound = inf`` resumed and turned back into its inputs (the
    path of ``quadswitch merge`` and of a distributed sweep)."""
    import dataclasses

    from quadswitch_jax.sim import scenario_files
    from quadswitch_jax.sweep import shards

    config = dataclasses.replace(CONFIG, divergence_bound=float("inf"))
    outdir.write_json(tmp_path / "scenario.json", scenario_files.scenario_to_dict(qs.paper_scenario(), config))
    assert '"divergence_bound": "inf"' in (tmp_path / "scenario.json").read_text()
    _, loaded = scenario_files.load_scenario(tmp_path / "scenario.json")
    assert loaded == config
    out = tmp_path / "sweep"
    first = sw.run_sweep(SPEC, 4, SEED, config, chunk_size=WIDTH, block_width=WIDTH, out=out, progress=False)
    again = sw.run_sweep(SPEC, 4, SEED, config, chunk_size=WIDTH, block_width=WIDTH, out=out, resume=True, progress=False)
    assert all(np.array_equal(first.columns[k], again.columns[k], equal_nan=True) for k in first.columns)
    manifest = outdir.from_json(json.loads((out / sw.MANIFEST).read_text()))
    spec, seed, n, recorded, _ = shards.sweep_inputs(manifest)
    assert recorded.divergence_bound == float("inf") and (seed, n) == (SEED, 4)
    assert recorded == dataclasses.replace(config, save_every=recorded.save_every)  # a sweep saves no trajectory
