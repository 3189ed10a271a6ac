"""A scenario's actuator faults and detection settings, resolved into plain tables (no numba: the launcher
reads scenarios); the kernels that use them are :mod:`etswarm.maths.actuator` and :mod:`etswarm.maths.detection`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from etswarm.errors import ScenarioError
from etswarm.network import schedule

from etswarm.maths.params import P_ACCOMMODATE, P_DECAY, P_FLOOR, P_INITIAL, P_PERSISTENCE, P_RATE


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


def resolve_actuator(faults, *, n_robots: int, dims: int, dt: float, steps: int) -> Faults:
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
        given = [k for k in ("bias", "gain") if getattr(f, k) is not None] + (["stuck"] if f.stuck else [])
        if len(given) != 1:
            raise ScenarioError(f"{where}: give exactly one of bias = [..] (m/s), gain = g or stuck = true, got "
                                f"{', '.join(given) or 'none'}")
        schedule.during_run(f.start, f"actuator fault on robot {f.robot}: start", duration)
        if f.end is not None and not f.end > f.start:
            raise ScenarioError(f"{where}: end must come after start")
        if any(getattr(f, k) is not None for k in ("from_", "to", "groups", "at", "restart")):
            raise ScenarioError(f"{where}: from, to, groups, at and restart belong to cut, partition and crash")
        k0, k1 = schedule.interval(f.start, f.end, dt, steps)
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


@dataclass(frozen=True)
class Detection:
    """``[detection]``, resolved (:mod:`etswarm.maths.detection` runs it): the threshold [m, 1/s, m], the persistence [steps], accommodation."""

    initial: float
    decay: float
    floor: float
    persistence: int
    accommodate: bool
    rate: float  # accommodation rate γ [1/s]

    @property
    def params(self) -> np.ndarray:
        p = np.zeros(6)
        p[P_INITIAL], p[P_DECAY], p[P_FLOOR] = self.initial, self.decay, self.floor
        p[P_PERSISTENCE], p[P_ACCOMMODATE], p[P_RATE] = self.persistence, float(self.accommodate), self.rate
        return p

    def describe(self) -> dict:
        """``summary.json``'s ``detection.settings``."""
        thr = ({"constant_m": self.floor} if self.initial == self.floor else
               {"initial_m": self.initial, "decay_per_s": self.decay, "floor_m": self.floor})
        return {"threshold": thr, "persistence_steps": self.persistence, "accommodate": self.accommodate,
                "accommodation_rate_per_s": self.rate if self.accommodate else None}


def resolve_detection(model) -> Detection:
    """A :class:`Detection` from a validated ``[detection]`` table (``etswarm.scenario.DetectionModel``)."""
    t = model.threshold
    if isinstance(t, int | float):
        initial = floor = float(t)
        decay = 0.0
    else:
        initial, decay, floor = float(t.initial), float(t.decay), float(t.floor)
    return Detection(initial=initial, decay=decay, floor=floor, persistence=int(model.persistence),
                     accommodate=bool(model.accommodate), rate=float(model.accommodation_rate))


def check_host_fault(f, *, duration: float) -> None:
    """A ``host_down`` (host, start, end) or ``host_partition`` (groups of hosts, start, end) is complete and
    inside the run; which hosts exist is known only at launch (etswarm.app.hosts). ScenarioError if not."""
    if f.start is None or f.end is None or not f.end > f.start:
        raise ScenarioError(f"faults: a {f.kind} needs start < end [s]")
    schedule.during_run(f.start, f"a {f.kind}'s start", duration)
    if f.kind == "host_down" and f.host is None:
        raise ScenarioError("faults: a host_down needs host (1..K, the hosts of etswarm launch --hosts K)")
    if f.kind == "host_partition":
        flat = [h for g in (f.groups or []) for h in g]
        if len(f.groups or []) < 2 or len(flat) != len(set(flat)) or min(flat, default=0) < 1:
            raise ScenarioError("faults: a host_partition needs two or more disjoint groups of hosts 1..K")
