"""The plant's agent supervisor: who is there, who went silent, and fresh agents for crash faults (docs/guide/launch.md, §9).

It keeps the agents' presence (liveliness), reads the crash schedule
(:attr:`etswarm.network.schedule.Network.down` / ``restart``), decides when a missing
agent ends the run and whom to blame, and brings back a crashed robot's
agent: started ahead of time asleep (``--standby``), woken when the crash is
seen, joined once it hears its in-neighbours. Process start-up is injected
(``popen``), so its decisions are testable without processes or Zenoh.
"""

from __future__ import annotations

import json
import logging
import subprocess
import time

import numpy as np

from etswarm.runtime import stopping

logger = logging.getLogger(__name__)


class Presence:
    """Who should be there at each step: the crash schedule, and (realtime) the fresh agents not yet back.

    Read by the outbox (whom to send to), the clocks (whose report a step waits for, the crash policy)
    and the supervisor; ``awaiting`` and ``joining`` are the supervisor's to change.
    """

    def __init__(self, scn):
        self.n = scn.n_robots
        self.steps = scn.steps
        net = scn.network
        self.down, self.restart_at, self.hold_last = net.down, net.restart, net.hold_last
        self.any_down = bool(net.down.any())
        self.restart_steps = set(np.flatnonzero(net.restart.any(axis=0)).tolist())
        self.every_robot = list(range(1, self.n + 1))
        self.awaiting: set = set()  # realtime: robots due back whose fresh agent has not joined yet
        self.joining: dict = {}  # realtime: robot -> monotonic time its fresh agent was sent init

    def expected(self, k: int) -> list:
        """Robots (1-based) whose agent reports at step k (not crashed then)."""
        if not self.any_down:
            return self.every_robot
        return [i for i in range(1, self.n + 1) if not self.down[i - 1, k]]

    def scheduled_down(self, robot: int, k: int) -> bool:
        """Whether 1-based ``robot``'s agent is scheduled to be gone at step k or k+1."""
        row = self.down[robot - 1]
        return bool(row[min(k, row.size - 1)] or row[min(k + 1, row.size - 1)])

    def absent(self, i: int, step: int) -> bool:
        """Whether 0-based robot ``i`` has no agent at ``step``: crashed, or (realtime) not rejoined yet."""
        return bool(self.down[i, step]) or (i + 1) in self.awaiting

    def gone(self, k: int) -> np.ndarray:
        """Mask of robots without an agent at step k, for the crash policy (lockstep)."""
        return self.down[:, k]

    def back_at(self, k: int) -> list:
        """Robots (1-based) whose fresh agent is due at step k."""
        if k not in self.restart_steps or k > self.steps:
            return []
        return [i + 1 for i in range(self.n) if self.restart_at[i, k]]


