"""One robot: observer, controller and trigger from :mod:`etswarm.engine.local`, talking over Zenoh.

It subscribes to its own state key, to the estimate keys of its in-neighbours
only, and to the run's control key; it publishes its estimate when its trigger
fires and its input to the plant every tick. It never receives another
robot's true position.

The tick runs in whichever Zenoh callback completes what docs/how-it-is-computed.md needs at that
step (the plant's state, plus every in-neighbour broadcast the tick's counts
announce), under one lock, so no thread hand-off sits in the loop. In the
realtime mode it runs on each state as it arrives, with whatever estimates
have arrived, and measures transport latency and information age.

Every message is checked against the run (:mod:`etswarm.wire.inbox`) before any
of its values reaches the kernels; what fails is dropped, counted under
``rejected`` and reported to the plant while the run goes on. The handlers
take payload bytes and publish through a *port* (:class:`ZenohPort` here, a
fake in the tests), so the whole path runs without Zenoh too.
"""

from __future__ import annotations

import array
import collections
import logging
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from etswarm.wire import acl, inbox, keys, layout, sizes, startup, transport, schema as wire
from etswarm.app import procargs
from etswarm import scenario
from etswarm.runtime import scheduling, stopping
from etswarm.maths.analysis import Design, design
from etswarm.errors import EtswarmError
from etswarm.engine.local import LocalAgent

logger = logging.getLogger("agent")

HELLO_EVERY_S = 0.02
# once ready (every in-neighbour heard), an agent says hello this often [s], for neighbours still starting: a
# team of hundreds saying hello every 20 ms until the init kept both cores busy with hellos alone
READY_HELLO_EVERY_S = 0.25
# before then the hellos thin out from every round to that pace, each gap this much longer than the last: a
# link that comes up is confirmed within a gap, and 256 robots still waiting for their links no longer put
# 12 800 hellos a second (each handled in Python by every out-neighbour) while their TLS handshakes need the cores
HELLO_BACKOFF = 1.5
EXIT_PLANT_GONE = 3
STOP_GRACE_S = 0.1  # realtime: how long an agent still takes in-flight estimates after the plant's stop [s]
VANISH_GRACE_S = 0.5  # a vanished plant's own stop message may come this much later [s]
STATUS_EVERY_S = 0.5  # how often an agent tells the plant its rejection counts, when they changed [s]
WAIT_REPORT_S = 1.0  # a wait for a neighbour's broadcast longer than this is in the agent's status [s]
EARLY_KEPT = 256  # estimate-key messages kept from before init (hellos, a neighbour's first broadcast)
CLOCK_SKEW_S = 3600.0  # a realtime send time further than this from the receiver's clock is not believed [s]


def parse_args(argv=None):
    p = procargs.Parser("python -m agent", description="One robot of an etswarm run as a Zenoh process, or a "
                                                       "group of robots, each its own Zenoh session.")
    procargs.add_scenario(p)
    p.add_argument("--id", type=procargs.robot_ids, required=True, metavar="I|I-J|I,J,...",
                   help="robot number, 1..N; or the robots of a group (5-8): each its own session, identity and "
                        "--listen/--credentials (given once per robot, in this order)")
    procargs.add_transport(p, per_robot=True)
    p.add_argument("--link", action="append", default=[], metavar="I=ENDPOINT",
                   help="robot I's session links to ENDPOINT too (a graph neighbour's, with [deployment] "
                        "peer_links = 'graph'; '{scheme}/' stands for tls/ or tcp/)")
    p.add_argument("--lambda-m", type=float, default=None, help="design-time lambda_M (computed if absent)")
    p.add_argument("--mu", type=float, default=None, help="design-time mu of the Lyapunov trigger (computed if absent)")
    p.add_argument("--timeout", type=procargs.positive_seconds, default=20.0,
                   help="seconds without a message from the plant before exiting (longer than the plant's "
                        "--agent-timeout, so the plant is the one that decides who is missing)")
    p.add_argument("--standby", action="store_true",
                   help="get ready, then wait for 'go' on stdin before joining (the plant's fresh agent of a crash)")
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p.parse_args(argv)


class ZenohPort:
    """An agent's publishers: its estimate key and its input key (to the plant)."""

    def open(self, session, run: str, rid: int) -> None:
        self.session = session
        self.est = transport.reliable_publisher(session, keys.estimate(run, rid))
        self.inp = transport.reliable_publisher(session, keys.input_(run, rid))

    def put_estimate(self, payload: bytes) -> None:
        transport.put(self.session, self.est, payload)

    def put_input(self, payload: bytes) -> None:
        transport.put(self.session, self.inp, payload)

    def reaches_plant(self) -> bool:
        return transport.has_subscriber(self.inp)


