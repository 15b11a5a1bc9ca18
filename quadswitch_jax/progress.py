"""One progress reporter for long runs (sweeps, tuning): a line on stderr with a bar, the count done,
the rate, the ETA and a free text. On a terminal the line is redrawn in place at every update; in a
log (not a terminal) only updates marked ``force`` and the last one are written, one line each."""

from __future__ import annotations

import math
import sys
import time


class Progress:
    """``Progress(total, unit)``; call :meth:`update` with the count done so far, :meth:`close` at the end.

    Args:
        total: the count at completion.
        unit: what is counted ("variants", "steps").
        done: the count already done when the run starts (a resume): the rate counts from there.
        enabled: False makes every call a no-op.
        stream: where to write (default ``sys.stderr``).
    """

    def __init__(self, total: int, unit: str, done: int = 0, enabled: bool = True, stream=None):
        self.total, self.unit, self.start_done, self.enabled = total, unit, done, enabled
        self.stream = stream or sys.stderr
        self.t0 = time.perf_counter()
        self.tty = enabled and getattr(self.stream, "isatty", lambda: False)()
        self._open = False

    def update(self, done: int, text: str = "", force: bool = False) -> None:
        if not self.enabled or not (self.tty or force or done >= self.total):
            return
        elapsed = time.perf_counter() - self.t0
        rate = (done - self.start_done) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else math.inf
        frac = min(done / self.total, 1.0) if self.total else 1.0
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        eta_s = "--:--:--" if not math.isfinite(eta) else time.strftime("%H:%M:%S", time.gmtime(eta))
        line = f"[{bar}] {done}/{self.total} {self.unit}  {rate:,.1f} {self.unit}/s  ETA {eta_s}" + (f"  {text}" if text else "")
        if self.tty:
            self.stream.write("\r" + line + ("\n" if force else ""))
            self._open = not force
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty and self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False
