"""The plant's current step, shared by both clocks: the run's phase, this tick's reports and their recording.

:class:`RunState` is what every part of the plant reads (phase, step, true
positions, how the run ends) under one lock; :class:`TickReports` holds what
the agents reported for the current step; :class:`StepRecorder` records a
step from the plant's positions and those reports into the run's
:class:`etswarm.engine.record.Recorder` (the batch engine's) and the live viewer.
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from etswarm.wire import layout
from etswarm.engine import record, robots as robot_setup
from etswarm.network import links as netlinks

logger = logging.getLogger(__name__)

REC_CHUNK = 64  # ticks handed to the compiled recorder per call


class RunState:
    """Phase, step and true positions of a distributed run, and how it ends; ``lock`` guards all of it.

    Phases: ``startup`` -> ``init`` -> ``input`` (lockstep) or ``running`` (realtime), ``restart``
    (lockstep: simulated time paused for a fresh agent), ``bye`` (final reports), then ``done`` or
    ``failed``, and ``closed`` once the run folder is being written.
    """

    def __init__(self, scn):
        self.scn = scn
        self.lock = threading.Lock()
        self.phase = "startup"
        self.step = 0
        self.x = scn.x0.copy()  # true positions [m] (robots that are not points: their controlled points)
        self.bodies = robot_setup.bodies(scn)  # their own model (etswarm.engine.robots), or None
        self.done = threading.Event()
        self.wake = threading.Event()  # the main thread has something to do
        self.error: str | None = None
        self.missing: list = []
        self.last_progress = time.monotonic()
        self.bye_deadline = float("inf")
        self.t_loop = None  # monotonic time of the first tick
        self.cpu0 = 0.0
        self.startup_s = None
        self.loop_s = None
        self.loop_cpu_s = None
        self.bound = scn.divergence_bound_m
        self.diverged_at: int | None = None

    def integrate(self, k: int, u) -> None:
        """The robots' step from k to k+1 under the applied inputs ``u`` (N, n) [m/s] (lock held)."""
        if self.bodies is None:
            self.x += self.scn.dt * u
        else:
            self.bodies.step(k, u, self.x)

    def fail(self, reason: str, missing) -> None:
        """End the run as failed (the first reason wins), naming the agents to blame (lock held)."""
        if self.error is None:
            self.error, self.missing = reason, list(missing)
            self.phase = "failed"
            self.done.set()
            self.wake.set()

    def finish(self) -> None:
        """Every final report is in (lock held)."""
        self.phase = "done"
        self.done.set()
        self.wake.set()

    def left_bound(self, k: int) -> bool:
        """Whether the positions of step k left the scenario's bound (the run diverged): then the run fails,
        saying where (lock held)."""
        if np.abs(self.x).max() <= self.bound:  # (False for NaN)
            return False
        self.diverged_at = k
        self.fail(record.diverged(self.scn, k)["message"], [])
        return True

    def loop_started(self) -> None:
        self.t_loop = time.monotonic()
        self.cpu0 = time.process_time()

    def loop_ended(self) -> None:
        self.loop_s = time.monotonic() - self.t_loop
        self.loop_cpu_s = time.process_time() - self.cpu0


class TickReports:
    """What the agents reported for the current step, row i for robot i+1.

    A report is the values of :func:`etswarm.wire.layout.input_layout`: sender, step, seq, the raw bytes of
    ``u`` and ``xhat``, count, fired, missed, delta_norm, threshold.
    """

    def __init__(self, n_robots: int, dims: int, recorder=None):
        self.got: dict = {}  # robots whose report of this step is in
        # a detecting run: each input report's residual norms and alarm go straight into the record, at the
        # report's own step (the other values are the next step's)
        self.detect = recorder if recorder is not None and recorder.detect else None
        self.u = np.zeros((n_robots, dims))  # inputs [m/s]
        self.xhat = np.zeros((n_robots, n_robots, dims))  # estimates [m]
        self.fired = np.zeros(n_robots, dtype=np.bool_)
        self.dn = np.zeros(n_robots)
        self.thr = np.zeros(n_robots)
        self.missed = np.zeros(n_robots, dtype=np.int64)  # per agent, as it last reported
        self.missed_base = np.zeros(n_robots, dtype=np.int64)  # what crashed predecessors had counted
        self.counts = np.zeros(n_robots, dtype=np.int64)  # broadcasts per robot so far
        self.fired_stamp = np.zeros(n_robots, dtype=np.int64)  # the stamp of each robot's latest broadcast
        # realtime on a shared channel: (robot, stamp) of every broadcast reported since the last step (the
        # plant sets it to a list then)
        self.broadcasts_since: list | None = None
        self.last_input = np.zeros(n_robots)  # monotonic time of each agent's latest report
        self.taken = 0  # reports taken in all
        # the rows as bytes: a report's raw arrays are copied in as they are
        self._u_rows = [memoryview(row).cast("B") for row in self.u]
        self._xhat_rows = [memoryview(row).cast("B") for row in self.xhat]

    def take(self, report, *, accumulate: bool = False, kind: str = "input") -> None:
        """Keep an agent's report (of ``kind`` init or input); ``accumulate``: broadcasts since the last record
        add up (realtime)."""
        sender, step, _, u, xhat, count, fired, missed, dn, thr = report[:layout.REPORT_BASE]
        i = sender - 1
        if self.detect is not None and kind == "input":  # (an init report has run no step yet)
            residual, alarm = report[layout.REPORT_BASE:]
            self.detect.set_detection(step, i, np.frombuffer(residual), alarm)
        self.got[sender] = True
        self._u_rows[i][:] = u
        self._xhat_rows[i][:] = xhat
        self.fired[i] = (self.fired[i] or fired) if accumulate else fired
        if fired:  # an input report of step k announces the broadcast of k + 1, an init its own step's
            self.fired_stamp[i] = step + 1 if kind == "input" else step
            if accumulate and self.broadcasts_since is not None:
                self.broadcasts_since.append((i, int(self.fired_stamp[i])))
        self.last_input[i] = time.monotonic()
        self.dn[i] = dn
        self.thr[i] = thr
        self.counts[i] = count
        self.missed[i] = self.missed_base[i] + missed
        self.taken += 1

    def agent_died(self, robot: int) -> None:
        """1-based ``robot``'s agent sent its last report before dying (a crash fault): its successor counts
        its missed messages from where it left off."""
        self.missed_base[robot - 1] = self.missed[robot - 1]

    def silence(self, gone) -> None:
        """The agents ``gone`` (a mask) broadcast nothing this step."""
        netlinks.silence(gone, self.fired, self.dn, self.thr)

    def next_step(self) -> None:
        self.got = {}