@dataclass(frozen=True)
class Options:
    """What an agent takes of its command line (the parsed ``args`` stop at :func:`main`)."""

    id: int  # its robot, 1..N
    run: str
    mode: str = "lockstep"
    timeout: float = 20.0  # [s] without a message from the plant before it leaves

    @classmethod
    def of(cls, args, rid: int | None = None) -> "Options":
        """Robot ``rid``'s options (default: the command line's only robot)."""
        if rid is None:
            rid = args.id[0] if isinstance(args.id, list) else args.id
        return cls(id=rid, run=args.run, mode=args.mode, timeout=args.timeout)


class Robot:
    def __init__(self, opts: Options, scn, dsg: Design, port=None, changed: threading.Event | None = None):
        self.opts = opts
        self.changed = changed  # set when this robot ends (its group's process closes its session at once)
        self.scn = scn
        self.rid = opts.id  # 1-based on the wire
        self.port = port if port is not None else ZenohPort()
        self.local = LocalAgent(scn, self.rid - 1, dsg)
        self.in_nb = [int(j) + 1 for j in self.local.in_neighbours]  # 1-based
        self.run = keys.check_run_id(opts.run)
        # realtime mode (docs/guide/launch.md): act on whatever has arrived; measure transport latency and information age
        self.realtime = opts.mode == "realtime"
        ahead = int(opts.timeout / scn.dt) + inbox.LOCKSTEP_AHEAD if self.realtime else inbox.LOCKSTEP_AHEAD
        self.inbox = inbox.EstimateInbox(self.in_nb, (scn.n_robots, scn.dims), steps=scn.steps, ahead=ahead)
        own = self.local.own_robot
        self.shared = self.local.shared  # a shared channel: the plant's ticks say which frames the medium delivers
        self.plant_inbox = inbox.PlantInbox(dims=scn.dims, in_degree=len(self.in_nb), steps=scn.steps,
                                            realtime=self.realtime, down_row=scn.network.down[self.rid - 1],
                                            robot_state=own.z.shape[1] if own is not None else 0,
                                            frames=self.shared)
        self.heard = set()
        self.early = collections.deque(maxlen=EARLY_KEPT)  # estimate-key messages before init
        self.rejected = Counter()  # (sender, reason) -> messages dropped; sender "plant" or a robot (1-based)
        self.received = Counter()  # (sender, kind) -> messages taken
        self.sizes = sizes.of_run(scn, realtime=self.realtime)  # the largest message of each key [bytes]
        self.lock = threading.Lock()
        self.state = None  # the plant message waiting to be processed
        self.step = -1  # the last step this agent computed (-1: not started)
        self.started = threading.Event()
        self.finished = threading.Event()
        self.exit_reason = None
        self.exit_code = 0
        self.last_activity = time.monotonic()
        self.next_status = 0.0  # when the next status may go to the plant (monotonic) [s]
        self.token = None  # its liveliness token, declared once it is ready (every in-neighbour heard)
        self.seq_input = 0
        self.t_start = time.monotonic()
        self.startup_s = None
        self.zero_u = np.zeros(scn.dims)
        self.viz = None  # viz.rerun_log.RunLogger when this (realtime) agent logs to rerun
        self.viz_seen: dict = {}  # realtime: latency and age samples already in the recording
        self.plant_alive = False  # the plant's liveliness token is there (it may still be warming up)
        self.waiting = False
        self.waited_ticks = 0  # ticks whose state arrived before an announced neighbour broadcast
        self.wait_s = 0.0
        self.wait_t0 = 0.0
        self.status_sent: dict = {}
        # the layouts of a tick's messages (fixed width, cheap to write and to read)
        self.detect = scn.detection is not None
        self.lay_report = {k: layout.input_layout(k, scn.n_robots, scn.dims, self.detect) for k in ("init", "input")}
        self.no_residual = np.zeros(scn.n_robots)  # (an init report has run no detector step yet)
        self.lay_est = layout.estimate_layout(scn.n_robots, scn.dims, stamped=self.realtime)
        self.latency_ms = {j: array.array("d") for j in self.in_nb}
        self.age_ms = array.array("d")
        self.sent_t = np.zeros((len(self.in_nb), scn.steps + 2))  # per in-link: the send time of each stamp [s]

    # ------------------------------------------------------------------ message handlers (payload bytes)
    def on_state(self, payload: bytes) -> None:
        """A message on this agent's state key (the plant's)."""
        with self.lock:
            self.last_activity = time.monotonic()
            busy = self.state is not None and not self.realtime  # a tick waits for a neighbour's broadcast
            try:
                if len(payload) > self.sizes.state:
                    raise _oversize(payload, self.sizes.state)
                state = self.plant_inbox.accept(payload, commit=not busy)
                if busy and state[0] != "hello":
                    raise wire.WireError("future", f"a plant {state[0]} of step {state[1]} while step "
                                         f"{self.state[1]} waits")
            except wire.WireError as exc:
                self._reject(exc, "plant", keys.state(self.run, self.rid))
                return
            self.received["plant", state[0]] += 1
            if state[0] == "hello":  # the plant asks: a fresh neighbour wants to hear from us
                self.port.put_estimate(wire.encode("hello", self.rid, state[1], 0))
                return
            self.state = state
            self._advance()

    def on_estimate(self, sender: int, payload: bytes, t_recv: float | None = None) -> None:
        """A message on in-neighbour ``sender``'s (1-based) estimate key."""
        t_recv = time.time() if t_recv is None else t_recv
        with self.lock:
            if len(payload) > self.sizes.estimate:  # before any decoding: its cost is bounded by the run's
                self._reject(_oversize(payload, self.sizes.estimate), sender, keys.estimate(self.run, sender))
                return
            if not self.started.is_set():  # estimates kept until init says from which broadcast on it listens
                try:
                    msg = wire.decode(payload, kinds=("hello", "estimate"))
                except wire.WireError as exc:
                    self._reject(exc, sender, keys.estimate(self.run, sender))
                    return
                if msg.kind == "estimate":
                    if len(self.early) == self.early.maxlen:  # the oldest goes: counted, on whom it crowds out
                        self._reject(wire.WireError("overflow", "too many estimates before init"), sender,
                                     keys.estimate(self.run, sender))
                    self.early.append((sender, payload, t_recv))
                else:
                    self.received[sender, "hello"] += 1
                    if msg.sender == sender and sender in self.inbox.allowed:
                        self.heard.add(sender)
                return
            self._estimate(sender, payload, t_recv)
            if self.state is not None:
                self._advance()

    def _estimate(self, sender, payload, t_recv):
        try:
            msg = self.inbox.accept(sender, payload, self.step)
        except wire.WireError as exc:
            self._reject(exc, sender, keys.estimate(self.run, sender))
            return
        self.received[sender, msg.kind] += 1
        if msg.kind == "hello":
            self.heard.add(msg.sender)
            return
        if self.realtime:
            self._time(msg, t_recv)
        self.local.receive(msg.sender - 1, msg.step, msg.seq, msg.arrays["xhat"])

    def _replay_early(self):
        """At init: the estimate-key messages that came before it. A fresh agent of a crash fault joins at
        its neighbours' counts; what they broadcast before is not its to hear (dropped, not rejected)."""
        early, self.early = self.early, collections.deque(maxlen=EARLY_KEPT)
        for sender, payload, t_recv in early:
            if sender in self.inbox.allowed:
                try:
                    seq = wire.decode(payload, kinds=("hello", "estimate")).seq
                except wire.WireError:
                    seq = None
                if seq is not None and seq < self.inbox.heard(sender):
                    continue
            self._estimate(sender, payload, t_recv)

    def on_control(self, payload: bytes) -> None:
        """A message on the run's control key: the plant's stop."""
        try:
            if len(payload) > self.sizes.control:
                raise _oversize(payload, self.sizes.control)
            reason = inbox.control_reason(wire.decode(payload, kinds=("stop",)))
        except wire.WireError as exc:
            with self.lock:
                self._reject(exc, "plant", keys.control(self.run))
            return
        with self.lock:
            self.received["plant", "stop"] += 1
        self._end(EXIT_PLANT_GONE, f"the plant stopped the run: {reason}")

    def plant_vanished(self) -> None:
        """The plant's liveliness token is gone. Its stop on the control key (an interrupted or failed run) may
        still be on its way on another key: it gets :data:`VANISH_GRACE_S` to explain first."""
        t = threading.Timer(VANISH_GRACE_S, self._end, args=(EXIT_PLANT_GONE, "the plant vanished (liveliness "
                                                                              "token gone)"))
        t.daemon = True
        t.start()

    def _time(self, msg, t_recv):
        """Realtime: an estimate's send time, for latency and information age (lock held)."""
        t_sent = msg.meta.get("t")
        if t_sent is None:
            return
        if not inbox.finite_float(t_sent) or abs(t_recv - t_sent) > CLOCK_SKEW_S:
            self._reject(wire.WireError("bad_time", f"robot {msg.sender}'s send time {t_sent!r}: used, untimed"),
                         msg.sender, keys.estimate(self.run, msg.sender))
            return
        self.latency_ms[msg.sender].append((t_recv - t_sent) * 1e3)
        self.sent_t[self.local.slot[msg.sender - 1], msg.step] = t_sent

    def _reject(self, exc, sender, key: str):
        """Count (and log, the first few of each sender and reason) a message dropped from ``sender`` (the
        plant, or the robot whose key carried it: in a secure run, the only identity that may write there)."""
        self.rejected[sender, exc.reason] += 1
        if self.rejected[sender, exc.reason] <= 5:
            who = "the plant" if sender == "plant" else f"robot {sender}"
            logger.warning("robot %d rejected a message from %s on %s: %s", self.rid, who, key, str(exc)[:300])

    def rejections(self) -> dict:
        """What this agent rejected, by sender and reason: ``{"plant": {"stale": 1}, "2": {"oversize": 17}}``."""
        return _nested(self.rejected)

    def receipts(self) -> dict:
        """What this agent took, by sender and kind: ``{"2": {"estimate": 812, "hello": 40}, "plant": {...}}``."""
        return _nested(self.received)

    def _end(self, code, reason):
        if not self.finished.is_set():
            self.exit_code, self.exit_reason = code, reason
            self.finished.set()
            if self.changed is not None:
                self.changed.set()

    # ------------------------------------------------------------------ the tick
    def _ready(self, counts) -> bool:
        heard = self.inbox.heard
        for j, c in zip(self.in_nb, counts):
            if heard(j) < c:
                return False
        return True

    def _advance(self):
        """Run the waiting plant message if everything docs/how-it-is-computed.md makes usable at its step has arrived (lock held).

        ``self.state``: (kind, step, own position (array or raw bytes), the in-neighbours' counts, meta)."""
        kind, k, x, counts, meta = self.state
        if kind != "init" and not self.realtime and not self._ready(counts):
            if not self.waiting:
                self.waiting = True
                self.waited_ticks += 1
                self.wait_t0 = time.perf_counter()
            return
        if self.waiting:
            self.waiting = False
            self.wait_s += time.perf_counter() - self.wait_t0
        self.state = None
        self.step = k
        if kind == "state" and not meta.get("final"):  # a tick: one compiled call (sub-steps 2-4, trigger of k+1)
            if self.shared:
                self._frames(k, meta)
            if self.realtime:
                self.local.deliver(k)
                self._ages()  # (of what was just delivered)
            u, fired = self.local.tick(k, x, deliver=not (self.realtime or self.shared))
            self._report("input", k, u, fired)
            if self.viz is not None:
                self._visualise(k + 1, fired)
        elif kind == "init":  # step 0, or a fresh agent rejoining at step k
            self.cpu0 = time.process_time()
            self.started.set()
            self.local.broadcasts = int(meta.get("count", 0))
            if "z" in meta:  # its robot's own state, from the plant (a robot model that is not a point)
                self.local.place_robot(meta["z"], x)
            # a fresh agent never sees what its neighbours broadcast before it joined: count from here
            for j, c in zip(self.in_nb, counts):
                self.inbox.resume(j, c)
            self._replay_early()
            fired = self.local.trigger(k, x)
            self._report("init", k, self.zero_u, fired)
            if self.viz is not None:
                self._visualise(k, fired)
        elif kind == "state":  # this agent's process dies before step k+1 (a crash fault): no trigger for k+1
            self.local.deliver(k)  # sub-step 2 of step k: the link model decides what is usable now
            u = self.local.step(k, x)
            self.local.dnorm[0] = self.local.thr[0] = 0.0
            self._report("input", k, u, False)
            self.port.put_input(wire.encode("bye", self.rid, k, self.seq_input, self._samples(), crash=True,
                                            links=self.local.link_report(in_flight="dropped"),
                                            rejected=self.rejections(), received=self.receipts()))
            if self.viz is not None:
                self.viz.close()
            self._end(0, None)
        else:  # stop
            self.local.deliver(k)  # the last step has its delivery too (docs/how-it-is-computed.md), and its detector step
            if self.shared:
                self._frames(k, meta)
            self.local.detect(k, x)
            if self.realtime:  # neighbours' last broadcasts may still be in flight; take them, then leave
                threading.Timer(STOP_GRACE_S, self._bye_later, args=(k,)).start()
            else:  # every broadcast up to the last step is in; report and leave
                self._bye(k)
                self._end(0, None)

    def _frames(self, k, meta):
        """Sub-step 2 on a shared channel: hold the frames the plant says the medium delivers at step k."""
        for sender in self.local.deliver_frames(meta.get("frames", ()), late_ok=self.realtime):
            self._reject(wire.WireError("malformed", f"the plant delivers a frame of robot {sender + 1} at step {k} "
                                        "that never arrived"), "plant", keys.state(self.run, self.rid))

    def _bye_later(self, k):
        with self.lock:
            self._bye(k)
        self._end(0, None)

    def _report(self, kind, step, u, fired):
        """Report to the plant, then broadcast if the trigger of the next step fired.

        The report first: the plant's tick waits for it, while a broadcast is used only at the next step,
        whose tick carries the count a receiver waits for (docs/guide/launch.md)."""
        lo = self.local
        meta = (lo.broadcasts, fired, lo.missed(), lo.dnorm[0], lo.thr[0])
        if self.detect:  # with the detector's residual norms and alarm of this step, for the record
            ran = kind == "input"
            self.port.put_input(self.lay_report[kind].encode(self.rid, step, self.seq_input, u, lo.xhat[0],
                                                             lo.residual if ran else self.no_residual, *meta,
                                                             lo.alarm if ran else 0))
        else:
            self.port.put_input(self.lay_report[kind].encode(self.rid, step, self.seq_input, u, lo.xhat[0], *meta))
        self.seq_input += 1
        if fired:
            k_next = step + 1 if kind == "input" else step
            # realtime: its send time, for the receivers' latency and information age
            stamp = (time.time(),) if self.realtime else ()
            self.port.put_estimate(self.lay_est.encode(self.rid, k_next, lo.broadcasts - 1, lo.xhat[0], *stamp))

    def _ages(self):
        """Realtime: the age of each in-neighbour value this step uses (since its sender sent it) [ms]."""
        now = time.time()
        for s, stamp in enumerate(self.local.held_stamp):
            if stamp >= 0:
                t = self.sent_t[s, stamp]
                if t > 0.0:
                    self.age_ms.append((now - t) * 1e3)

    def _samples(self) -> dict | None:
        """Realtime: the latency and age samples for the plant's figures (arrays of the final report)."""
        if not self.realtime:
            return None
        out = {f"latency_ms {j}->{self.rid}": np.frombuffer(a, dtype=np.float64) if len(a) else np.zeros(0)
               for j, a in self.latency_ms.items()}
        out["age_ms"] = np.frombuffer(self.age_ms, dtype=np.float64) if len(self.age_ms) else np.zeros(0)
        return out

    def _visualise(self, k, fired):
        """A realtime agent's part of the recording at step k: the latency and information age of what it
        received since its last frame (the plant logs the estimates and broadcasts every agent reports)."""
        if self.viz is not None and k % self.viz.every == 0:
            self._timing(k)

    def _timing(self, k):
        seen = self.viz_seen
        lat = {}
        for j, a in self.latency_ms.items():
            if len(a) > seen.get(j, 0):
                lat[f"{j}-{self.rid}"] = float(np.median(np.frombuffer(a, dtype=np.float64)[seen.get(j, 0):]))
                seen[j] = len(a)
        age = None
        if len(self.age_ms) > seen.get("age", 0):
            age = float(np.median(np.frombuffer(self.age_ms, dtype=np.float64)[seen.get("age", 0):]))
            seen["age"] = len(self.age_ms)
        self.viz.timing(self.rid, k, lat, age)

    def _bye(self, step):
        delivered = {f"{j}->{self.rid}": self.inbox.heard(j) for j in self.in_nb}
        if self.viz is not None:
            self.viz.close()
        self.port.put_input(wire.encode("bye", self.rid, step, self.seq_input, self._samples(), delivered=delivered,
                                        links=self.local.link_report(),
                                        rejected=self.rejections(), received=self.receipts(),
                                        startup_s=self.startup_s,
                                        estimate_published=self.local.broadcasts, waited_ticks=self.waited_ticks,
                                        wait_s=self.wait_s, cpu_s=time.process_time() - getattr(self, "cpu0", 0.0),
                                        **self._last_detection()))

    def _last_detection(self) -> dict:
        """The final report's residual norms and alarm of the last step (a detecting run), if computed."""
        res = self.local.residual
        if not self.detect or not np.isfinite(res).all():
            return {}
        return {"residual": res.tolist(), "alarm": self.local.alarm}

    def status(self, now: float | None = None) -> bytes | None:
        """The agent's status for the plant while the run goes on, if there is news: its rejection counts, and
        the neighbour broadcast it has been waiting for (lockstep). None if nothing changed (lock held)."""
        now = time.perf_counter() if now is None else now
        meta = {"rejected": self.rejections()}
        if self.waiting and now - self.wait_t0 > WAIT_REPORT_S and self.state is not None:
            kind, k, _, counts, _ = self.state
            late = [(j, c) for j, c in zip(self.in_nb, counts) if self.inbox.heard(j) < c]
            if late:
                j, c = late[0]
                meta["waiting_for"] = {"robot": j, "broadcast": c - 1, "heard": self.inbox.heard(j), "step": k,
                                       "for_s": round(now - self.wait_t0, 3)}
        if meta == self.status_sent:
            return None
        self.status_sent = meta
        return wire.encode("status", self.rid, max(self.step, 0), 0, **meta)

    # ------------------------------------------------------------------ set-up and supervision
    def open(self, session):
        run, rid = self.run, self.rid
        self.session = session
        # this session holds robot rid's identity: the plant sees a second one that does (sim_server.identities)
        self.session_token = session.liveliness().declare_token(keys.session(run, rid, str(session.info.zid())))
        self.port.open(session, run, rid)
        self.subs = [transport.subscribe(session, keys.estimate(run, j),
                                         lambda s, j=j: self.on_estimate(j, s.payload.to_bytes()))
                     for j in self.in_nb]
        self.subs += [transport.subscribe(session, keys.state(run, rid), lambda s: self.on_state(s.payload.to_bytes())),
                      session.declare_subscriber(keys.control(run), lambda s: self.on_control(s.payload.to_bytes())),
                      session.liveliness().declare_subscriber(keys.alive(run, "plant"), self._on_alive, history=True)]

    def _on_alive(self, sample):
        import zenoh

        if sample.kind == zenoh.SampleKind.DELETE:
            self.plant_vanished()
        else:
            self.plant_alive = True

    def begin_startup(self) -> None:
        """Begin the start-up (then :meth:`startup_step` until it says False): hello on the estimate key until
        every in-neighbour's hello arrived and the plant's subscriber matches; then declare the liveliness token
        and keep saying hello, less often, until the plant's init.

        The start-up deadline is for a plant that never shows up: while the plant is alive (its liveliness
        token) this agent waits for the init as long as the plant lives. A plant that is still computing its
        design, or an agent still loading or compiling its kernels, is not a dead one; the plant's own start-up
        timeout ends the run if some agent never gets ready."""
        self.deadline = time.monotonic() + 3 * self.opts.timeout
        self.token = None
        self.next_hello = 0.0
        self.hello_gap = 0.0  # [s] until the next hello while not ready (0: the next round)

    def startup_step(self) -> bool:
        """One round of the start-up: a hello, and the liveliness token once ready; False once started (or
        ended)."""
        if self.started.is_set() or self.finished.is_set():
            self.last_activity = time.monotonic()
            return False
        now = time.monotonic()
        if now > self.deadline and not self.plant_alive:  # (a live plant ends a start-up that goes wrong)
            self._end(EXIT_PLANT_GONE, f"start-up timed out ({self.unready()})")
            return False
        if now >= self.next_hello:
            self.port.put_estimate(wire.encode("hello", self.rid, 0, 0))
            self.hello_gap = READY_HELLO_EVERY_S if self.token is not None else \
                min(READY_HELLO_EVERY_S, max(HELLO_EVERY_S, self.hello_gap * HELLO_BACKOFF))
            self.next_hello = now + self.hello_gap
        with self.lock:
            heard_all = self.heard >= set(self.in_nb)
        if self.token is None and heard_all and self.port.reaches_plant():
            self.token = self.session.liveliness().declare_token(keys.alive(self.run, self.rid))
            self.startup_s = time.monotonic() - self.t_start
            logger.info("robot %d ready after %.3f s", self.rid, self.startup_s)
        return True

    def supervise_step(self, now: float | None = None) -> None:
        """One look at a running agent (its process's main loop, four times a second): a plant silent too long
        ends it; news goes to the plant in a status."""
        now = time.monotonic() if now is None else now
        if now - self.last_activity > self.opts.timeout:
            self._end(EXIT_PLANT_GONE, f"no message from the plant for {self.opts.timeout} s")
        if now >= self.next_status:
            self.next_status = now + STATUS_EVERY_S
            with self.lock:
                payload = None if self.finished.is_set() else self.status()
            if payload is not None:
                self.port.put_input(payload)

    def leave(self) -> int:
        """The ended agent says why (the plant's own stop is the plant's to explain; a vanished plant is this
        agent's) and gives its exit status."""
        if self.exit_reason:
            told = self.exit_reason.startswith("the plant stopped the run")
            level = logging.INFO if told else logging.WARNING  # (a stop told by the plant is not news)
            logger.log(level, "robot %d exiting: %s", self.rid, self.exit_reason)
            if not self.started.is_set() and self.token is None:
                logger.log(level, "robot %d was not ready: %s", self.rid, self.unready())
        return self.exit_code

    def unready(self) -> str:
        """What this agent's start-up still waits for (its liveliness token is not declared)."""
        with self.lock:
            silent = sorted(set(self.in_nb) - self.heard)
        what = [f"no hello from in-neighbours {silent[:8]}"] if silent else []
        if not self.plant_alive:
            what.append("the plant's liveliness token never seen")
        elif not self.port.reaches_plant():
            what.append("its input never matched the plant's subscriber")
        return "; ".join(what) or "nothing (ready, its token not declared yet)"


