"""A small progress bar on stderr (steps, simulated time, time left)."""

from __future__ import annotations

import sys
import time


class Progress:
    """Call with ``(done, total)``; draws only after ``delay_s`` of wall time and at most 10 times a second."""

    def __init__(self, *, dt: float | None = None, unit: str = "steps", enabled: bool = True,
                 delay_s: float = 1.0, stream=None):
        self.dt = dt
        self.unit = unit
        self.enabled = enabled
        self.delay_s = delay_s
        self.stream = stream or sys.stderr
        self.t0 = time.monotonic()
        self.last_draw = 0.0
        self.drawn = False
        self.first = None  # (time, done) of the first update: the rate is measured from there

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if self.first is None:
            self.first = (now, done)
        elapsed = now - self.t0
        if elapsed < self.delay_s or (now - self.last_draw < 0.1 and done < total):
            return
        self.last_draw = now
        frac = done / total if total else 1.0
        width = 28
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        t1, d1 = self.first
        rate = (done - d1) / (now - t1) if done > d1 and now > t1 else 0.0
        left = (total - done) / rate if rate > 0 else float("nan")
        sim = f"  t = {done * self.dt:.2f} s" if self.dt else ""
        self.stream.write(f"\r[{bar}] {done}/{total} {self.unit}{sim}  {elapsed:.1f} s, {left:.1f} s left  ")
        self.stream.flush()
        self.drawn = True

    def close(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False