class StepRecorder:
    """Records step k (docs/how-it-is-computed.md: after sub-step 1, before sub-step 4) from the plant's positions and the tick's
    reports, into the run's :class:`etswarm.engine.record.Recorder` and the live viewer.

    Steps are copied into a chunk the compiled recorder takes every :data:`REC_CHUNK` steps, at the last
    step and before a frame of the live recording.
    """

    def __init__(self, scn, recorder, reports: TickReports, viz=None, bodies=None):
        self.scn, self.rec, self.reports, self.viz = scn, recorder, reports, viz
        self.bodies = bodies  # robots that are not points (etswarm.engine.robots.Bodies), or None
        n, dims = scn.n_robots, scn.dims
        self.xs = np.zeros((REC_CHUNK, n, dims))
        self.xhats = np.zeros((REC_CHUNK, n, n, dims))
        self.fireds = np.zeros((REC_CHUNK, n), dtype=np.bool_)
        self.dns = np.zeros((REC_CHUNK, n))
        self.thrs = np.zeros((REC_CHUNK, n))
        self.kept = 0
        net = scn.network
        self.net_active = net.active
        self.links_to_crashing = [(int(j), int(i)) for j, i in net.links if net.down[i].any()]
        self.nobody = 0  # broadcasts sent to an agent that was gone, so far
        self.viz_k = -1  # the last step the recording has a frame of
        self.medium = None  # a shared channel (etswarm.engine.channel.SharedChannel): its load in the recording
        self.flush()  # (nothing yet) loads the compiled recorder now, not in the middle of the run

    def record(self, k: int, x) -> None:
        r, rep = self.kept, self.reports
        self.xs[r] = x
        self.xhats[r] = rep.xhat
        self.fireds[r] = rep.fired
        self.dns[r] = rep.dn
        self.thrs[r] = rep.thr
        self.kept = r + 1
        self.rec.set_counts(rep.counts)
        if self.net_active:  # messages lost per step, for the plot (the receivers count on receipt)
            net = self.scn.network
            for j, i in self.links_to_crashing:  # only links whose receiver ever goes down
                if (net.down[i, k] or net.restart[i, k]) and rep.fired[j]:
                    self.nobody += 1
            self.rec.set_missed(k, int(rep.missed.sum()) + self.nobody)
        frame = self.viz is not None and (k % self.viz.every == 0 or k == self.scn.steps)
        if r + 1 == REC_CHUNK or k == self.scn.steps or frame:
            self.flush()
        if frame:
            cen, form, est = self.rec.step_errors(k)
            # the broadcasts of every step since the last frame: the recording shows each one on its links
            since = slice(self.viz_k + 1, k + 1)
            self.viz.plant_frame(k, x, self.rec.s1d[k], cen, form, est, self.rec.fired_hist[since], rep.counts,
                                 xhat=rep.xhat, dn_since=self.rec.dn_hist[since], thr_since=self.rec.thr_hist[since],
                                 heading=self._heading(k))
            if self.medium is not None:  # (its step k is done: the clock ran it before sending tick k)
                m = self.medium.state
                self.viz.channel_frames([k], m.busy, m.started, m.collided)
            if self.rec.detect and k > 0:  # (an agent's residual of step k comes with its report of k: the next)
                done = slice(self.viz_k, k)
                self.viz.detection_frame(k - 1, self.rec.res_hist[k - 1], self.rec.alarm_hist[done],
                                         max(self.viz_k, 0))
            self.viz_k = k

    def _heading(self, k: int):
        """(N,) each robot's heading at step k [rad], if its model has one."""
        b = self.bodies
        if b is None or b.setup.heading is None:
            return None
        return b.state[k, :, b.setup.heading]

    def flush(self) -> None:
        """Hand the kept steps to the compiled recorder."""
        self.rec.record(self.kept, self.xs, self.xhats, self.fireds, self.dns, self.thrs)
        self.kept = 0

    def late_broadcast(self, robot: int) -> None:
        """0-based ``robot`` reported a broadcast after the last step was recorded (realtime): it counts."""
        if self.reports.fired[robot]:
            self.rec.mark_fired(self.scn.steps, robot)
        self.rec.set_counts(self.reports.counts)
