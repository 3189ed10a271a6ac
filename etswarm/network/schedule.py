"""The scenario's link model and fault schedule, resolved into arrays (docs/guide/faults.md); numpy only.

Per link j -> i (robots 1..N in files; links ordered as :func:`etswarm.maths.graph.links`):
a fixed delay, a jitter drawn uniformly from 0..jitter_steps, an independent
loss probability, optionally Gilbert-Elliott bursty loss. Random draws for link
j -> i come from ``numpy.random.default_rng([seed, j, i])``: one loss draw, then
one jitter draw, per broadcast of j, in stamp order (the Gilbert-Elliott state
moves on a second generator, ``[seed, j, i, 1]``, one draw per broadcast, before
the loss draw). So the outcome never depends on process scheduling.

Faults, in simulated time: ``cut`` (one link down for [start, end)),
``partition`` (no message crosses between groups for [start, end)), ``crash``
(the robot's agent is gone from ``at``, optionally back, fresh, at ``restart``).
A broadcast stamped s is cut when t_s falls in a cut or partition interval.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from etswarm.maths import graph as graphs
from etswarm.errors import ScenarioError


@dataclass(frozen=True, eq=False)
class Network:
    links: np.ndarray  # (E, 2) 0-based (sender, receiver)
    delay: np.ndarray  # (E,) int steps
    jitter: np.ndarray  # (E,) int steps
    loss: np.ndarray  # (E,) probability
    burst: np.ndarray  # (E, 3) enter_bad, leave_bad, loss_in_bad
    has_burst: np.ndarray  # (E,) bool
    blocked: np.ndarray  # (E, K+1) bool: a broadcast stamped k on link e is cut
    down: np.ndarray  # (N, K+1) bool: robot's agent is gone at step k
    restart: np.ndarray  # (N, K+1) bool: a fresh agent starts at step k
    hold_last: np.ndarray  # (N,) bool: a crashed robot keeps its last input (else zero)
    seed: int
    faults: list = field(default_factory=list)  # [(kind, description, start_step, end_step)]

    @functools.cached_property
    def active(self) -> bool:
        """False for a perfect network without faults: the engines then take their fast path."""
        return bool(self.delay.any() or self.jitter.any() or self.loss.any() or self.has_burst.any()
                    or self.blocked.any() or self.down.any())

    @property
    def max_delay(self) -> int:
        return int((self.delay + self.jitter).max()) if self.delay.size else 0

    def uniforms(self, n_broadcasts: int) -> np.ndarray:
        """``(E, B, 3)`` uniform draws per link and broadcast index: loss, jitter, Gilbert-Elliott state."""
        out = np.zeros((len(self.links), n_broadcasts, 3))
        for e, (j, i) in enumerate(self.links):
            rng = np.random.default_rng([self.seed, int(j) + 1, int(i) + 1])
            pair = rng.random((n_broadcasts, 2))  # row b: loss draw, then jitter draw, of broadcast b
            out[e, :, 0], out[e, :, 1] = pair[:, 0], pair[:, 1]
            if self.has_burst[e]:
                out[e, :, 2] = np.random.default_rng([self.seed, int(j) + 1, int(i) + 1, 1]).random(n_broadcasts)
        return out


def step_of(t: float, dt: float) -> int:
    """The step a fault's time t [s] falls on."""
    return int(round(t / dt))


def interval(start: float, end: float | None, dt: float, steps: int) -> tuple[int, int]:
    """The steps ``k0 .. k1-1`` a fault from ``start`` to ``end`` [s] acts on (``end`` None or after the run:
    to its end, ``k1 = K+1``)."""
    k1 = steps + 1 if end is None else min(step_of(min(end, (steps + 1) * dt), dt), steps + 1)
    return step_of(start, dt), k1


def during_run(t: float, what: str, duration: float) -> None:
    """ScenarioError unless a fault's time t [s] (``what``, as the error names it) lies inside the run."""
    if t >= duration:
        raise ScenarioError(f"faults: {what} = {t:g} s is after the run ends (duration {duration:g} s)")