class Supervisor:
    """Presence and restarts of the agents of ``scn`` (robots 1..N); methods marked *lock held* expect
    ``run.lock``."""

    def __init__(self, scn, run, presence, outbox, counts, *, agent_timeout: float, startup_timeout: float,
                 commands: str | None = None, popen=subprocess.Popen, evidence=None):
        self.scn, self.run, self.presence, self.outbox = scn, run, presence, outbox
        self.counts = counts  # broadcasts per robot so far, as reported (updated in place by the plant)
        self.n = scn.n_robots
        self.agent_timeout, self.startup_timeout = agent_timeout, startup_timeout
        self.commands = json.loads(commands) if commands else {}  # robot -> argv of its fresh agent
        self.popen = popen
        self.evidence = evidence or (lambda robot: "")  # what else is known of a robot's trouble (the intake)
        self.alive: set = set()  # robots whose liveliness token is up
        self.crash_seen: dict = {}  # robot -> step at which its token vanished (a scheduled crash)
        self.on_event = lambda step, level, text: None  # what it saw happen, for the recording's event log
        self.rejoined: dict = {}  # robot -> step at which a fresh agent rejoined
        self.rejoin_s: dict = {}  # robot -> wall time from starting its fresh agent to resuming [s]
        self.spawn_queue: list = []  # robots whose fresh agent should be started now (main thread)
        self.standby: dict = {}  # robot -> its fresh agent's process, woken or started for the restart
        self.standby_t: dict = {}  # robot -> monotonic time that agent was woken or started
        self.sleeping: dict = {}  # robot -> an agent started ahead of its crash, waiting on stdin
        self.ready: set = set()  # robots whose sleeping agent said it is ready
        self.children: list = []  # every agent process this plant started

    # ------------------------------------------------------------------ presence (lock held)
    def on_alive(self, robot: int, present: bool) -> None:
        """A liveliness token appeared or vanished: a vanished one is a scheduled crash (its successor is
        started now) or a dead agent, which ends the run."""
        if present:
            self.alive.add(robot)
            return
        if robot not in self.alive:
            return
        self.alive.discard(robot)
        run = self.run
        if self.presence.scheduled_down(robot, run.step):
            if robot not in self.crash_seen:
                self.crash_seen[robot] = run.step
                self.on_event(run.step, "WARN", f"robot {robot}'s agent is gone (its liveliness token vanished)")
            if self.presence.restart_at[robot - 1, run.step:].any() and robot not in self.standby:
                self.spawn_queue.append(robot)  # start its successor now, so the restart is quick
                run.wake.set()
        elif run.phase in ("init", "input", "running"):
            run.fail(self._blame([robot], f"died at step {run.step} (t = {run.step * self.scn.dt:g} s): its "
                                           "liveliness token vanished"), [robot])

    def _blame(self, robots, what: str) -> str:
        """A failed run's ``error``: which agents, what happened and when, and the evidence."""
        who = f"agent {robots[0]}" if len(robots) == 1 else f"agents {robots}"
        gone = [r for r in robots if r not in self.alive]
        text = f"{who} {what}"
        if gone and "liveliness" not in what:
            text += f"; {'its' if len(robots) == 1 else 'the'} liveliness token of {gone} is gone (the process died)"
        for r in robots:
            ev = self.evidence(r)
            if ev:
                text += f"; agent {r}: {ev}"
        return text

    def all_present(self) -> bool:
        return len(self.alive) == self.n

    def never_joined(self) -> list:
        return sorted(set(self.presence.every_robot) - self.alive)

    def check_lockstep(self, now: float, got, finals) -> None:
        """Lockstep supervision: an agent silent for ``agent_timeout`` ends the run (``got``: the robots whose
        report of this step is in); final reports (``finals``) that do not come end the wait for them."""
        run = self.run
        if run.phase in ("init", "input") and now - run.last_progress > self.agent_timeout:
            missing = sorted(set(self.presence.expected(run.step)) - set(got))
            run.fail(self._blame(missing, f"stopped answering at step {run.step} (t = {run.step * self.scn.dt:g} "
                                          f"s): no input for {self.agent_timeout:g} s"), missing)
        elif run.phase == "bye" and now > run.bye_deadline:
            logger.warning("agents %s sent no final report",
                           sorted(set(self.presence.expected(self.scn.steps)) - set(finals)))
            run.finish()

    def check_realtime(self, k: int, now: float, last_input) -> None:
        """Realtime supervision at step k: silent agents end the run; fresh agents join when ready."""
        run, pr = self.run, self.presence
        if run.phase != "running":
            return
        for i in range(self.n):
            r = i + 1
            if pr.absent(i, k) or r in pr.joining or pr.down[i, min(k + 1, self.scn.steps)]:
                continue
            if now - last_input[i] > self.agent_timeout:
                run.fail(self._blame([r], f"stopped answering at step {k} (t = {k * self.scn.dt:g} s): no input "
                                          f"for {self.agent_timeout:g} s"), [r])
                return
        for r in sorted(pr.awaiting | (set(self.standby) - set(pr.joining))):
            if r in pr.awaiting and str(r) not in self.commands:
                self.no_command(r, k)
                return
            if self.ready_to_join(r):
                if r in pr.awaiting:  # ready, and due: it joins at this step
                    pr.awaiting.discard(r)
                    pr.joining[r] = now
                    self.outbox.send("init", k, run.x, self.counts, only=r)
            else:
                self.ask_hellos(r, k)
        for r, t in list(pr.joining.items()):
            if now - t > self.startup_timeout:
                run.fail(f"the fresh agent of robot {r} never reported", [r])
                return

    # ------------------------------------------------------------------ fresh agents
    def ready_to_join(self, robot: int) -> bool:
        """A fresh agent is ready: its liveliness token is up and its state key reaches it (lock held)."""
        return robot in self.alive and self.outbox.port.reaches(robot - 1)

    def ask_hellos(self, robot: int, k: int) -> None:
        """The fresh agent of ``robot`` waits to hear each in-neighbour: ask those present for a hello."""
        for j in self.outbox.in_nb[robot - 1]:
            if not self.presence.absent(j, k):
                self.outbox.ask_hello(j + 1, k)

    def no_command(self, robot: int, k: int) -> None:
        self.run.fail(f"robot {robot} is due back at step {k} but the plant has no command to start it "
                      "(launch it with etswarm launch)", [robot])

    def prepare_standbys(self) -> None:
        """Start, ahead of time, a sleeping agent for every robot a crash fault restarts: it imports, loads
        the scenario and the compiled kernels, then waits on its stdin, so waking it costs only the join."""
        for i in range(self.n):
            cmd = self.commands.get(str(i + 1))
            if cmd is not None and self.presence.restart_at[i].any():
                with stopping.held_stops():  # (a stop while it starts waits for its handler)
                    proc = self.popen([*cmd, "--standby"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      start_new_session=True, env=stopping.child_env())
                self.sleeping[i + 1] = proc
                self.children.append(proc)

    def standbys_ready(self) -> bool:
        """Every sleeping agent has said it is ready (imports and kernels loaded), or died (its robot's restart
        then starts a fresh process); one look, no wait. Until then the run does not start: on a loaded machine
        the restart would otherwise wait for a whole start-up."""
        import select

        for robot, proc in list(self.sleeping.items()):
            if robot in self.ready or proc.poll() is not None:
                continue
            if proc.stdout is None or not select.select([proc.stdout], [], [], 0)[0]:
                return False
            line = proc.stdout.readline()
            if (line.decode(errors="replace") if isinstance(line, bytes) else line).strip() == "ready":
                self.ready.add(robot)
        return all(r in self.ready or p.poll() is not None for r, p in self.sleeping.items())

    def spawn(self, robot: int) -> None:
        """Start the fresh agent of ``robot`` (wake its sleeping one): it joins when the plant sends init."""
        cmd = self.commands.get(str(robot))
        if cmd is None or robot in self.standby:
            return
        proc = self.sleeping.pop(robot, None)
        if proc is not None and proc.poll() is None:
            try:
                proc.stdin.write(b"go\n")
                proc.stdin.close()
            except OSError:
                proc = None
        else:
            proc = None
        if proc is None:  # none sleeping (or it died): a fresh process, which takes longer
            with stopping.held_stops():
                proc = self.popen(cmd, start_new_session=True, env=stopping.child_env())
            self.children.append(proc)
        self.standby[robot] = proc
        self.standby_t[robot] = time.monotonic()

    def start_queued(self) -> None:
        """Start the fresh agents the callbacks asked for (main thread; starting a process takes a while)."""
        with self.run.lock:
            spawn, self.spawn_queue = self.spawn_queue, []
            spawn += [r for r in self.presence.awaiting if r not in self.standby]
        for robot in spawn:
            self.spawn(robot)

    def bring_back(self, robot: int, k: int, resume) -> bool:
        """Lockstep, main thread, simulated time paused at step k: start (or wake) the fresh agent of
        ``robot``, have its in-neighbours say hello until it is ready, send it init and wait for its report
        (``resume`` is set when that report is in). False if the run failed meanwhile."""
        run = self.run
        if str(robot) not in self.commands:
            with run.lock:
                self.no_command(robot, k)
            return False
        t_spawn = time.monotonic()
        deadline = time.monotonic() + self.startup_timeout
        # the crashed agent leaves first: until its token is gone it may still hold the robot's port and state
        # key, and its subscriber would make the fresh agent look ready before it listens
        while robot not in self.standby:
            with run.lock:
                if robot not in self.alive:
                    break
                if time.monotonic() > deadline:
                    run.fail(f"the crashed agent of robot {robot} never left (its liveliness token is still up "
                             f"{self.startup_timeout:g} s after its crash)", [robot])
                    return False
            time.sleep(0.01)
            stopping.check()
        if robot not in self.standby:
            self.spawn(robot)
        while True:  # its in-neighbours say hello until the fresh agent has heard each (per-link confirmation)
            with run.lock:
                if self.ready_to_join(robot):
                    break
                if time.monotonic() > deadline:
                    run.fail(f"the fresh agent of robot {robot} never joined", [robot])
                    return False
                self.ask_hellos(robot, k)
            time.sleep(0.02)
            stopping.check()
        with run.lock:
            self.outbox.send("init", k, run.x, self.counts, only=robot)
        if not stopping.wait(resume, self.agent_timeout):
            with run.lock:
                run.fail(f"the fresh agent of robot {robot} did not report", [robot])
            return False
        self.rejoined[robot] = k
        self.rejoin_s[robot] = time.monotonic() - t_spawn  # how long simulated time stood still
        self.on_event(k, "INFO", f"robot {robot}'s fresh agent rejoined (simulated time stood still "
                                 f"{self.rejoin_s[robot]:.3f} s)")
        self.standby.pop(robot, None)
        return True

    def joined(self, robot: int, step: int) -> None:
        """Realtime: the fresh agent of ``robot`` sent its init report at ``step`` (lock held)."""
        t_sent = self.presence.joining.pop(robot)
        self.rejoined[robot] = step
        self.rejoin_s[robot] = time.monotonic() - self.standby_t.pop(robot, t_sent)
        self.on_event(step, "INFO", f"robot {robot}'s fresh agent rejoined ({self.rejoin_s[robot]:.3f} s after it "
                                    "was woken)")
        self.standby.pop(robot, None)

    def release(self) -> None:
        """At the end: sleeping agents never woken leave on end of input; fresh agents are waited for."""
        for proc in self.sleeping.values():
            try:
                proc.stdin.close()
            except OSError:
                pass
        for child in self.children:
            try:
                child.wait(5)
            except subprocess.TimeoutExpired:
                child.kill()
