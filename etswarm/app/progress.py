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
        self.bar = tqdm(total=None, unit=f" {unit}", disable=not enabled, delay=delay_s, mininterval=0.1,
                        file=stream or sys.stderr, dynamic_ncols=True, leave=True)

    def __call__(self, done: int, total: int) -> None:
        bar = self.bar
        if bar.disable:
            return
        if bar.total != total:
            bar.total = total
        bar.update(done - bar.n)
        if self.dt:
            bar.set_postfix_str(f"t = {done * self.dt:.2f} s", refresh=False)

    def close(self) -> None:
        self.bar.close()