def _oversize(payload: bytes, limit: int) -> wire.WireError:
    return wire.WireError("oversize", f"{len(payload)} bytes, more than the {limit} the run's largest message on "
                                      "the key takes (not decoded)")


def _nested(counter) -> dict:
    """``{(sender, what): n}`` as ``{"sender": {"what": n}}`` (a report's form: msgpack and JSON keys are text)."""
    out: dict = {}
    for (sender, what), n in sorted(counter.items(), key=lambda kv: (str(kv[0][0]), kv[0][1])):
        out.setdefault(str(sender), {})[what] = n
    return out


def realtime_priority() -> str:
    """Realtime mode, once the links are up: the threads that receive this agent's messages and run its ticks
    (Zenoh's) at a realtime priority, and quick hand-overs of the interpreter between threads."""
    scheduling.quick_thread_switches()
    return scheduling.realtime_transport()


def _wait_for_line() -> str:
    """A standby agent's wait for its line on stdin ("go", or end of input), in short waits that let a stop
    request through (:func:`etswarm.runtime.stopping.check`)."""
    import select

    while not select.select([sys.stdin], [], [], 0.2)[0]:
        stopping.check()
    stopping.check()  # a stop request wins over what arrived meanwhile
    return sys.stdin.readline().strip()


def _per_robot(values, ids, flag: str, default=None) -> list:
    """``flag``'s values, one per robot of ``ids`` (in order), or ``default(rid)`` for each when it is absent."""
    values = list(values or [])
    if not values:
        return [default(r) if default else None for r in ids]
    if len(values) != len(ids):
        raise EtswarmError(f"{flag}: give it once per robot of --id {procargs.robot_list(ids)} ({len(ids)}), "
                           f"got {len(values)}")
    return values


