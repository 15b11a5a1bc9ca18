"""Output directories, one policy for ``simulate``, ``sweep`` and ``tune`` (docs/sweeps.md#outputs-resume-locks-overwrite).

* A non-empty directory is refused unless ``overwrite`` (this command's own outputs are removed first,
  other files are left) or ``resume`` is given (:func:`claim`).
* A lock file (:data:`LOCK_NAME`: pid, host, process start, command) is held while a process writes
  there (:func:`locked`); a second writer is refused with a message naming the holder. A lock whose
  process is gone (same host: no such pid, or the pid now belongs to a process started later) is stale
  and taken over. Locks are per directory and re-entrant within a process.
* Writes are atomic (:func:`atomic_path`, :func:`write_text`): a temporary file in the same directory,
  then ``os.replace``, so a killed process leaves either the old file or the new one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
import socket
import sys
import time
from pathlib import Path

LOCK_NAME = ".quadswitch.lock"
_HELD: dict[Path, int] = {}  # directories whose lock this process holds -> nesting depth


class Interrupted(KeyboardInterrupt):
    """Ctrl-C with a one-line account of what was kept (``cli.common.run_command`` prints it, exit 130)."""

    def __init__(self, message: str):
        super().__init__(message)
        self.message = message


def _stat(pid: int) -> list[str] | None:
    """Fields of ``/proc/<pid>/stat`` after the command name (Linux), or None."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None


def _proc_start(pid: int) -> str | None:
    """Start time of a process in clock ticks since boot, to tell a reused pid from its first owner."""
    fields = _stat(pid)
    return fields[19] if fields and len(fields) > 19 else None


