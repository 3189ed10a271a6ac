"""The progress bar of a long run or sweep on stderr (tqdm), fed as ``bar(done, total)``."""

from __future__ import annotations

import sys

from tqdm import tqdm


class Progress:
    """Call with ``(done, total)``; shown only after ``delay_s`` of wall time and redrawn at most 10 times a
    second; with ``dt`` [s] it also shows the simulated time reached."""

    def __init__(self, *, dt: float | None = None, unit: str = "steps", enabled: bool = True,
                 delay_s: float = 1.0, stream=None):
        self.dt = dt
        self._kw = dict(total=None, unit=f" {unit}", disable=not enabled, delay=delay_s, mininterval=0.1,
                        file=stream or sys.stderr, dynamic_ncols=True, leave=True)
        self.bar = tqdm(**self._kw)

    def __call__(self, done: int, total: int) -> None:
        bar = self.bar
        if bar.disable:
            return
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)
        if self.dt:
            bar.set_postfix_str(f"t = {done * self.dt:.2f} s", refresh=False)

    def restart(self) -> None:
        """Count the time and the rate from now (what came before was loading or compiling, not stepping): a
        fresh bar, shown only after its own delay. (The first is dropped unshown: nothing updated it.)"""
        if not self.bar.disable:
            self.bar.disable = True
            self.bar = tqdm(**self._kw)

    def close(self) -> None:
        self.bar.close()
