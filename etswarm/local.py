"""One agent's share of SPEC §3, for the agent process: pure computation, no I/O.

The same :mod:`etswarm.observer`, :mod:`etswarm.controller` and
:mod:`etswarm.trigger` functions the batch engine runs, called with a batch of
one agent (M = 1). Robot numbers here are 0-based.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from etswarm import graph as graphs
from etswarm import trigger as triggers
from etswarm.analysis import Design
from etswarm.observer import advance


@njit(cache=True, error_model="numpy")
def _tick(k, dt, kind, params, n_robots, ko, k1, k2, s1, s2, s1d, s1d_dot, offsets, ids, in_ptr,
          xhat, last, held, x_own, u, x_next, fired, dnorm, thr):
    """Sub-steps 3-4 of step k, then sub-step 1 of step k+1, for one agent (M = 1).

    ``x_next = x_own + dt u`` is the plant's own Euler step (the same bits), so
    the trigger of k+1 sees the position the plant will send.
    """
    advance(xhat, ids, x_own, held, in_ptr, s1d[k], s1d_dot[k], offsets, k1, k2, s1, s2, ko, dt, u)
    _, nr, dims = xhat.shape
    for d in range(dims):
        x_next[0, d] = x_own[0, d] + dt * u[0, d]
    triggers.evaluate(kind, k + 1, (k + 1) * dt, xhat, last, ids, x_next, n_robots, params, fired, dnorm, thr)
    if fired[0]:
        for j in range(nr):
            for d in range(dims):
                last[0, j, d] = xhat[0, j, d]


class LocalAgent:
    """Agent ``robot`` (0-based): its estimate of the team, its held neighbour values and its trigger.

    The agent knows only its in-neighbours (ascending, the order in which the
    consensus sum is taken) and the design quantities it was handed.
    """

    def __init__(self, scn, robot: int, dsg: Design):
        self.scn = scn
        self.robot = robot
        dims = scn.dims
        self.in_neighbours = graphs.in_neighbours(scn.adjacency, robot)  # 0-based, ascending
        deg = len(self.in_neighbours)
        self.slot = {int(j): s for s, j in enumerate(self.in_neighbours)}
        self.s1d, self.s1d_dot = (np.ascontiguousarray(a) for a in scn.desired_centroid(scn.times()))
        self.kind = triggers.KIND_CODES[scn.trigger.kind]
        self.params = triggers.parameters(scn.trigger, lambda_m=dsg.lambda_M, mu=dsg.mu)
        self.ids = np.array([robot], dtype=np.int64)
        self.in_ptr = np.array([0, deg], dtype=np.int64)
        self.xhat = np.ascontiguousarray(scn.xhat0[robot:robot + 1]).copy()  # (1, N, n)
        self.last = self.xhat.copy()
        self.held = np.ascontiguousarray(scn.xhat0[self.in_neighbours]).copy()  # (deg, N, n)
        self.x_own = np.zeros((1, dims))

        self.fired = np.zeros(1, dtype=np.bool_)
        self.dnorm = np.zeros(1)
        self.thr = np.zeros(1)
        self.u = np.zeros((1, dims))
        self.x_next = np.zeros((1, dims))
        self.broadcasts = 0

    def warm_up(self) -> None:
        """Load the compiled kernels now (numba loads each from its cache on first call, which takes a while)."""
        probe = LocalAgent.__new__(LocalAgent)
        probe.__dict__ = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        probe.trigger(0, self.scn.x0[self.robot])
        probe.tick(0, self.scn.x0[self.robot])

    def trigger(self, k: int, x_own) -> bool:
        """Sub-step 1 at step k with measured own position ``x_own`` [m]; True if it broadcasts ``self.xhat[0]``."""
        self.x_own[0] = x_own
        triggers.evaluate(self.kind, k, k * self.scn.dt, self.xhat, self.last, self.ids, self.x_own,
                          self.scn.n_robots, self.params, self.fired, self.dnorm, self.thr)
        if self.fired[0]:
            self.last[:] = self.xhat
            self.broadcasts += 1
        return bool(self.fired[0])

    def hold(self, sender: int, value) -> None:
        """Sub-step 2: ``value`` (N, n) from 0-based in-neighbour ``sender`` becomes usable."""
        self.held[self.slot[sender]] = value

    def step(self, k: int, x_own) -> np.ndarray:
        """Sub-steps 3-4 at step k: returns the applied input ``u_i(k)`` [m/s] and advances the estimate."""
        scn = self.scn
        self.x_own[0] = x_own
        advance(self.xhat, self.ids, self.x_own, self.held, self.in_ptr, self.s1d[k], self.s1d_dot[k], scn.offsets,
                scn.k1, scn.k2, float(scn.s1), float(scn.s2), scn.ko, scn.dt, self.u)
        return self.u[0].copy()

    def tick(self, k: int, x_own) -> tuple[np.ndarray, bool]:
        """Sub-steps 3-4 at step k, then the trigger of step k+1 at the position the plant will integrate.

        Returns ``(u_i(k), fired at k+1)``; one compiled call per tick.
        """
        scn = self.scn
        self.x_own[0] = x_own
        _tick(k, scn.dt, self.kind, self.params, scn.n_robots, scn.ko, scn.k1, scn.k2, float(scn.s1), float(scn.s2),
              self.s1d, self.s1d_dot, scn.offsets, self.ids, self.in_ptr, self.xhat, self.last, self.held,
              self.x_own, self.u, self.x_next, self.fired, self.dnorm, self.thr)
        fired = bool(self.fired[0])
        if fired:
            self.broadcasts += 1
        return self.u[0], fired
