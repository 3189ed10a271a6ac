"""The realtime clock (docs/guide/launch.md): the plant integrates on the wall clock at dt with the newest input of each agent.

Step k is due at ``t0 + k·dt`` (:class:`etswarm.engine.realtime.DeadlineClock`); the
main thread sleeps between steps, the callbacks only keep the newest report of
each agent. A few times a second, off the step's critical path, the supervisor
looks for silent agents and brings fresh ones in.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from etswarm.errors import RunAborted
from etswarm.maths import actuator, noise
from etswarm.engine import realtime
from etswarm.runtime import stopping
from etswarm.network import links as netlinks

HOUSEKEEPING_S = 0.02  # supervision at most this often [s]


class RealtimeClock:
    """Steps a distributed run on the wall clock; the plant's parts it drives are handed in."""

    def __init__(self, scn, run, reports, steps, outbox, presence, supervisor, intake, *, agent_timeout: float,
                 bar=None, clock=None):
        self.scn, self.run, self.reports, self.steps = scn, run, reports, steps
        self.outbox, self.presence, self.sup, self.intake, self.bar = outbox, presence, supervisor, intake, bar
        self.agent_timeout = agent_timeout
        self.clock = clock  # realtime.DeadlineClock, made when the loop starts unless given
        self.late = np.zeros(scn.n_robots, dtype=np.int64)  # inputs that arrived after their step was integrated
        self.noise_on, _, self.act = noise.arrays(scn)  # actuator noise, the batch engine's draws
        self.faults = scn.actuator.arrays() if scn.actuator is not None and scn.actuator.any else None
        self.ids = np.arange(scn.n_robots, dtype=np.int64)
        self.ready = threading.Event()  # every step-0 report is in
        self.medium = None  # a shared channel (etswarm.engine.channel.SharedChannel): the plant arbitrates it
        self.nobody = np.zeros(scn.n_robots, dtype=np.bool_)

    def on_report(self, kind: str, report) -> bool:
        """Keep the newest report of each agent (lock held); True if it was taken."""
        run, pr, rep = self.run, self.presence, self.reports
        sender, step = report[0], report[1]
        i = sender - 1
        if kind == "init":
            if run.phase == "init" and step == 0 and sender not in rep.got:
                rep.take(report, kind="init")
                if len(rep.got) == self.scn.n_robots:
                    self.ready.set()
                return True
            if sender in pr.joining:  # a fresh agent of a crash fault has joined
                rep.take(report, accumulate=True, kind="init")
                self.sup.joined(sender, run.step)
                return True
            return False
        if run.phase not in ("running", "bye") or sender in pr.awaiting or sender in pr.joining:
            return False
        if step > run.step:  # a report of a state not sent yet
            self.intake.reject("future", who=sender)
            return False
        if realtime.is_late(step, run.step):
            self.late[i] += 1
        rep.take(report, accumulate=True)
        if run.phase == "bye":  # the last step is recorded already; a broadcast reported after it still counts
            self.steps.late_broadcast(i)
        return True

    def wait_ready(self) -> None:
        """Main thread: wait for every agent's step-0 report (its trigger at t = 0)."""
        deadline = time.monotonic() + self.agent_timeout
        while not self.ready.wait(0.05):
            stopping.check()
            if self.run.done.is_set():
                raise RunAborted(self.run.error, self.run.missing)
            if time.monotonic() > deadline:
                with self.run.lock:
                    missing = sorted(set(self.presence.every_robot) - set(self.reports.got))
                raise RunAborted(f"agents {missing} never reported step 0", missing)

    def run_loop(self) -> None:
        """Main thread, after start-up: integrate on the wall clock until the last step (or a failure)."""
        scn, run, rep, pr, sup = self.scn, self.run, self.reports, self.presence, self.sup
        self.wait_ready()
        clk = self.clock = self.clock or realtime.DeadlineClock(scn.dt)
        with run.lock:
            rep.next_step()
            self.steps.record(0, run.x)  # before the clock starts
            frames0 = self._medium(0)
            rep.fired[:] = False
            run.phase = "running"
            run.t_loop = clk.start()
            run.cpu0 = time.process_time()
            rep.last_input[:] = run.t_loop
            self.outbox.send("state", 0, run.x, rep.counts, frames=frames0)
        clk.done(0)
        next_house = 0.0
        gone = np.zeros(scn.n_robots, dtype=np.bool_)
        for k in range(1, scn.steps + 1):
            clk.wait(k)
            stopping.check()
            with run.lock:
                if run.phase != "running":
                    break
                u = rep.u.copy()
                if pr.any_down:  # crashed (or not rejoined yet): the crash policy, no broadcasts
                    for i in range(scn.n_robots):
                        gone[i] = pr.absent(i, k - 1) or (i + 1) in pr.joining
                    netlinks.apply_crash_policy(u, gone, pr.hold_last, rep.u)
                    rep.silence(gone)
                if self.noise_on:
                    noise.actuate(u, self.act[k - 1], gone)
                if self.faults is not None:  # what the robots' actuators make of it (etswarm.maths.actuator)
                    actuator.apply(k - 1, self.ids, u, *self.faults)
                run.integrate(k - 1, u)
                run.step = k
                if run.left_bound(k):
                    break
                pr.awaiting.update(pr.back_at(k))
                frames = self._medium(k)
                if k < scn.steps:
                    self.outbox.send("state", k, run.x, rep.counts, frames=frames)
                else:
                    run.loop_ended()
                    run.phase = "bye"
                    self.outbox.stop(k, rep.counts, run.x, frames=frames)
                    run.bye_deadline = time.monotonic() + 5.0
                self.steps.record(k, run.x)
                rep.fired[:] = False
            if clk.done(k) and self.steps.viz is not None:
                self.steps.viz.deadline_miss(k, clk.last_late_s * 1e3)
            if self.bar is not None:  # (it takes a call at most 10 times a second)
                self.bar(k + 1, scn.steps + 1)
            now = time.monotonic()
            if now >= next_house:  # supervision, off the step's critical path
                next_house = now + HOUSEKEEPING_S
                sup.start_queued()
                with run.lock:
                    sup.check_realtime(k, now, rep.last_input)

    def _medium(self, k: int):
        """A shared channel's step k on the wall clock (lock held): the broadcasts reported since the last step
        queue their frames (stamped as their agents stamped them), and the stamps it delivers at k come back."""
        if self.medium is None:
            return None
        rep = self.reports
        for i, stamp in rep.broadcasts_since:  # (an agent ahead of the clock may report two in one step)
            self.medium.enqueue(i, stamp, rep.xhat[i])
        rep.broadcasts_since.clear()
        if k == 0:  # the agents' inits: their broadcasts of step 0
            return self.medium.step(0, rep.fired, rep.xhat, self.run.x, stamps=rep.fired_stamp)
        return self.medium.step(k, self.nobody, rep.xhat, self.run.x)

    def figures(self, intake) -> tuple[dict, dict]:
        """``summary.json`` fields of a realtime run, and the latency samples for ``timeseries.npz``."""
        per_link, ages = {}, []
        arrays = [*intake.final_arrays.values(), *(a for ms in intake.crash_arrays.values() for a in ms)]
        for meta_arrays in arrays:
            for name, a in meta_arrays.items():
                if name == "age_ms":
                    ages.append(np.asarray(a))
                elif name.startswith("latency_ms "):  # a crashed agent and its successor share a link
                    per_link.setdefault(name.split(" ", 1)[1], []).append(np.asarray(a))
        per_link = {k: np.concatenate(v) for k, v in per_link.items()}
        lat = realtime.latency_report(per_link)
        age = realtime.stats(np.concatenate(ages) if ages else np.zeros(0))  # information_age_ms
        clock = self.clock.report() if self.clock is not None else {"count": 0, "steps": 0, "worst_late_ms": 0.0}
        names = sorted(per_link, key=realtime.link_order)
        series = {}
        if names:
            series["latency_ms"] = np.concatenate([per_link[n] for n in names])
            series["latency_link"] = np.concatenate(
                [np.tile([int(x) for x in n.split("->")], (per_link[n].size, 1)) for n in names]).astype(np.int64)
        fields = {
            "deadline_misses": clock,
            "latency_ms": lat,
            "information_age_ms": age,
            "late_inputs": int(self.late.sum()),
            "late_inputs_per_agent": {str(i + 1): int(c) for i, c in enumerate(self.late)},
            "dt": self.scn.dt,
        }
        return fields, series
