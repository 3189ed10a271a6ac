"""The progress bar of a long run or sweep on stderr (tqdm), fed as ``bar(done, total)``."""

from __future__ import annotations

import sys
import time

from tqdm import tqdm


class Progress:
    """Call with ``(done, total)``, as often as every step: shown only after ``delay_s`` of wall time, taken at
    most 10 times a second (and at the end); with ``dt`` [s] it also shows the simulated time reached."""

    EVERY_S = 0.1  # [s] between the calls taken (tqdm's redraws are as far apart)

    def __init__(self, *, dt: float | None = None, unit: str = "steps", enabled: bool = True,
                 delay_s: float = 1.0, stream=None):
        self.dt = dt
        self._kw = dict(total=None, unit=f" {unit}", disable=not enabled, delay=delay_s, mininterval=0.1,
                        file=stream or sys.stderr, dynamic_ncols=True, leave=True)
        self.bar = tqdm(**self._kw)
        self._next = 0.0  # (monotonic) when the next call is taken

    def __call__(self, done: int, total: int) -> None:
        bar = self.bar
        if bar.disable:
            return
        now = time.monotonic()
        if now < self._next and done < total:
            return
        self._next = now + self.EVERY_S
        if bar.total != total:
            bar.total = total
        if self.dt:  # (before the update, which draws it: else the line shows the time of the call before)
            bar.set_postfix_str(f"t = {done * self.dt:.2f} s", refresh=False)
        bar.update(done - bar.n)

    def restart(self) -> None:
        """Count the time and the rate from now (what came before was loading or compiling, not stepping): a
        fresh bar, shown only after its own delay. (The first is dropped unshown: nothing updated it.)"""
        if not self.bar.disable:
            self.bar.disable = True
            self.bar = tqdm(**self._kw)

    def close(self) -> None:
        self.bar.close()