def _links(values, ids) -> dict:
    """``--link I=ENDPOINT`` as ``{I: [ENDPOINT, ...]}``, each I a robot of this process."""
    out: dict = {}
    for v in values:
        i, sep, ep = str(v).partition("=")
        try:
            rid = int(i)
        except ValueError:
            rid = None
        if not sep or not ep or rid not in ids:
            raise EtswarmError(f"--link {v}: expected I=ENDPOINT with I one of this process's robots "
                               f"({procargs.robot_list(ids)})")
        out.setdefault(rid, []).append(ep)
    return out


def _design(args, scn) -> Design:
    if args.lambda_m is not None and (args.mu is not None or scn.trigger.kind != "lyapunov"):
        # handed the design quantities by the launcher: no eigen-solve here (a fresh agent starts faster)
        return Design(lambda_M=args.lambda_m, mu=args.mu, mu_theory=None, lyapunov=None)
    dsg = design(scn)
    if args.lambda_m is not None:
        dsg = Design(lambda_M=args.lambda_m, mu=dsg.mu, mu_theory=dsg.mu_theory, lyapunov=dsg.lyapunov)
    return dsg


def _sessions(args, scn, robots, links: dict) -> list:
    """A Zenoh session for each robot of the process, its own identity and access rules on its own port, linked
    also to its ``links`` (``--link``: a big team's graph neighbours, docs/guide/big-teams.md):
    ``[(robot, session)]``. A session that cannot open closes those already open."""
    from viz import rerun_log

    ids = args.id
    creds = _per_robot(args.credentials, ids, "--credentials")
    listen = _per_robot(args.listen, ids, "--listen", lambda r: f"{{scheme}}/127.0.0.1:{procargs.DEFAULT_PORT + r}")
    parts = _per_robot(args.rerun_part, ids, "--rerun-part")
    connect = args.connect or [f"{{scheme}}/127.0.0.1:{procargs.DEFAULT_PORT}"]
    group = []
    try:
        for robot, cred, lst, part in zip(robots, creds, listen, parts):
            ep = startup.endpoints(scn, args.run, acl.agent_role(robot.rid), credentials=cred,
                                   insecure=args.insecure, listen=[lst], connect=connect + links.get(robot.rid, []),
                                   zenoh_config=args.zenoh_config)
            group.append((robot, startup.open_session(ep, scn, max_message_bytes=sizes.process_limit(
                robot.sizes.agent()))))
            # the plant logs every agent's estimates and broadcasts; only a realtime agent has figures of its own
            if args.mode == "realtime":
                robot.viz = rerun_log.process_logger(rerun_log.ViewerOptions.of(args, scn.dt, part=part), args.run,
                                                     scn)
    except BaseException:
        for _, session in group:
            session.close()
        raise
    return group


