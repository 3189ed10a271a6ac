"""Actuator faults: what a robot's actuators do to the input its agent commands, applied by the plant.

A ``[[faults]] kind = "actuator"`` on robot i from ``start`` to ``end`` [s]
(no end: to the end of the run) changes the input the robot applies at every
step k in ``[start, end)``, after the actuator noise:

============  ==============================================================
``bias``      ``u_applied = u + b`` [m/s]: a constant additive fault
``gain``      ``u_applied = g u``: loss of effectiveness (0 <= g)
``stuck``     ``u_applied = 0``: the robot stops moving
============  ==============================================================

The agent does not know: its observer, controller and detector see only what
it measures. Both engines and the plant apply :func:`apply` from the same
table, so their positions agree to the bit. (A lockstep agent predicts the
position the plant will integrate to evaluate its next trigger at once; that
prediction, which stands in for the next measurement, is the only place an
agent process calls :func:`apply`.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from etswarm.errors import ScenarioError


@dataclass(frozen=True, eq=False)
class Faults:
    """The actuator faults of a run, one row each (F may be 0)."""

    robot: np.ndarray  # (F,) int64, 0-based
    start: np.ndarray  # (F,) int64 first step the fault acts on
    end: np.ndarray  # (F,) int64 first step it no longer does (K+1: to the end)
    gain: np.ndarray  # (F,) the applied input is scaled by this
    bias: np.ndarray  # (F, n) then this is added [m/s]
    described: tuple = ()  # ({"robot", "what", "start_step", "end_step"}, ...) for summary.json

    @property
    def any(self) -> bool:
        return len(self.robot) > 0

    def first_start(self) -> int | None:
        """The first step any actuator fault acts on, or None."""
        return int(self.start.min()) if self.any else None

    def arrays(self) -> tuple:
        """The kernel's arguments, in :func:`apply`'s order."""
        return self.robot, self.start, self.end, self.gain, self.bias


def none(dims: int) -> Faults:
    """No actuator fault."""
    return Faults(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0),
                  np.zeros((0, dims)))


def resolve(faults, *, n_robots: int, dims: int, dt: float, steps: int) -> Faults:
    """The ``kind = "actuator"`` entries of ``[[faults]]`` as a :class:`Faults` table; ScenarioError naming
    the entry if one is wrong."""
    if not faults:
        return none(dims)
    duration = steps * dt
    rows = []
    for f in faults:
        where = f"faults: actuator fault on robot {f.robot}"
        if f.robot is None or f.start is None:
            raise ScenarioError("faults: an actuator fault needs robot and start [s]")
        if not 1 <= f.robot <= n_robots:
            raise ScenarioError(f"{where}: robots are numbered 1..{n_robots}")
        given = [k for k in ("bias", "gain", "stuck") if getattr(f, k) not in (None, False)]
        if len(given) != 1:
            raise ScenarioError(f"{where}: give exactly one of bias = [..] (m/s), gain = g or stuck = true, got "
                                f"{', '.join(given) or 'none'}")
        if f.start >= duration:
            raise ScenarioError(f"{where}: start = {f.start:g} s is after the run ends (duration {duration:g} s)")
        if f.end is not None and not f.end > f.start:
            raise ScenarioError(f"{where}: end must come after start")
        if any(getattr(f, k) is not None for k in ("from_", "to", "groups", "at", "restart")):
            raise ScenarioError(f"{where}: from, to, groups, at and restart belong to cut, partition and crash")
        k0 = int(round(f.start / dt))
        k1 = steps + 1 if f.end is None else min(int(round(f.end / dt)), steps + 1)
        bias = np.zeros(dims)
        gain = 1.0
        if f.bias is not None:
            if len(f.bias) != dims:
                raise ScenarioError(f"{where}: bias has {len(f.bias)} components, the scenario {dims} dimensions")
            bias = np.array(f.bias, dtype=float)
            what = f"bias {list(map(float, f.bias))} m/s"
        elif f.gain is not None:
            gain = float(f.gain)
            what = f"gain {gain:g}"
        else:
            gain = 0.0
            what = "stuck"
        rows.append((f.robot - 1, k0, k1, gain, bias, what))
    return Faults(robot=np.array([r[0] for r in rows], np.int64), start=np.array([r[1] for r in rows], np.int64),
                  end=np.array([r[2] for r in rows], np.int64), gain=np.array([r[3] for r in rows]),
                  bias=np.ascontiguousarray(np.stack([r[4] for r in rows])),
                  described=tuple({"robot": r[0] + 1, "what": r[5], "start_step": r[1], "end_step": r[2]}
                                  for r in rows))


@njit(cache=True, error_model="numpy", inline="always")
def apply(k, ids, u, robot, start, end, gain, bias):
    """The inputs the robots ``ids`` (M,) apply at step k: ``u`` (M, n) [m/s], in place, each fault acting on
    its robot from ``start`` to ``end`` (``gain u + bias``; stuck: gain 0, bias 0)."""
    for f in range(robot.shape[0]):
        if start[f] <= k < end[f]:
            for m in range(ids.shape[0]):
                if ids[m] == robot[f]:
                    for d in range(u.shape[1]):
                        u[m, d] = gain[f] * u[m, d] + bias[f, d]
