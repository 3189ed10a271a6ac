"""The lockstep clock (docs/guide/launch.md): a step ends when every agent present has reported it; then the plant integrates.

Each tick runs in the callback of the report that completes it (under the
run's lock, no thread hand-off): integrate with the crash policy, send the
next tick (or the stop), record the step. At a crash fault's restart step
simulated time pauses while the main thread brings the fresh agent in.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from etswarm.maths import actuator, noise
from etswarm.network import links as netlinks


class LockstepClock:
    """Steps a distributed run in lockstep; the plant's parts it drives are handed in."""

    def __init__(self, scn, run, reports, steps, outbox, presence, supervisor, intake, bar=None):
        self.scn, self.run, self.reports, self.steps = scn, run, reports, steps
        self.outbox, self.presence, self.sup, self.intake, self.bar = outbox, presence, supervisor, intake, bar
        self.noise_on, _, self.act = noise.arrays(scn)  # actuator noise, the batch engine's draws
        self.faults = scn.actuator.arrays() if scn.actuator is not None and scn.actuator.any else None
        self.ids = np.arange(scn.n_robots, dtype=np.int64)
        self.nobody = np.zeros(scn.n_robots, dtype=np.bool_)
        self.restarting = None  # robot whose fresh agent is joining (main thread)
        self.restart_queue: list = []
        self.resume = threading.Event()  # that agent's init report is in
        self.medium = None  # a shared channel (etswarm.engine.channel.SharedChannel): the plant arbitrates it

    def on_report(self, kind: str, report) -> bool:
        """A report (values of :func:`etswarm.wire.layout.input_layout`) of ``kind`` init or input (lock held);
        True if it was taken."""
        run = self.run
        sender, step = report[0], report[1]
        if run.phase == "restart":
            if kind == "init" and sender == self.restarting:
                self.reports.take(report, kind="init")
                self.resume.set()
                return True
            return False  # simulated time is paused
        if kind != run.phase or step != run.step or sender in self.reports.got:
            self.intake.reject("stale", who=sender)
            return False
        expected = self.presence.expected(step)
        if sender not in expected:
            self.intake.reject("stale", who=sender)
            return False
        self.reports.take(report, kind=kind)
        if len(self.reports.got) == len(expected):
            self.tick()
        return True

    def tick(self) -> None:
        """Every report of ``run.step`` is in: integrate, send the next tick, then record (lock held)."""
        run, rep, pr = self.run, self.reports, self.presence
        rep.next_step()
        run.last_progress = time.monotonic()
        if run.phase == "init":
            run.phase = "input"
            run.loop_started()
            k = 0
        else:
            u = rep.u
            gone = pr.gone(run.step) if pr.any_down else self.nobody
            if pr.any_down:  # a crashed robot follows the crash policy; its agent broadcasts nothing
                u = rep.u.copy()
                netlinks.apply_crash_policy(u, gone, pr.hold_last, rep.u)
                rep.silence(gone)
            if self.noise_on:  # the inputs as the robots apply them
                u = u.copy() if u is rep.u else u
                noise.actuate(u, self.act[run.step], gone)
            if self.faults is not None:  # and what their actuators make of them (etswarm.maths.actuator)
                u = u.copy() if u is rep.u else u
                actuator.apply(run.step, self.ids, u, *self.faults)
            run.integrate(run.step, u)
            run.step = k = run.step + 1
            if run.left_bound(k):
                return
            back = pr.back_at(k)
            if back:
                self.restarting = back[0]
                self.restart_queue = back
                run.phase = "restart"  # simulated time pauses while the main thread brings a fresh agent
                run.wake.set()
                return
        self.advance_to(k)
        if self.bar is not None:  # (it takes a call at most 10 times a second)
            self.bar(k + 1, self.scn.steps + 1)

    def advance_to(self, k: int) -> None:
        """Send tick k (or, at the last step, the stop) and record step k (lock held). On a shared channel the
        medium's step k comes first: who fired at k (the reports just in) queue their frames, and the tick
        says which frames it delivers at k."""
        run, rep = self.run, self.reports
        frames = None if self.medium is None else self.medium.step(k, rep.fired, rep.xhat, run.x)
        if k < self.scn.steps:
            self.outbox.send("state", k, run.x, rep.counts, frames=frames)
        else:
            run.loop_ended()
            run.phase = "bye"
            self.outbox.stop(k, rep.counts, run.x, frames=frames)
            run.bye_deadline = time.monotonic() + 5.0
        self.steps.record(k, run.x)

    def restart(self) -> None:
        """Main thread, simulated time paused: bring back each robot due at this step, then go on."""
        run = self.run
        k = run.step
        for robot in self.restart_queue:
            with run.lock:
                self.restarting = robot
                self.resume.clear()
            if not self.sup.bring_back(robot, k, self.resume):
                return
        with run.lock:
            self.restarting = None
            self.restart_queue = []
            run.phase = "input"
            self.reports.next_step()
            run.last_progress = time.monotonic()
            self.advance_to(k)