def main(argv=None) -> int:
    args = parse_args(argv)
    who = procargs.robot_list(args.id)
    logging.basicConfig(level=logging.WARNING - 10 * args.verbose, format=f"agent {who}: %(levelname)s %(message)s")
    stopping.install(sigterm_exit=143)  # (again, for a caller of main(): python -m agent installs it first)
    changed = threading.Event()
    group, codes = [], {}  # codes: the exit status of each robot that ended (its session closed)
    try:
        if args.run is None:
            raise EtswarmError("--run is required for an agent (the plant prints its run id)")
        keys.check_run_id(args.run)
        scn = scenario.load(args.config, overrides=args.overrides, trigger=args.trigger, tasks=args.tasks)
        bad = [r for r in args.id if not 1 <= r <= scn.n_robots]
        if bad:
            raise EtswarmError(f"--id {bad[0]}: robots are numbered 1..{scn.n_robots}")
        if args.standby and len(args.id) > 1:
            raise EtswarmError("--standby is for the fresh agent of one robot (a crash fault's restart)")
        dsg = _design(args, scn)
        links = _links(args.link, args.id)
        robots = [Robot(Options.of(args, rid), scn, dsg, changed=changed) for rid in args.id]
        if args.standby:  # ready: say so (the plant starts the run once it is), sleep until its robot's crash
            print("ready", flush=True)
            if _wait_for_line() != "go":
                return EXIT_PLANT_GONE  # the plant ended without needing it
            robots[0].t_start = time.monotonic()
        group = _sessions(args, scn, robots, links)
    except startup.SessionFailed as exc:
        print(f"agent {who}: error: {exc}", file=sys.stderr)
        return procargs.EXIT_PORT_TAKEN if exc.taken else 2
    except (EtswarmError, ValueError) as exc:
        print(f"agent {who}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # (a file it needs, its credentials say: unreadable)
        print(f"agent {who}: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return 2
    except Exception:  # a bug: its traceback, and a status the launcher ends the run on at once
        logger.exception("agent %s could not start", who)
        return procargs.EXIT_START_FAILED
    try:
        starting = []
        for robot, session in group:
            robot.open(session)
            # loading (on a fresh install: compiling) the kernels takes a while; the plant sees that this agent
            # is on its way meanwhile, and waits for it rather than taking it for missing
            starting.append(session.liveliness().declare_token(keys.starting(robot.run, robot.rid)))
        for robot in robots:
            robot.local.warm_up()
            robot.begin_startup()
        while any([robot.startup_step() for robot in robots]):  # (every robot's round, then one wait)
            time.sleep(HELLO_EVERY_S)
            stopping.check()
        for token in starting:
            token.undeclare()
        if robots[0].realtime and not args.no_realtime_priority:
            got = realtime_priority()
            if got.startswith("no realtime"):
                print(f"agent {who}: {got}: its inputs may be late on a loaded machine", file=sys.stderr)
        while len(codes) < len(group):
            changed.wait(0.25)
            changed.clear()
            stopping.check()
            for robot, session in group:
                if robot.rid in codes:
                    continue
                if robot.finished.is_set():
                    # an ended robot leaves the wire at once (a crash fault: its liveliness token goes, and its
                    # port is free for its fresh agent), while the others of its process run on
                    codes[robot.rid] = robot.leave()
                    session.close()
                else:
                    robot.supervise_step()
        return max(codes.values(), key=lambda c: (c != 0, c))
    except KeyboardInterrupt:
        return 130
    finally:
        for robot, session in group:
            if robot.rid not in codes:
                session.close()
        if args.credentials:  # a run whose launcher is gone (killed): its credentials go with its processes
            from etswarm.wire import credentials

            for cred in args.credentials:
                credentials.remove_own(cred, whole_run=True)
