"""The realtime mode's clock and figures (docs/guide/launch.md): pure timing logic and statistics, no transport.

In the realtime mode the plant integrates on a monotonic wall clock: step k
is due at ``t0 + k·dt`` (deadlines accumulate from ``t0``, so late steps never
shift the later ones: no drift), and step k must be done before step k+1 is
due. Agents act on whatever has arrived. These helpers are shared by the
plant server (the clock, late inputs, the run's figures) and the agents
(latency and information-age samples).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np


@dataclass
class DeadlineClock:
    """Deadline accumulation for a fixed step ``dt`` [s].

    ``wait(k)`` sleeps (never spins) until step ``k`` is due and returns how
    late it woke [s]; ``done(k)`` marks the end of step k's work and counts a
    deadline miss when that is after step k+1 was due. ``clock`` and
    ``sleep`` are injectable for tests.
    """

    dt: float
    clock: object = time.monotonic
    sleep: object = time.sleep
    t0: float | None = None
    misses: int = 0
    worst_late_s: float = 0.0
    steps: int = 0
    wake_late: list = field(default_factory=list)
    last_late_s: float = 0.0  # how late step k's work ended after step k+1 was due, at the last done(k) [s]

    def start(self) -> float:
        self.t0 = self.clock()
        return self.t0

    def due(self, k: int) -> float:
        return self.t0 + k * self.dt

    def wait(self, k: int) -> float:
        """Sleep until step ``k`` is due; returns the lateness of the wake-up [s] (>= 0)."""
        due = self.due(k)
        now = self.clock()
        if now < due:
            self.sleep(due - now)
            now = self.clock()
        late = max(0.0, now - due)
        self.wake_late.append(late)
        return late

    def done(self, k: int) -> bool:
        """Step ``k``'s work is finished: True (and counted) if it overran step k+1's start."""
        self.steps += 1
        late = self.clock() - self.due(k + 1)
        self.last_late_s = late
        if late > 0.0:
            self.misses += 1
            self.worst_late_s = max(self.worst_late_s, late)
            return True
        return False

    def report(self) -> dict:
        """``deadline_misses`` of summary.json: count, worst lateness and the wake-up jitter [ms]."""
        wl = np.asarray(self.wake_late) * 1e3
        return {
            "count": int(self.misses),
            "steps": int(self.steps),
            "fraction": (self.misses / self.steps) if self.steps else 0.0,
            "worst_late_ms": self.worst_late_s * 1e3,
            "wake_late_ms": {"median": float(np.median(wl)) if wl.size else None,
                             "p99": float(np.percentile(wl, 99)) if wl.size else None},
        }


def stats(samples) -> dict:
    """``{median, p99, max}`` of a sample array [same unit]; None values when it is empty."""
    a = np.asarray(samples, dtype=float)
    if a.size == 0:
        return {"median": None, "p99": None, "max": None, "count": 0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "count": int(a.size)}


def latency_report(per_link: dict) -> dict:
    """``latency_ms`` of summary.json from ``{"j->i": samples [ms]}``: overall and per link."""
    links = {k: stats(v) for k, v in sorted(per_link.items(), key=lambda kv: link_order(kv[0]))}
    every = np.concatenate([np.asarray(v, dtype=float) for v in per_link.values()]) if per_link else np.zeros(0)
    return {**stats(every), "per_link": links}


def link_order(name: str):
    j, i = name.split("->")
    return int(i), int(j)


def is_late(input_step: int, plant_step: int) -> bool:
    """An input for ``input_step`` is late when the plant has already integrated that step.

    The plant applies ``u(k)`` when step k+1 is due; once it has published the
    state of a later step than ``input_step``, that input missed its step.
    """
    return input_step < plant_step


MAX_MISSED = 0.01  # a realtime run held: at most this share of its steps overran the next step's start
MAX_LATE = 0.05  # and at most this share of the agents' inputs arrived after their step was integrated


def verdict(summary: dict) -> tuple[bool, str]:
    """Whether a realtime run kept up with the wall clock (its deadline misses and late inputs within
    :data:`MAX_MISSED` and :data:`MAX_LATE`), and the line that says so with the figures."""
    dm = summary.get("deadline_misses") or {}
    steps = int(dm.get("steps") or 0)
    missed = int(dm.get("count") or 0)
    inputs = int(summary.get("n_robots", 0)) * max(int(summary.get("steps_done") or 0) - 1, 0)
    late = int(summary.get("late_inputs") or 0)
    f_miss = missed / steps if steps else 0.0
    f_late = late / inputs if inputs else 0.0
    figures = (f"{100 * f_miss:.2f} % of deadlines missed ({missed} of {steps} steps), {100 * f_late:.2f} % of "
               f"inputs late ({late} of {inputs})")
    limits = f"limits {100 * MAX_MISSED:g} % and {100 * MAX_LATE:g} %"
    if f_miss <= MAX_MISSED and f_late <= MAX_LATE:
        return True, f"realtime: held: {figures}; {limits}"
    return False, (f"warning: the realtime run did not keep up: {figures}; {limits}. Its errors are not the "
                   "scheme's: try a larger dt, fewer robots or a quieter machine (bench/realtime.py measures)")