def _me() -> dict:
    return {"pid": os.getpid(), "host": socket.gethostname(), "start": _proc_start(os.getpid()),
            "since": time.strftime("%Y-%m-%dT%H:%M:%S"), "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:])[:300]}


def _read(path: Path) -> dict | None:
    try:
        info = json.loads(path.read_text())
        return info if isinstance(info, dict) and isinstance(info.get("pid"), int) else None
    except (OSError, ValueError):
        return None


def _alive(info: dict) -> bool | None:
    """Whether the lock's process still runs: True, False, or None (another host: cannot tell)."""
    if info.get("host") != socket.gethostname():
        return None
    try:
        os.kill(info["pid"], 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    fields = _stat(info["pid"])
    if fields and fields[0] in ("Z", "X"):  # killed, not yet reaped
        return False
    start = fields[19] if fields and len(fields) > 19 else None
    return not (info.get("start") and start and start != info["start"])


def _refuse(directory: Path, info: dict | None) -> ValueError:
    lock = directory / LOCK_NAME
    if info is None:
        return ValueError(f"{directory} is locked by another writer ({lock} unreadable); if no process writes there, "
                          f"delete {lock}")
    who = f"pid {info['pid']} on {info.get('host')} since {info.get('since')} ({info.get('command', '')})"
    if info.get("host") != socket.gethostname():
        return ValueError(f"{directory} is being written by {who}; wait for it to end, use another --out, or, if that "
                          f"process is gone, delete {lock}")
    return ValueError(f"{directory} is being written by {who}; wait for it to end or use another --out")


def acquire(directory) -> None:
    """Take ``directory``'s lock (the directory must exist); refused (``ValueError``) while another live
    process holds it. Re-entrant: a process may acquire a directory it already holds."""
    d = Path(directory).resolve()
    if d in _HELD:
        _HELD[d] += 1
        return
    lock, mine = d / LOCK_NAME, json.dumps(_me())
    tmp = d / f"{LOCK_NAME}.{os.getpid()}"
    tmp.write_text(mine)
    try:
        for _ in range(3):
            try:
                os.link(tmp, lock)  # atomic create-with-content: fails if a lock exists
                _HELD[d] = 1
                return
            except FileExistsError:
                pass
            except OSError:  # a file system without hard links
                try:
                    fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
                except FileExistsError:
                    pass
                else:
                    with os.fdopen(fd, "w") as f:
                        f.write(mine)
                    _HELD[d] = 1
                    return
            info = _read(lock)
            if info is None or _alive(info) is not False:
                raise _refuse(d, info)
            # stale: move it aside under a private name, and put it back if it was not the stale one we read
            aside = d / f"{LOCK_NAME}.stale.{os.getpid()}"
            try:
                os.rename(lock, aside)
            except FileNotFoundError:
                continue
            taken = _read(aside)
            if taken != info:
                with contextlib.suppress(OSError):
                    os.link(aside, lock)
                aside.unlink()
                raise _refuse(d, taken)
            aside.unlink()
            print(f"note: took over the stale lock of pid {info['pid']} in {d} (that process is gone)", file=sys.stderr)
        raise _refuse(d, _read(lock))
    finally:
        tmp.unlink(missing_ok=True)


def release(directory) -> None:
    d = Path(directory).resolve()
    if d not in _HELD:
        return
    _HELD[d] -= 1
    if _HELD[d] == 0:
        del _HELD[d]
        info = _read(d / LOCK_NAME)
        if info is not None and info.get("pid") == os.getpid() and info.get("host") == socket.gethostname():
            (d / LOCK_NAME).unlink(missing_ok=True)


def _entries(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if not p.name.startswith(LOCK_NAME))


@contextlib.contextmanager
def locked(directory):
    """Create ``directory`` if needed and hold its lock for the block; a directory this call created
    is removed again if the block fails and left it empty."""
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise ValueError(f"output directory {d} is a file")
    created = not d.exists()
    try:
        d.mkdir(parents=True, exist_ok=True)
        acquire(d)
    except OSError as err:
        raise ValueError(f"cannot write to output directory {d}: {err}") from None
    ok = False
    try:
        yield d
        ok = True
    finally:
        release(d)
        if not ok and created:
            with contextlib.suppress(OSError):
                d.rmdir()  # only if empty


def check_vacant(directory, *, overwrite: bool = False, resume: bool = False, marker: str | None = None,
                 resumable: bool = True) -> None:
    """The refusals of :func:`claim`, without taking the lock or writing anything: ``ValueError`` when
    ``directory`` is not empty unless ``overwrite`` or ``resume`` (which, with ``marker``, needs that
    file), and for ``overwrite`` with ``resume``. A missing directory is vacant. ``resumable``: the
    command has a ``--resume`` to suggest."""
    if overwrite and resume:
        raise ValueError("--overwrite and --resume exclude each other: --resume continues the run in --out, "
                         "--overwrite replaces it")
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise ValueError(f"output directory {d} is a file")
    entries = _entries(d) if d.is_dir() else []
    if entries and not (overwrite or resume):
        shown = ", ".join(entries[:6]) + (f", ... ({len(entries)} entries)" if len(entries) > 6 else "")
        resume_hint = ", --resume to continue a run," if resumable else ""
        raise ValueError(f"output directory {d} is not empty ({shown}); pass --overwrite to replace a previous run's "
                         f"outputs there{resume_hint} or choose another --out")
    if resume and marker is not None and entries and not (d / marker).exists():
        raise ValueError(f"cannot resume {d}: it holds no {marker} to continue from (pass --overwrite to replace "
                         "its contents, or choose another --out)")


@contextlib.contextmanager
def claim(directory, outputs: tuple[str, ...], *, overwrite: bool = False, resume: bool = False,
          marker: str | None = None, resumable: bool = True):
    """Hold ``directory`` for a command that writes ``outputs`` (glob patterns relative to it).

    Refused (``ValueError``, nothing written) when the directory is not empty, unless ``overwrite``
    (the entries matching ``outputs`` are removed first; anything else is left) or ``resume`` (which,
    with ``marker``, needs that file: the state to continue); refused while another process writes there
    (:func:`check_vacant`, under the lock).
    """
    with locked(directory) as d:
        check_vacant(d, overwrite=overwrite, resume=resume, marker=marker, resumable=resumable)
        if overwrite:
            for pattern in outputs:
                for p in d.glob(pattern):
                    if p.name.startswith(LOCK_NAME):
                        continue
                    if p.is_dir() and not p.is_symlink():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
        yield d


@contextlib.contextmanager
def atomic_path(path):
    """A temporary name beside ``path`` (same suffix, so writers that add one keep it) to write to;
    moved onto ``path`` when the block succeeds, removed when it fails."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def jsonable(obj, *, infinity_as_null: bool = False):
    """``obj`` as strict JSON holds it (no ``NaN`` or ``Infinity`` tokens), the one normaliser of every file
    the package writes: dicts (keys as strings), lists and tuples as lists, NumPy (or JAX) scalars and arrays
    as Python numbers and nested lists, dataclasses and named tuples as dicts (an object's ``json_record()``
    where it has one), complex numbers as ``[re, im]``; NaN as null, +-inf as ``"inf"``/``"-inf"`` (or null
    with ``infinity_as_null``)."""
    def each(x):
        return jsonable(x, infinity_as_null=infinity_as_null)

    if obj is None or isinstance(obj, (bool, str, int)):
        return obj
    if isinstance(obj, float):
        if math.isfinite(obj):
            return float(obj)
        return None if math.isnan(obj) or infinity_as_null else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, complex):
        return [each(obj.real), each(obj.imag)]
    if isinstance(obj, dict):
        return {str(k): each(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)) and not hasattr(obj, "_asdict"):
        return [each(x) for x in obj]
    if hasattr(obj, "json_record"):
        return each(obj.json_record())
    if hasattr(obj, "_asdict"):
        return each(obj._asdict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: each(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if hasattr(obj, "dtype") and hasattr(obj, "tolist"):  # NumPy/JAX scalars and arrays
        return each(obj.tolist())
    return obj


def from_json(obj):
    """The inverse of :func:`jsonable` for what it turns into strings: ``"inf"`` and ``"-inf"`` back to floats,
    anywhere in a JSON value (no parameter of the package takes those strings as text)."""
    if isinstance(obj, str) and obj in ("inf", "-inf"):
        return float(obj)
    if isinstance(obj, dict):
        return {k: from_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_json(v) for v in obj]
    return obj


def write_json(path, obj, **options) -> None:
    """Write :func:`jsonable` of ``obj`` to ``path`` atomically, indented by one space (``options``: those of
    :func:`jsonable`)."""
    write_text(path, json.dumps(jsonable(obj, **options), indent=1))


def read_npz(path, what: str = "file") -> dict:
    """Every array of an ``.npz`` (no pickle), or a ``ValueError`` naming the file when it is unreadable,
    truncated or fails the zip checksum."""
    import zipfile

    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as err:
        raise ValueError(f"{what} {path} is unreadable ({type(err).__name__}: {err})") from None
