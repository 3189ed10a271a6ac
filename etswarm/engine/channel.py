"""A run's shared medium as both engines hold it: its state, its checks, its step where the agents run elsewhere, and its part of the records.

The batch engine's kernel steps the medium itself (:func:`etswarm.engine.batch._step_range` inlines
:mod:`etswarm.network.medium`'s calls); the plant's lockstep clock calls :meth:`SharedChannel.step` once a
tick, the same calls in the same order, so the two give the same medium bit for bit.
"""

from __future__ import annotations

import numpy as np

from etswarm import scenario
from etswarm.network import medium as shared
from etswarm.network.channel import Medium


class SharedChannel:
    """The medium of a run of ``scn`` on the graph ``links`` (E, 2), each broadcast a frame of ``frame_bytes``."""

    def __init__(self, scn, frame_bytes: int, links):
        self.scn, self.links, self.frame_bytes = scn, np.asarray(links), frame_bytes
        c = scn.model.channel
        problem = Medium.of(c, frame_bytes).problem()  # (before a medium that cannot work is built)
        if problem:
            raise scenario.ScenarioError(f"{scn.source}: {problem}")
        self.state = shared.state(c, frame_bytes=frame_bytes, dt=scn.dt, n_steps=scn.steps, n_robots=scn.n_robots,
                                  dims=scn.dims, links=self.links, seed=scn.seed)
        e = len(self.links)
        self.frames = np.full(e, -1, dtype=np.int64)
        self._held = np.zeros((e, scn.n_robots, scn.dims))  # (the plant holds nothing: the agents do)
        self._held_stamp = np.full(e, -1, dtype=np.int64)
        self._stamps = np.zeros(scn.n_robots, dtype=np.int64)

    def kernel_args(self) -> tuple:
        return self.state.kernel_args()

    def step(self, k: int, fired, xhat, x, stamps=None) -> np.ndarray:
        """Step k where the agents run elsewhere: who ``fired`` (N,), their estimates ``xhat`` (N, N, n), the
        steps they broadcast them at ``stamps`` (N,) (default k: lockstep), the robots at ``x`` (N, n) [m];
        returns each link's stamp the medium delivers at k (-1: none)."""
        if stamps is None:
            self._stamps[:] = k
            stamps = self._stamps
        shared.plant_step(k, self.scn.steps, np.ascontiguousarray(fired, dtype=np.bool_), stamps, xhat, x,
                          self.frames, self._held, self._held_stamp, *self.state)
        return self.frames

    def enqueue(self, robot: int, stamp: int, value) -> None:
        """0-based ``robot`` broadcast its estimate ``value`` (N, n) stamped ``stamp``: its frame waits for the
        medium (the realtime clock: each broadcast reported since the last step, in order)."""
        m = self.state
        shared.enqueue(robot, stamp, np.ascontiguousarray(value), m.mac, m.cw, m.keys, m.draws, m.out_ptr,
                       m.out_links, m.queue, m.q_val, m.q_stamp, m.counter, m.counters)

    def warm_up(self) -> None:
        """Load (or compile) the medium's step now, on a medium of its own, not at the run's first tick."""
        n = self.scn.n_robots
        probe = SharedChannel(self.scn, self.frame_bytes, self.links)
        probe.enqueue(0, 0, np.zeros((n, self.scn.dims)))
        probe.step(0, np.zeros(n, dtype=np.bool_), np.zeros((n, n, self.scn.dims)), self.scn.x0)

    def accounting(self) -> dict:
        """``summary.json``'s ``network`` on a shared medium: every frame's fate per link, and the totals."""
        return {**shared.accounting(self.state, self.links), "faults": []}

    def summary(self, steps_done: int) -> dict:
        """``summary.json``'s ``channel``: the frame, each robot's frames and airtime, the busy and collision
        fractions over the steps done."""
        m, c = self.state, self.scn.model.channel
        n = max(1, min(steps_done, self.scn.steps))
        T = float(m.fp[shared.AIRTIME])
        started = int(m.started.sum())
        return {"kind": "shared", "mac": c.mac, "bitrate_bps": c.bitrate_bps, "frame_airtime_s": T,
                "range_m": c.range_m, "path_loss": c.path_loss.model_dump() if c.path_loss is not None else None,
                "frames_sent": [int(v) for v in m.tx_frames], "airtime_s": [float(v) * T for v in m.tx_frames],
                "busy_fraction": float(m.busy[:n].mean()),
                "collision_fraction": float(m.collided.sum() / started) if started else 0.0}

    def series(self, steps_done: int) -> dict:
        """The medium's arrays of ``timeseries.npz`` (K+1,) over the steps done."""
        n, m = steps_done, self.state
        return {"channel_busy": m.busy[:n].copy(), "channel_frames": m.started[:n].copy(),
                "channel_collided": m.collided[:n].copy()}
