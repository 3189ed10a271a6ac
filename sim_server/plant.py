"""The plant server: true positions, the clock (lockstep, or realtime on the wall clock) and the recorder
of a distributed run.

It publishes agent i's own position on ``etswarm/<run>/plant/<i>/state``
(to agent i only), collects inputs from ``etswarm/<run>/agent/<i>/input``,
integrates, records the same run folder as ``etswarm simulate`` and ends the
run. An agent that dies (its liveliness token vanishes) or stops answering
ends the run cleanly: the plant writes what it has, marked incomplete and
naming the agent, and tells every other process to stop.
"""

from __future__ import annotations

import argparse
import logging
import json
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

from etswarm import batch, graph as graphs, keys, procargs, realtime, runfolder, scenario, stopping, wire
from etswarm.analysis import design
from etswarm.errors import EtswarmError
from etswarm.metrics import record_steps
from etswarm.progress import Progress

logger = logging.getLogger("sim_server")

EXIT_FAILED = 1
EXIT_PORT_TAKEN = 98  # another process took the listen port after it was chosen: the launcher may retry
REC_CHUNK = 64  # ticks recorded per call of the compiled recorder


class RunAborted(Exception):
    def __init__(self, reason, missing=None):
        super().__init__(reason)
        self.missing = missing or []


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m sim_server", description=__doc__)
    procargs.add_scenario(p)
    procargs.add_transport(p)
    p.add_argument("--out", help="run folder (default: a fresh one under runs/)")
    p.add_argument("--agent-timeout", type=float, default=10.0,
                   help="seconds to wait for an agent's input before ending the run")
    p.add_argument("--startup-timeout", type=float, default=60.0, help="seconds to wait for every agent to join")
    p.add_argument("--agent-commands", default=None, metavar="JSON",
                   help="{robot: argv} to start a fresh agent with, for crash faults with a restart")
    p.add_argument("--parts-closed", default=None, metavar="PATH",
                   help="create this file once this process's part of the recording (--rerun-part) and its fresh "
                        "agents' parts are complete (the launcher then merges them while the run folder is written)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p.parse_args(argv)


class Plant:
    """The clock. Lockstep: each tick runs in the input callback that completes it (one lock, no hand-off).
    Realtime (:meth:`run_realtime`): the main thread steps on the wall clock; callbacks keep the newest reports."""

    def __init__(self, args, scn, eng: batch.BatchEngine, bar=None):
        self.args = args
        self.scn = scn
        self.eng = eng  # its record arrays hold the run
        self.bar = bar
        self.run = keys.check_run_id(args.run)
        self.n = scn.n_robots
        self.alive = set()
        self.rejected = Counter()
        self.in_nb = [graphs.in_neighbours(scn.adjacency, i).tolist() for i in range(self.n)]  # 0-based
        self.counts = np.zeros(self.n, dtype=np.int64)
        self.msg = Counter()
        self.byes = {}
        self.bye_arrays = {}  # robot -> the arrays of its final report (realtime: latency and age samples)
        self.crash_arrays = {}
        self.t0 = time.monotonic()
        self.lock = threading.Lock()
        self.phase = "startup"  # startup -> init -> input -> bye -> done
        self.step = 0
        self.got = {}
        self.x = scn.x0.copy()
        self.done = threading.Event()
        self.error = None
        self.missing = []
        self.last_progress = time.monotonic()
        self.shapes = {"u": (scn.dims,), "xhat": (self.n, scn.dims)}
        self.kinds_in = ("init", "input", "bye")
        # this tick's reports, row i-1 for robot i
        self.buf_u = np.zeros((self.n, scn.dims))
        self.buf_xhat = np.zeros((self.n, self.n, scn.dims))
        self.buf_fired = np.zeros(self.n, dtype=np.bool_)
        self.buf_dn = np.zeros(self.n)
        self.buf_thr = np.zeros(self.n)
        self.buf_missed = np.zeros(self.n, dtype=np.int64)  # per agent, as it last reported
        # the rows of buf_u and buf_xhat as bytes: a report's raw arrays are copied in as they are
        self.u_rows = [memoryview(row).cast("B") for row in self.buf_u]
        self.xhat_rows = [memoryview(row).cast("B") for row in self.buf_xhat]
        self.lay_input = wire.input_layout("input", self.n, scn.dims)
        self.missed_base = np.zeros(self.n, dtype=np.int64)  # what crashed predecessors had counted
        self.nobody = 0  # broadcasts sent to an agent that was gone, so far
        self.startup_s = None
        self.loop_s = None
        self.viz = None  # viz.rerun_log.RunLogger when the plant logs to rerun
        self.viz_count = 0
        net = scn.network
        self.down, self.restart_at, self.hold_last = net.down, net.restart, net.hold_last
        self.any_down = bool(net.down.any())  # no crash fault: the per-step checks are skipped
        self.every_robot = list(range(1, self.n + 1))
        self.net_active = net.active
        self.restart_steps = set(np.flatnonzero(net.restart.any(axis=0)).tolist())
        self.crash_reports = {}  # robot -> the link report its agent sent before it died
        self.crash_seen = {}  # robot -> step at which its liveliness token vanished
        self.rejoined = {}  # robot -> step at which a fresh agent rejoined
        self.rejoin_s = {}  # robot -> wall time from starting its fresh agent to resuming [s]
        self.restarting = None  # robot being restarted (the main thread does it)
        self.restart_queue = []
        self.wake = threading.Event()
        self.spawn_queue = []  # robots whose fresh agent should be started now (main thread)
        self.standby = {}  # robot -> the fresh agent process, started ahead of its restart
        self.standby_t = {}  # robot -> monotonic time its fresh agent was started
        self.sleeping = {}  # robot -> an agent started ahead of its crash, waiting on stdin to be woken
        self.links_to_crashing = [(int(j), int(i)) for j, i in eng.links if net.down[i].any()]
        self.resume = threading.Event()
        self.children = []  # agent processes this plant started (restarts)
        self.commands = json.loads(args.agent_commands) if args.agent_commands else {}
        # realtime mode (SPEC §6): the wall clock drives the steps, inputs are applied as they are
        self.realtime = getattr(args, "mode", "lockstep") == "realtime"
        self.lay_state = [wire.state_layout(scn.dims, None if self.realtime else len(self.in_nb[i]))
                          for i in range(self.n)]
        self.clock = None  # realtime.DeadlineClock
        self.late = np.zeros(self.n, dtype=np.int64)  # inputs that arrived after their step was integrated
        self.last_input = np.zeros(self.n)  # monotonic time of each agent's latest input
        self.awaiting = set()  # robots due back whose fresh agent has not joined yet (absent meanwhile)
        self.joining = {}  # robot -> monotonic time its fresh agent was sent init
        self.ready = threading.Event()  # every init report is in (realtime start)
        # the steps recorded but not yet handed to the compiled recorder (see _record)
        self.rec_x = np.zeros((REC_CHUNK, self.n, scn.dims))
        self.rec_xhat = np.zeros((REC_CHUNK, self.n, self.n, scn.dims))
        self.rec_fired = np.zeros((REC_CHUNK, self.n), dtype=np.bool_)
        self.rec_dn = np.zeros((REC_CHUNK, self.n))
        self.rec_thr = np.zeros((REC_CHUNK, self.n))
        self.rec_len = 0
        self.flush_record()  # (nothing yet) loads the compiled recorder now, not in the middle of the run

    # ------------------------------------------------------------------ callbacks
    def _on_alive(self, sample):
        import zenoh

        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if not who.isdigit():
            return
        with self.lock:
            r = int(who)
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(r)
            elif r in self.alive:
                self.alive.discard(r)
                if self._scheduled_down(r):
                    self.crash_seen.setdefault(r, self.step)
                    if self.restart_at[r - 1, self.step:].any() and r not in self.standby:
                        self.spawn_queue.append(r)  # start its successor now, so the restart is quick
                        self.wake.set()
                elif self.phase in ("init", "input", "running"):
                    self._fail(f"agent {who} died (its liveliness token vanished)", [r])

    def _on_input(self, who, sample):
        payload = sample.payload.to_bytes()
        with self.lock:
            report = self.lay_input.match(payload)  # a tick's report, read at fixed width (wire.Layout)
            if report is not None and report[0] == who:
                kind = "input"
            else:
                kind, report = self._read(who, payload)  # anything else, read in full
                if report is None:
                    return
            if self.realtime:
                self._on_input_realtime(kind, report)
                return
            sender, step = report[0], report[1]
            if self.phase == "restart" and kind == "init" and sender == self.restarting:
                self._take(report)
                self.resume.set()
                return
            if self.phase == "restart":
                return  # simulated time is paused
            if kind != self.phase or step != self.step:
                self.rejected["stale"] += 1
                return
            expected = self._expected(step)
            if sender not in expected:
                self.rejected["stale"] += 1
                return
            self._take(report)
            if len(self.got) == len(expected):
                self._tick()

    def _read(self, who, payload):
        """Decode and check a message on robot ``who``'s input key (lock held): ``(kind, report)`` of an
        init or input report (the values :meth:`_take` keeps), ``(None, None)`` for a final report (kept
        here) or a rejected message (counted and logged)."""
        try:
            msg = wire.decode(payload, kinds=self.kinds_in)
            if msg.kind != "bye":
                for name, shape in self.shapes.items():
                    a = msg.arrays.get(name)
                    if a is None or a.shape != shape:
                        raise wire.WireError("shape", f"array {name!r}: expected {list(shape)}")
            if msg.sender != who or not 1 <= msg.sender <= self.n:
                raise wire.WireError("sender_mismatch", f"robot {msg.sender} on robot {who}'s key")
            if msg.kind != "bye":
                try:
                    return msg.kind, self.lay_input.values(msg)  # the values the fixed-width path reads
                except (TypeError, ValueError, OverflowError):
                    raise wire.WireError("malformed", "count, missed, delta_norm or threshold is not a number") from None
        except wire.WireError as exc:
            self.rejected[exc.reason] += 1
            logger.warning("rejected an input message: %s", exc)
            return None, None
        if msg.meta.get("crash"):
            self.crash_reports.setdefault(msg.sender, []).append(msg.meta)
            self.crash_arrays.setdefault(msg.sender, []).append(dict(msg.arrays))
            self.missed_base[msg.sender - 1] = self.buf_missed[msg.sender - 1]
            return None, None
        self.byes[msg.sender] = msg.meta
        self.bye_arrays[msg.sender] = dict(msg.arrays)
        if self.phase == "bye" and len(self.byes) == len(self._expected(self.scn.steps)):
            self.phase = "done"
            self.done.set()
            self.wake.set()  # the main thread ends the run now, not at its next look
        return None, None

    def _on_input_realtime(self, kind, report):
        """Realtime: the newest input of each agent is what the plant applies when the next step is due."""
        sender, step = report[0], report[1]
        i = sender - 1
        if kind == "init":
            if self.phase == "init" and step == 0:
                self._take(report)
                if len(self.got) == self.n:
                    self.ready.set()
            elif sender in self.joining:  # a fresh agent of a crash fault has joined
                self._take(report, accumulate=True)
                t_sent = self.joining.pop(sender)
                self.rejoined[sender] = self.step
                self.rejoin_s[sender] = time.monotonic() - self.standby_t.pop(sender, t_sent)
                self.standby.pop(sender, None)
            return
        if self.phase not in ("running", "bye") or sender in self.awaiting or sender in self.joining:
            return
        if realtime.is_late(step, self.step):
            self.late[i] += 1
        self._take(report, accumulate=True)
        if self.phase == "bye":  # the last step is recorded already; a broadcast reported after it still counts
            e = self.eng
            if self.buf_fired[i]:
                e.fired_hist[self.scn.steps, i] = True
            e.counts[i] = self.counts[i]

    def _take(self, report, accumulate=False):
        """Keep an agent's report of this tick (lock held); ``accumulate``: broadcasts since the last record add up.

        ``report``: sender, step, seq, the raw bytes of ``u`` and ``xhat``, count, fired, missed, delta_norm,
        threshold (the values of :func:`etswarm.wire.input_layout`)."""
        sender, _, _, u, xhat, count, fired, missed, dn, thr = report
        i = sender - 1
        self.got[sender] = True
        self.u_rows[i][:] = u
        self.xhat_rows[i][:] = xhat
        self.buf_fired[i] = (self.buf_fired[i] or fired) if accumulate else fired
        self.last_input[i] = time.monotonic()
        self.buf_dn[i] = dn
        self.buf_thr[i] = thr
        self.counts[i] = count
        self.buf_missed[i] = self.missed_base[i] + missed
        self.msg["input_published"] += 1

    def _scheduled_down(self, robot, k=None) -> bool:
        k = self.step if k is None else k
        row = self.down[robot - 1]
        return bool(row[min(k, row.size - 1)] or row[min(k + 1, row.size - 1)])

    def _expected(self, k):
        """Robots whose agent reports at step k (not crashed then)."""
        if not self.any_down:
            return self.every_robot
        return [i for i in range(1, self.n + 1) if not self.down[i - 1, k]]

    def _absent(self, i, step) -> bool:
        """Whether 0-based robot ``i`` has no agent at ``step``: crashed, or (realtime) not rejoined yet."""
        return bool(self.down[i, step]) or (i + 1) in self.awaiting

    # ------------------------------------------------------------------ the clock (lock held)
    def _send(self, kind, step, x, only=None):
        nxt = min(step + 1, self.scn.steps)
        faults = self.any_down
        lean = self.realtime and kind == "state"  # realtime agents wait for nobody: no counts needed
        counts = self.counts.tolist()
        for i in range(self.n):
            if only is not None:
                if i + 1 != only:
                    continue
            elif faults and self._absent(i, step):
                continue  # a crashed robot's agent is gone: nothing is sent to it
            # its agent dies before step k+1 (a crash fault): no trigger for k+1, then exit
            final = faults and kind == "state" and self.down[i, nxt] and not self.down[i, step]
            their = None if lean else [counts[j] for j in self.in_nb[i]]  # its in-neighbours' broadcasts so far
            if kind == "state" and not final:  # a tick: its fixed-width layout (wire.Layout)
                lay = self.lay_state[i]
                payload = lay.encode(0, step, step, x[i]) if lean else lay.encode(0, step, step, x[i], their)
            else:
                meta = {} if lean else {"counts": their}
                if final:
                    meta["final"] = True
                if only is not None:
                    meta["count"] = counts[i]  # a fresh agent goes on numbering its broadcasts
                payload = wire.encode(kind, 0, step, step, {"x": x[i]}, **meta)
            self.pubs[i].put(payload)
            self.msg["state_published"] += 1

    def _tick(self):
        """All inputs of ``self.step`` are in: integrate, send the next tick, then record (off the critical path)."""
        self.got = {}
        self.last_progress = time.monotonic()
        if self.phase == "init":
            self.phase = "input"
            self.t_loop = time.monotonic()
            self.cpu0 = time.process_time()
            k = 0
        else:
            u = self.buf_u.copy() if self.any_down else self.buf_u
            if self.any_down:
                for i in range(self.n):
                    if self.down[i, self.step]:  # a crashed robot holds still, or keeps its last input
                        if not self.hold_last[i]:
                            u[i] = 0.0
                        self.buf_fired[i] = False
                        self.buf_dn[i] = self.buf_thr[i] = 0.0
            self.x += self.scn.dt * u
            self.step = k = self.step + 1
            back = ([i + 1 for i in range(self.n) if self.restart_at[i, k]]
                    if k in self.restart_steps and k <= self.scn.steps else [])
            if back:
                self.restarting = back[0]
                self.phase = "restart"  # simulated time pauses while the main thread brings a fresh agent
                self.restart_queue = back
                self.wake.set()
                return
        self._continue(k)
        if self.bar is not None and k % 256 == 0:
            self.bar(k + 1, self.scn.steps + 1)

    def _continue(self, k):
        """Send tick k (or stop) and record step k: the tail of :meth:`_tick` (lock held)."""
        if k < self.scn.steps:
            self._send("state", k, self.x)
        else:
            self.loop_s = time.monotonic() - self.t_loop
            self.loop_cpu_s = time.process_time() - self.cpu0
            self.phase = "bye"
            self._send("stop", k, np.zeros((self.n, self.scn.dims)))
            self.bye_deadline = time.monotonic() + 5.0
        self._record(k)

    def prepare_standbys(self):
        """Start, ahead of time, a sleeping agent for every robot a crash fault restarts: it imports, loads
        the scenario and the compiled kernels, then waits on its stdin, so waking it costs only the join."""
        for i in range(self.n):
            cmd = self.commands.get(str(i + 1))
            if cmd is not None and self.restart_at[i].any():
                proc = subprocess.Popen([*cmd, "--standby"], stdin=subprocess.PIPE, start_new_session=True)
                self.sleeping[i + 1] = proc
                self.children.append(proc)

    def _spawn(self, robot):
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
            proc = subprocess.Popen(cmd, start_new_session=True)
            self.children.append(proc)
        self.standby[robot] = proc
        self.standby_t[robot] = time.monotonic()

    def _ready_to_join(self, robot) -> bool:
        """A fresh agent is ready: its liveliness token is up and its state key reaches it (lock held)."""
        return robot in self.alive and wire.has_subscriber(self.pubs[robot - 1])

    def _ask_hellos(self, robot, k):
        """The fresh agent of ``robot`` waits to hear each in-neighbour: ask those present for a hello (lock held)."""
        for j in self.in_nb[robot - 1]:
            if not self._absent(j, k):
                self.pubs[j].put(wire.encode("hello", 0, k, k))

    def _no_command(self, robot, k):
        self._fail(f"robot {robot} is due back at step {k} but the plant has no command to start it "
                   "(launch it with etswarm launch)", [robot])

    def restart_agents(self):
        """Start a fresh agent for each robot due back at this step; simulated time waits (main thread)."""
        k = self.step
        for robot in self.restart_queue:
            if str(robot) not in self.commands:
                self._no_command(robot, k)
                return
            with self.lock:
                self.restarting = robot
                self.resume.clear()
            t_spawn = time.monotonic()
            if robot not in self.standby:
                self._spawn(robot)
            deadline = time.monotonic() + self.args.startup_timeout
            # its in-neighbours say hello until the fresh agent has heard each of them (per-link confirmation)
            while True:
                with self.lock:
                    if self._ready_to_join(robot):
                        break
                    if time.monotonic() > deadline:
                        self._fail(f"the fresh agent of robot {robot} never joined", [robot])
                        return
                    self._ask_hellos(robot, k)
                time.sleep(0.02)
                stopping.check()
            with self.lock:
                self._send("init", k, self.x, only=robot)
            if not stopping.wait(self.resume, self.args.agent_timeout):
                self._fail(f"the fresh agent of robot {robot} did not report", [robot])
                return
            self.rejoined[robot] = k
            self.rejoin_s[robot] = time.monotonic() - t_spawn  # how long simulated time stood still
            self.standby.pop(robot, None)
        with self.lock:
            self.restarting = None
            self.restart_queue = []
            self.phase = "input"
            self.got = {}
            self.last_progress = time.monotonic()
            self._continue(k)

    def _record(self, k):
        """Metrics of step k (SPEC §3) from the plant's x and this tick's reports: the batch engine's recorder.

        The tick's inputs are copied into a chunk that :meth:`flush_record` hands to the compiled recorder
        (:func:`etswarm.metrics.record_steps`) every ``REC_CHUNK`` steps, at the last step and before a
        frame of the live recording.
        """
        r = self.rec_len
        self.rec_x[r] = self.x
        self.rec_xhat[r] = self.buf_xhat
        self.rec_fired[r] = self.buf_fired
        self.rec_dn[r] = self.buf_dn
        self.rec_thr[r] = self.buf_thr
        self.rec_len = r + 1
        e = self.eng
        e.counts[:] = self.counts
        if self.net_active:  # messages lost per step, for the plot (receivers count on receipt)
            net = self.scn.network
            for j, i in self.links_to_crashing:  # only links whose receiver ever goes down
                if (net.down[i, k] or net.restart[i, k]) and self.buf_fired[j]:
                    self.nobody += 1
            e.missed_hist[k] = int(self.buf_missed.sum()) + self.nobody
        frame = self.viz is not None and k % self.viz.every == 0
        if r + 1 == REC_CHUNK or k == self.scn.steps or frame:
            self.flush_record()
        if frame:
            total = int(self.counts.sum())
            rate = (total - self.viz_count) / (self.viz.every * self.scn.dt) if k else 0.0
            self.viz_count = total
            self.viz.plant_frame(k, self.x, e.s1d[k], e.cen_err[k], e.form_err[k], e.est_err[k], rate)

    def flush_record(self):
        """Record the chunk of steps :meth:`_record` has kept (lock held); the engine's rows then reach the last
        of them."""
        e, count, k0 = self.eng, self.rec_len, self.eng.k
        record_steps(k0, count, self.scn.dt, self.rec_x, self.rec_xhat, self.rec_fired, self.rec_dn, self.rec_thr,
                     e.last_time, e.s1d, self.scn.offsets, e.x_hist, e.est_err, e.cen_err, e.form_err,
                     e.fired_hist, e.last_hist, e.dn_hist, e.thr_hist, e.rec_every, e.xhat_rec, e.agg)
        e.k = k0 + count
        self.rec_len = 0

    def _fail(self, reason, missing):
        if self.error is None:
            self.error, self.missing = reason, missing
            self.phase = "failed"
            self.done.set()
            self.wake.set()

    # ------------------------------------------------------------------ set-up and supervision
    def open(self, session):
        run = self.run
        self.session = session
        self.pubs = [wire.reliable_publisher(session, keys.state(run, i + 1)) for i in range(self.n)]
        self.pub_ctl = wire.reliable_publisher(session, keys.control(run))
        self.subs_in = [wire.subscribe(session, keys.input_(run, i), lambda s, i=i: self._on_input(i, s))
                        for i in range(1, self.n + 1)]
        self.sub_alive = session.liveliness().declare_subscriber(keys.all_alive(run), self._on_alive, history=True)
        self.token = session.liveliness().declare_token(keys.alive(run, "plant"))

    def start(self):
        """Wait for every agent's token and for each state publisher to reach its agent, then send init."""
        deadline = time.monotonic() + self.args.startup_timeout
        while True:
            with self.lock:
                ready = len(self.alive) == self.n
            if ready and all(wire.has_subscriber(p) for p in self.pubs):
                break
            if time.monotonic() > deadline:
                with self.lock:
                    missing = sorted(set(range(1, self.n + 1)) - self.alive)
                raise RunAborted(f"start-up timed out: agents {missing} never joined", missing)
            time.sleep(0.01)
            stopping.check()
        self.startup_s = time.monotonic() - self.t0
        with self.lock:
            self.phase = "init"
            self.last_progress = time.monotonic()
            self._send("init", 0, self.x)

    def supervise(self):
        """Wait for the run to end; an agent silent for ``--agent-timeout`` ends it."""
        while not self.done.is_set():
            self.wake.wait(0.2)
            stopping.check()
            if self.wake.is_set():
                self.wake.clear()
                with self.lock:
                    spawn, self.spawn_queue = self.spawn_queue, []
                for robot in spawn:
                    self._spawn(robot)
                if self.phase == "restart":
                    self.restart_agents()
                    continue
            with self.lock:
                if self.phase in ("init", "input") and time.monotonic() - self.last_progress > self.args.agent_timeout:
                    missing = sorted(set(self._expected(self.step)) - set(self.got))
                    self._fail(f"agents {missing} stopped answering at step {self.step} "
                               f"(no input for {self.args.agent_timeout} s)", missing)
                elif self.phase == "bye" and time.monotonic() > self.bye_deadline:
                    logger.warning("agents %s sent no final report", sorted(set(self._expected(self.scn.steps))
                                                                            - set(self.byes)))
                    self.phase = "done"
                    self.done.set()
        if self.error:
            raise RunAborted(self.error, self.missing)

    # ------------------------------------------------------------------ the realtime clock (SPEC §6)
    def run_realtime(self):
        """Integrate on the wall clock: step k is due at t0 + k dt; the newest input of each agent is applied.

        Runs in the main thread after :meth:`start`; the callbacks only keep the newest reports.
        """
        scn, dt = self.scn, self.scn.dt
        deadline = time.monotonic() + self.args.agent_timeout
        while not self.ready.wait(0.05):  # every agent's step-0 report (its trigger at t = 0)
            stopping.check()
            if self.done.is_set():
                raise RunAborted(self.error, self.missing)
            if time.monotonic() > deadline:
                with self.lock:
                    missing = sorted(set(range(1, self.n + 1)) - set(self.got))
                raise RunAborted(f"agents {missing} never reported step 0", missing)
        self.clock = clk = realtime.DeadlineClock(dt)
        with self.lock:
            self.got = {}
            self._record(0)  # before the clock starts
            self.buf_fired[:] = False
            self.phase = "running"
            self.t_loop = clk.start()
            self.last_input[:] = self.t_loop
            self.cpu0 = time.process_time()
            self._send("state", 0, self.x)
        clk.done(0)
        next_house = 0.0
        for k in range(1, scn.steps + 1):
            clk.wait(k)
            stopping.check()
            with self.lock:
                if self.phase != "running":
                    break
                u = self.buf_u.copy()
                if self.any_down:
                    for i in range(self.n):
                        if self._absent(i, k - 1) or (i + 1) in self.joining:  # crashed: hold still, or keep u
                            if not self.hold_last[i]:
                                u[i] = 0.0
                            self.buf_fired[i] = False
                            self.buf_dn[i] = self.buf_thr[i] = 0.0
                self.x += dt * u
                self.step = k
                if k in self.restart_steps:
                    self.awaiting.update(i + 1 for i in range(self.n) if self.restart_at[i, k])
                if k < scn.steps:
                    self._send("state", k, self.x)
                else:
                    self.loop_s = time.monotonic() - self.t_loop
                    self.loop_cpu_s = time.process_time() - self.cpu0
                    self.phase = "bye"
                    self._send("stop", k, np.zeros((self.n, scn.dims)))
                    self.bye_deadline = time.monotonic() + 5.0
                self._record(k)
                self.buf_fired[:] = False
            clk.done(k)
            if self.bar is not None and k % 256 == 0:
                self.bar(k + 1, scn.steps + 1)
            now = time.monotonic()
            if now >= next_house:  # supervision, a few times a second at most: off the step's critical path
                next_house = now + 0.02
                self._realtime_house(k, now)
        self.supervise()  # the final reports

    def _realtime_house(self, k, now):
        """Realtime supervision: silent agents end the run; fresh agents of crash faults join when ready."""
        with self.lock:
            spawn, self.spawn_queue = self.spawn_queue, []
            spawn += [r for r in self.awaiting if r not in self.standby]
        for robot in spawn:  # outside the lock: starting a process takes a while
            self._spawn(robot)
        with self.lock:
            if self.phase != "running":
                return
            for i in range(self.n):
                r = i + 1
                if self._absent(i, k) or r in self.joining or self.down[i, min(k + 1, self.scn.steps)]:
                    continue
                if now - self.last_input[i] > self.args.agent_timeout:
                    self._fail(f"agent {r} stopped answering at step {k} (no input for {self.args.agent_timeout} s)",
                               [r])
                    return
            for r in sorted(self.awaiting | (set(self.standby) - set(self.joining))):
                if r in self.awaiting and str(r) not in self.commands:
                    self._no_command(r, k)
                    return
                if self._ready_to_join(r):
                    if r in self.awaiting:  # ready, and due: it joins at this step
                        self.awaiting.discard(r)
                        self.joining[r] = now
                        self._send("init", k, self.x, only=r)
                else:
                    self._ask_hellos(r, k)
            for r, t in list(self.joining.items()):
                if now - t > self.args.startup_timeout:
                    self._fail(f"the fresh agent of robot {r} never reported", [r])
                    return

    def abort(self, reason):
        try:
            self.pub_ctl.put(wire.encode("stop", 0, 0, 0, reason=reason))
        except Exception:  # the session may already be closing
            pass

    def realtime_figures(self):
        """summary.json fields of a realtime run, and the latency samples for ``timeseries.npz``."""
        per_link, ages = {}, []
        for meta_arrays in self.rt_reports():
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

    def rt_reports(self):
        """The arrays of every final report (latency and age samples)."""
        return [*self.bye_arrays.values(), *(a for ms in self.crash_arrays.values() for a in ms)]

    def messages(self):
        delivered, rejected, est_pub = {}, Counter(self.rejected), 0
        for meta in self.byes.values():
            delivered.update(meta.get("delivered", {}))
            rejected.update(meta.get("rejected", {}))
            est_pub += int(meta.get("estimate_published", 0))
        return {
            "estimate_published": int(self.counts.sum()),
            "estimate_published_reported": est_pub,
            "estimate_delivered": dict(sorted(delivered.items())),
            "state_published": self.msg["state_published"],
            "input_published": self.msg["input_published"],
        }, dict(rejected)


def main(argv=None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * args.verbose, format="plant: %(levelname)s %(message)s")
    stopping.install()  # (again, for a caller of main(): python -m sim_server installs it before its imports)
    try:
        scn = scenario.load(args.config, overrides=args.overrides, trigger=args.trigger, tasks=args.tasks)
        dsg = design(scn)
        if args.run is None:
            args.run = keys.new_run_id()
        keys.check_run_id(args.run)
        listen = args.listen or [f"tcp/127.0.0.1:{procargs.DEFAULT_PORT}"]
        out = Path(args.out) if args.out else runfolder.new_run_dir("runs", f"{scn.name}-{args.mode}")
    except (EtswarmError, ValueError) as exc:
        print(f"sim_server: error: {exc}", file=sys.stderr)
        return 2
    try:
        session = wire.open_session(args.zenoh_config, listen=listen, connect=args.connect)
    except Exception as exc:
        print(f"sim_server: error: cannot open the Zenoh session on {listen} ({exc})", file=sys.stderr)
        return EXIT_PORT_TAKEN if "already in use" in str(exc) else 2
    eng = batch.BatchEngine(scn, dsg=dsg)
    bar = Progress(dt=scn.dt, enabled=not args.quiet, unit="ticks")
    plant = Plant(args, scn, eng, bar)
    from viz import rerun_log

    rec = procargs.rerun_stream(args, args.run, scn.n_robots)
    if rec is not None:
        plant.viz = rerun_log.RunLogger(rec, scn, every=rerun_log.rerun_every(args, scn.dt))
        plant.viz.static()
    status, error, missing = 0, None, []
    t_start = time.monotonic()
    try:
        plant.open(session)
        plant.prepare_standbys()
        logger.info("run %s waiting for %d agents on %s", args.run, scn.n_robots, listen)
        plant.start()
        if plant.realtime:
            plant.run_realtime()
        else:
            plant.supervise()
    except RunAborted as exc:
        status, error, missing = EXIT_FAILED, str(exc), exc.missing
        plant.abort(error)
    except KeyboardInterrupt:
        status, error = 130, "interrupted"
        plant.abort(error)
    finally:
        # from here on the run folder is being written: a second Ctrl-C or SIGTERM must not cut it short
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        bar.close()
        wall = time.monotonic() - t_start
        eng.wall_time_s = wall
        with plant.lock:
            plant.phase = "closed"  # late callbacks change nothing from here on
            plant.flush_record()  # the ticks kept since the last chunk
            if plant.viz is not None:
                plant.viz.close()
            res = eng.result(complete=status == 0)
            messages, rejected = plant.messages()
            # the link model runs at the receivers: their accounting is the run's
            reports = [m.get("links", {}) for m in plant.byes.values()]
            reports += [m.get("links", {}) for ms in plant.crash_reports.values() for m in ms]
            reports.append(batch.sent_to_nobody(scn, eng.fired_hist[:eng.k], eng.links))
            res.network = {**batch.merge_accounting(reports, eng.links), "faults": batch.fault_timeline(scn)}
            for f in res.network["faults"]:
                if f["kind"] == "crash":
                    robot = int(f["what"].split()[-1])
                    f["crash_detected_step"] = plant.crash_seen.get(robot)
                    f["rejoined_step"] = plant.rejoined.get(robot)
                    f["rejoin_wall_s"] = plant.rejoin_s.get(robot)
        loop_s = plant.loop_s
        startup = {"plant": plant.startup_s}
        startup.update({str(i): m.get("startup_s") for i, m in sorted(plant.byes.items())})
        waits = {str(i): {"ticks": m.get("waited_ticks"), "wait_s": m.get("wait_s")} for i, m in sorted(plant.byes.items())}
        cpu = {"plant": getattr(plant, "loop_cpu_s", None)}
        cpu.update({str(i): m.get("cpu_s") for i, m in sorted(plant.byes.items())})
        extra = {
            "engine": args.mode, "mode": args.mode, "run_id": args.run, "messages": messages, "rejected": rejected,
            "ticks_per_s": (scn.steps / loop_s) if loop_s else None, "startup_s": startup,
            "waited_for_neighbours": waits,
            "cpu_s": cpu,
        }
        series = {}
        if plant.realtime:
            rt, series = plant.realtime_figures()
            extra.update(rt)
        if error:
            extra["error"] = error
            extra["missing_agents"] = missing
        for proc in plant.sleeping.values():  # never woken: end of input tells them to leave
            try:
                proc.stdin.close()
            except OSError:
                pass
        for child in plant.children:  # fresh agents this plant started
            try:
                child.wait(5)
            except subprocess.TimeoutExpired:
                child.kill()
        if args.parts_closed:  # this process's part and its fresh agents' are complete: they may be merged now
            try:
                Path(args.parts_closed).touch()
            except OSError:
                pass
        try:
            summary = runfolder.write(res, out, extra_summary=extra, plots=not args.no_plots and res.steps_done > 1,
                                      extra_series=series)
            from etswarm.cli import headline

            print(headline(out, summary))
        finally:
            session.close()
    if error:
        print(f"sim_server: run ended early: {error}", file=sys.stderr)
    return status