def resolve(net, faults, *, adjacency, dt: float, steps: int, seed: int) -> Network:
    """Validate ``[network]`` and ``[[faults]]`` against the graph and turn them into arrays."""
    lk = graphs.links(adjacency)
    n_links, n_robots = len(lk), adjacency.shape[0]
    index = {(int(j), int(i)): e for e, (j, i) in enumerate(lk)}

    def delay_of(p, where):
        if p.delay_steps is not None and p.delay_ms is not None:
            raise ScenarioError(f"{where}: give delay_steps or delay_ms, not both")
        d = int(round(p.delay_ms / 1000.0 / dt)) if p.delay_ms is not None else p.delay_steps
        if d is not None:
            within(d, f"{where}: delay of {d} steps")
        return d

    def within(n_steps, what):  # a delay longer than the run delivers nothing: a mistake (and arrays of its size)
        if n_steps > steps:
            raise ScenarioError(f"{what} is longer than the run ({steps} steps)")

    base_delay = delay_of(net, "network") or 0
    within(net.jitter_steps, f"network.jitter_steps = {net.jitter_steps}")
    delay = np.full(n_links, base_delay, dtype=np.int64)
    jitter = np.full(n_links, net.jitter_steps, dtype=np.int64)
    loss = np.full(n_links, net.loss)
    burst = np.zeros((n_links, 3))
    has_burst = np.zeros(n_links, dtype=bool)
    if net.burst is not None:
        burst[:] = (net.burst.enter_bad, net.burst.leave_bad, net.burst.loss_in_bad)
        has_burst[:] = True

    def link(j, i, where):
        if not (1 <= j <= n_robots and 1 <= i <= n_robots):
            raise ScenarioError(f"{where}: robots are numbered 1..{n_robots}")
        if (j - 1, i - 1) not in index:
            raise ScenarioError(f"{where}: robot {i} does not receive from robot {j} (no link {j} -> {i})")
        return index[(j - 1, i - 1)]

    for o in net.links:
        e = link(o.from_, o.to, f"network.links from {o.from_} to {o.to}")
        d = delay_of(o, f"network.links from {o.from_} to {o.to}")
        if d is not None:
            delay[e] = d
        if o.jitter_steps is not None:
            within(o.jitter_steps, f"network.links from {o.from_} to {o.to}: jitter_steps = {o.jitter_steps}")
            jitter[e] = o.jitter_steps
        if o.loss is not None:
            loss[e] = o.loss
        if o.burst is not None:
            burst[e] = (o.burst.enter_bad, o.burst.leave_bad, o.burst.loss_in_bad)
            has_burst[e] = True

    blocked = np.zeros((n_links, steps + 1), dtype=bool)
    down = np.zeros((n_robots, steps + 1), dtype=bool)
    restart = np.zeros((n_robots, steps + 1), dtype=bool)
    hold_last = np.zeros(n_robots, dtype=bool)
    described = []
    duration = steps * dt

    for f in faults:
        if f.kind in ("cut", "partition"):
            if f.start is None or f.end is None or not f.end > f.start:
                raise ScenarioError(f"faults: a {f.kind} needs start < end [s]")
            during_run(f.start, f"a {f.kind}'s start", duration)
            k0, k1 = interval(f.start, f.end, dt, steps)
            if f.kind == "cut":
                if f.from_ is None or f.to is None:
                    raise ScenarioError("faults: a cut needs from and to")
                e = link(f.from_, f.to, f"faults: cut from {f.from_} to {f.to}")
                blocked[e, k0:k1] = True
                described.append(("cut", f"link {f.from_}->{f.to}", k0, k1))
            else:
                groups = f.groups or []
                flat = [r for g in groups for r in g]
                if len(groups) < 2 or len(flat) != len(set(flat)) or not all(1 <= r <= n_robots for r in flat):
                    raise ScenarioError(f"faults: a partition needs two or more disjoint groups of robots 1..{n_robots}")
                group_of = {r - 1: g for g, members in enumerate(groups) for r in members}
                for e, (j, i) in enumerate(lk):
                    gj, gi = group_of.get(int(j)), group_of.get(int(i))
                    if gj is not None and gi is not None and gj != gi:
                        blocked[e, k0:k1] = True
                described.append(("partition", f"groups {groups}", k0, k1))
        else:
            if f.robot is None or f.at is None:
                raise ScenarioError("faults: a crash needs robot and at [s]")
            if not 1 <= f.robot <= n_robots:
                raise ScenarioError(f"faults: crash robot {f.robot}: robots are numbered 1..{n_robots}")
            if f.restart is not None and not f.restart > f.at:
                raise ScenarioError(f"faults: crash of robot {f.robot}: restart must come after at")
            during_run(f.at, f"crash of robot {f.robot}: at", duration)
            k0, k1 = interval(f.at, f.restart, dt, steps)
            down[f.robot - 1, k0:k1] = True
            if k1 <= steps:
                restart[f.robot - 1, k1] = True
            hold_last[f.robot - 1] = f.policy == "last"
            described.append(("crash", f"robot {f.robot}", k0, k1))
    return Network(links=lk, delay=delay, jitter=jitter, loss=loss, burst=burst, has_burst=has_burst,
                   blocked=blocked, down=down, restart=restart, hold_last=hold_last, seed=seed, faults=described)
