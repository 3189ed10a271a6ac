"""The plant server: true positions, the clock and the recorder of a distributed run, over Zenoh (docs/guide/launch.md).

It publishes agent i's own position on ``etswarm/<run>/plant/<i>/state``
(to agent i only), collects inputs from ``etswarm/<run>/agent/<i>/input``,
integrates, records the same run folder as ``etswarm simulate`` and ends the
run. An agent that dies (its liveliness token vanishes) or stops answering
ends the run cleanly: the plant writes what it has, marked incomplete and
naming the agent, and tells every other process to stop.

This module wires the parts to Zenoh and runs them: :mod:`sim_server.intake`
(messages in), :mod:`sim_server.outbox` (messages out),
:mod:`sim_server.lockstep` and :mod:`sim_server.wallclock` (the two clocks),
:mod:`sim_server.steps` (the current step and its recording),
:mod:`sim_server.supervisor` (presence and restarts) and
:mod:`sim_server.summary` (the run folder's extra fields).
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from etswarm.wire import acl, keys, layout, sizes, startup, transport
from etswarm.app import procargs
from etswarm.engine import realtime, record
from etswarm.outputs import runfolder
from etswarm import scenario
from etswarm.runtime import scheduling, stopping
from etswarm.maths.analysis import design
from etswarm.errors import EtswarmError, RunAborted
from etswarm.app.progress import Progress
from sim_server import realfaults, summary
from sim_server.identities import Identities
from sim_server.intake import Intake
from sim_server.lockstep import LockstepClock
from sim_server.mirror import Mirror
from sim_server.outbox import Outbox
from sim_server.steps import RunState, StepRecorder, TickReports
from sim_server.supervisor import Presence, Supervisor
from sim_server.wallclock import RealtimeClock

LOOK_EVERY_S = 1.0  # how often the plant looks for suspects and duplicate identities during a run [s]
logger = logging.getLogger("sim_server")

EXIT_FAILED = 1
STARTING_WAIT_S = 600.0  # how long agents that are still loading (compiling) their kernels are waited for [s]
# an agent's start-up token gone, and no liveliness token for this long: its process ended [s]
STARTING_GONE_S = 5.0  # (a link that drops and comes back must not end a start-up)
EXIT_PORT_TAKEN = procargs.EXIT_PORT_TAKEN  # another process took the listen port: the launcher takes another


def parse_args(argv=None):
    p = procargs.Parser("python -m sim_server", description=__doc__.split("\n\n")[0])
    procargs.add_scenario(p)
    procargs.add_transport(p)
    p.add_argument("--out", help="run folder (default: a fresh one under runs/)")
    p.add_argument("--agent-timeout", type=procargs.positive_seconds, default=10.0,
                   help="seconds to wait for an agent's input before ending the run")
    p.add_argument("--startup-timeout", type=procargs.positive_seconds, default=60.0,
                   help="seconds to wait for every agent to join")
    p.add_argument("--agent-commands", default=None, metavar="JSON",
                   help="{robot: argv} to start a fresh agent with, for crash faults with a restart")
    p.add_argument("--observe", default=None, metavar="ENDPOINT",
                   help="listen for observers here: they read the run's mirror (etswarm/<run>/mirror/**), which "
                        "never slows the run")
    p.add_argument("--host-faults", default=None, metavar="JSON",
                   help="real faults between hosts to apply at the run's steps (etswarm launch --hosts plans them)")
    p.add_argument("--parts-closed", default=None, metavar="PATH",
                   help="create this file once this process's part of the recording (--rerun-part) and its fresh "
                        "agents' parts are complete (the launcher then merges them while the run folder is written)")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--no-plots", action="store_true")
    procargs.add_format(p)
    p.add_argument("--verdict-by-launcher", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("-v", "--verbose", action="count", default=0)
    args = p.parse_args(argv)
    if args.agent_commands is not None:
        try:
            cmds = json.loads(args.agent_commands)
        except ValueError as exc:
            p.error(f"--agent-commands: not JSON ({exc})")
        if not isinstance(cmds, dict) or not all(isinstance(k, str) and k.isdigit() and isinstance(v, list) and v
                                                 and all(isinstance(a, str) for a in v) for k, v in cmds.items()):
            p.error('--agent-commands: expected {"robot": ["argv", ...], ...}')
    try:
        args.host_faults = realfaults.parse(args.host_faults)
    except ValueError as exc:
        p.error(f"--host-faults: {exc}")
    return args


@dataclass(frozen=True)
class Options:
    """What the plant takes of its command line (the parsed ``args`` stop at :func:`main`)."""

    run: str
    mode: str = "lockstep"
    agent_timeout: float = 10.0  # [s]
    startup_timeout: float = 60.0  # [s]
    agent_commands: str | None = None  # {robot: argv} of the fresh agents of crash faults, as JSON
    host_faults: list = field(default_factory=list)
    no_realtime_priority: bool = False

    @classmethod
    def of(cls, args) -> "Options":
        return cls(run=args.run, mode=args.mode, agent_timeout=args.agent_timeout,
                   startup_timeout=args.startup_timeout, agent_commands=args.agent_commands,
                   host_faults=args.host_faults or [], no_realtime_priority=args.no_realtime_priority)


class ZenohPort:
    """The plant's publishers (each agent's state key, the run's control key): the outbox's port."""

    def open(self, session, run: str, n_robots: int) -> None:
        self.session = session
        self.pubs = [transport.reliable_publisher(session, keys.state(run, i + 1)) for i in range(n_robots)]
        self.ctl = transport.reliable_publisher(session, keys.control(run))

    def put_state(self, i: int, payload: bytes) -> None:
        transport.put(self.session, self.pubs[i], payload)

    def put_control(self, payload: bytes) -> None:
        transport.put(self.session, self.ctl, payload)

    def reaches(self, i: int) -> bool:
        return transport.has_subscriber(self.pubs[i])


class Plant:
    """The parts of the plant server of one run, wired together; Zenoh's callbacks come in here."""

    def __init__(self, opts: Options, scn, dsg, bar=None, *, viz=None, port=None):
        self.opts, self.scn = opts, scn
        self.run_id = keys.check_run_id(opts.run)
        self.realtime = opts.mode == "realtime"
        self.port = port if port is not None else ZenohPort()
        self.run = RunState(scn)
        self.recorder = record.Recorder(scn, dsg)
        self.reports = TickReports(scn.n_robots, scn.dims, self.recorder)
        self.viz = viz
        self.steps = StepRecorder(scn, self.recorder, self.reports, viz, bodies=self.run.bodies)
        self.intake = Intake(scn, self.reports.counts, realtime=self.realtime, run=self.run_id)
        self.presence = Presence(scn)
        self.mirror = Mirror(scn, self.run_id)
        self.outbox = Outbox(scn, self.port, realtime=self.realtime, presence=self.presence, mirror=self.mirror,
                             bodies=self.run.bodies)
        self.sup = Supervisor(scn, self.run, self.presence, self.outbox, self.reports.counts,
                              agent_timeout=opts.agent_timeout, startup_timeout=opts.startup_timeout,
                              commands=opts.agent_commands, evidence=self.intake.evidence)
        parts = (scn, self.run, self.reports, self.steps, self.outbox, self.presence, self.sup, self.intake)
        self.medium = None  # a shared channel: the plant arbitrates it
        if self.realtime:
            self.clock = RealtimeClock(*parts, agent_timeout=opts.agent_timeout, bar=bar)
        else:
            self.clock = LockstepClock(*parts, bar=bar)
        if scn.model.channel.kind == "shared":
            from etswarm.engine.channel import SharedChannel
            from etswarm.maths import graph as graphs

            self.medium = SharedChannel(scn, layout.frame_bytes(scn.n_robots, scn.dims,
                                                                scn.model.channel.overhead_bytes),
                                        graphs.links(scn.adjacency))
            self.clock.medium = self.steps.medium = self.medium
            self.reports.broadcasts_since = []
        self.t0 = time.monotonic()
        # each robot whose start-up token was seen (etswarm.wire.keys.starting): None while it is there (the agent
        # is on its way), else when it went (monotonic) [s]
        self.start_tokens: dict = {}
        self.priority = None  # realtime: what the OS granted the clock and the transport (realtime_priority)
        self.identities = Identities()  # the sessions of each identity, and sessions nobody owns
        self.suspected: set = set()  # senders already reported as suspect during the run
        self.session = None
        self.next_look = 0.0  # when the main thread next looks at identities and suspects (monotonic) [s]
        if viz is not None:
            self.sup.on_event = viz.event
        self.real = realfaults.RealFaults(opts.host_faults, self.run,
                                          on_event=viz.event if viz is not None else None,
                                          alive=lambda: set(self.sup.alive))

    # ------------------------------------------------------------------ callbacks
    def on_alive(self, sample):
        import zenoh

        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if who.isdigit():
            with self.run.lock:
                self.sup.on_alive(int(who), sample.kind == zenoh.SampleKind.PUT)

    def on_session(self, sample):
        """A session token (``etswarm/<run>/session/<robot>/<zid>``): which session holds which identity."""
        import zenoh

        parts = str(sample.key_expr).split("/")
        if len(parts) == 5 and parts[3].isdigit():
            with self.run.lock:
                self.identities.on_token(parts[3], parts[4], sample.kind == zenoh.SampleKind.PUT, time.monotonic())

    def on_starting(self, sample):
        """An agent's start-up token: it is loading (or compiling) its kernels, on its way to join."""
        import zenoh

        who = str(sample.key_expr).rsplit("/", 1)[-1]
        if who.isdigit():
            gone = sample.kind != zenoh.SampleKind.PUT  # (ready: its liveliness token came first; or it ended)
            with self.run.lock:
                self.start_tokens[int(who)] = time.monotonic() if gone else None

    def on_input(self, who: int, payload: bytes) -> None:
        """A message on robot ``who``'s input key."""
        with self.run.lock:
            kind, value = self.intake.read(who, payload)
            if kind in ("init", "input"):
                if self.clock.on_report(kind, value):
                    self.mirror.report(who, kind, payload, value)
            elif kind == "status":
                pass  # kept by the intake, for the summary and a failure's evidence
            elif kind == "crash":
                self.reports.agent_died(who)
            elif kind == "bye" and "residual" in value and value.get("step") == self.scn.steps:
                self.recorder.set_detection(self.scn.steps, who - 1, value["residual"], value.get("alarm", 0))
            if kind == "bye" and self.run.phase == "bye" \
                    and len(self.intake.finals) == len(self.presence.expected(self.scn.steps)):
                self.run.finish()  # the main thread ends the run now, not at its next look

    # ------------------------------------------------------------------ set-up and the main thread
    def open(self, session, token=None):
        """Subscribe and publish on ``session``; ``token``: the plant's liveliness token if ``main`` declared it
        already (as soon as the session was open, before the plant's own start-up work)."""
        run = self.run_id
        self.session = session
        self.port.open(session, run, self.scn.n_robots)
        self.subs_in = [transport.subscribe(session, keys.input_(run, i),
                                            lambda s, i=i: self.on_input(i, s.payload.to_bytes()))
                        for i in range(1, self.scn.n_robots + 1)]
        self.sub_alive = session.liveliness().declare_subscriber(keys.all_alive(run), self.on_alive, history=True)
        self.sub_starting = session.liveliness().declare_subscriber(keys.all_starting(run), self.on_starting,
                                                                    history=True)
        self.sub_sessions = session.liveliness().declare_subscriber(keys.all_sessions(run), self.on_session,
                                                                    history=True)
        self.token = token if token is not None else session.liveliness().declare_token(keys.alive(run, "plant"))

    def start(self):
        """Wait for every agent's token and for each state publisher to reach its agent, then send init. An
        agent that is still starting (its start-up token is there: it loads or compiles its kernels) is waited
        for up to :data:`STARTING_WAIT_S`; one that never showed up, up to ``--startup-timeout``."""
        run, sup = self.run, self.sup
        t0 = time.monotonic()
        while True:
            with run.lock:
                ready = sup.all_present()
            if ready and all(self.port.reaches(i) for i in range(self.scn.n_robots)) and sup.standbys_ready():
                break
            now = time.monotonic()
            with run.lock:
                ended = sorted(r for r, t in self.start_tokens.items()
                               if t is not None and r not in sup.alive and now - t > STARTING_GONE_S)
            if ended:  # (not worth the whole start-up timeout: it will not come back)
                who = f"agent {ended[0]}" if len(ended) == 1 else f"agents {ended}"
                raise RunAborted(f"start-up failed: {who} ended before the run began (its process exited; its own "
                                 "error says why)", ended)
            if now - t0 > self.opts.startup_timeout:
                with run.lock:
                    missing = sup.never_joined()
                    on_the_way = sorted(r for r in missing
                                        if r in self.start_tokens and self.start_tokens[r] is None)
                    sleepy = sorted(r for r in sup.sleeping if r not in sup.ready)
                if not missing and sleepy:
                    raise RunAborted(f"start-up timed out: the agents started ahead of the crashes of robots {sleepy} "
                                     f"were not ready after {now - t0:.0f} s", sleepy)
                if not on_the_way or now - t0 > STARTING_WAIT_S:
                    why = (f"agents {on_the_way} were still starting (loading their kernels) after {now - t0:.0f} s"
                           if on_the_way else f"agents {missing} never joined")
                    raise RunAborted(f"start-up timed out: {why}", missing)
            time.sleep(0.01)
            stopping.check()
            self.look(now)
        run.startup_s = time.monotonic() - self.t0
        with run.lock:
            run.phase = "init"
            run.last_progress = time.monotonic()
            self.outbox.send("init", 0, run.x, self.reports.counts)

    def supervise(self):
        """Main thread: wait for the run to end (starting fresh agents, restarts, timeouts meanwhile)."""
        run = self.run
        while not run.done.is_set():
            run.wake.wait(0.2)
            stopping.check()
            if run.wake.is_set():
                run.wake.clear()
                self.sup.start_queued()
                if run.phase == "restart":
                    self.clock.restart()
                    continue
            with run.lock:
                self.sup.check_lockstep(time.monotonic(), self.reports.got, self.intake.finals)
            self.look()
        self.next_look = 0.0  # a last look: what became reportable in the run's last second is said too
        self.look()
        if run.error:
            raise RunAborted(run.error, run.missing)

    def look(self, now: float | None = None) -> None:
        """Once a second: say (log and event log) what is newly suspect, a sender whose messages are rejected
        beyond an honest run's rate, and a session that holds an identity twice or none."""
        now = time.monotonic() if now is None else now
        if now < self.next_look:
            return
        self.next_look = now + LOOK_EVERY_S
        peers = list(self.session.info.peers_zid()) if self.session is not None else []
        with self.run.lock:
            step = self.run.step
            found = self.identities.check(peers, now, step)
            rejected = summary.rejections(self.intake)
            for s in summary.suspects(rejected, self.scn.dt * max(step, 1)):
                if s["sender"] not in self.suspected:
                    self.suspected.add(s["sender"])
                    who = "the plant" if s["sender"] == "plant" else f"robot {s['sender']}"
                    found.append(f"{who} is suspect: {s['rejected']} of its messages rejected ("
                                 + ", ".join(f"{r} {n}" for r, n in s["reasons"].items())
                                 + f"), reported by {', '.join(s['reported_by'])}")
        for text in found:
            logger.warning("%s", text)
            if self.viz is not None:
                self.viz.event(step, "WARN", text)

    def warm_up(self) -> None:
        """Load (on a fresh install: compile) every kernel the plant runs, before the run starts: compiled at its
        first tick, it would stall the run (and the wait would be blamed on the agents)."""
        import numpy as np

        from etswarm.maths import actuator, noise
        from etswarm.network import links as netlinks

        scn = self.scn
        n, dims = scn.n_robots, scn.dims
        self.recorder.warm_up()
        if self.viz is not None:
            self.viz.warm_up()
        gone, u = np.zeros(n, dtype=np.bool_), np.zeros((n, dims))
        netlinks.apply_crash_policy(u, gone, np.zeros(n, dtype=np.bool_), np.zeros((n, dims)))
        netlinks.silence(gone, np.zeros(n, dtype=np.bool_), np.zeros(n), np.zeros(n))
        if scn.position_std or scn.input_std:
            noise.actuate(u, np.zeros((n, dims)), gone)
        if scn.actuator is not None and scn.actuator.any:
            actuator.apply(0, np.arange(n, dtype=np.int64), u, *scn.actuator.arrays())
        if self.medium is not None:
            self.medium.warm_up()

    def execute(self):
        """Start the run and drive it to its end (RunAborted if it fails)."""
        self.sup.prepare_standbys()
        self.warm_up()  # (while the agents load theirs)
        logger.info("run %s waiting for %d agents", self.run_id, self.scn.n_robots)
        self.start()
        if self.realtime:
            if not self.opts.no_realtime_priority:
                self.priority = realtime_priority()
                refused = [f"{who}: {got}" for who, got in self.priority.items() if got.startswith("no realtime")]
                if refused:
                    print(f"sim_server: {'; '.join(refused)}: deadlines may be missed on a loaded machine",
                          file=sys.stderr)
            try:
                self.clock.run_loop()
            finally:
                scheduling.ordinary_thread()  # the run folder and the plots are no realtime work
        self.supervise()

    def close(self, *, complete: bool, wall_s: float, error=None, missing=()):
        """Stop taking messages and gather the run: ``(RunResult, extra summary fields, extra series)``."""
        run = self.run
        with run.lock:
            run.phase = "closed"  # late callbacks change nothing from here on
            self.steps.flush()  # the ticks kept since the last chunk
            if self.viz is not None:
                self.viz.close()
            net = (summary.link_summary(self.scn, self.intake, self.recorder, self.sup) if self.medium is None
                   else self.medium.accounting())  # (on a shared channel the plant counts every frame itself)
            res = self.recorder.result(complete=complete, wall_time_s=wall_s, network=net,
                                       missed=self.scn.network.active)
            if self.medium is not None:
                res.channel = self.medium.series(res.steps_done)
            if run.bodies is not None:
                res.robot = run.bodies.record(res.steps_done)
            extra = summary.extra_fields(mode=self.opts.mode, run_id=self.run_id, run=run, intake=self.intake,
                                         reports=self.reports, outbox=self.outbox, error=error, missing=missing)
            if run.diverged_at is not None:
                extra["diverged"] = record.diverged(self.scn, run.diverged_at)
            if self.medium is not None:
                extra["channel"] = self.medium.summary(res.steps_done)
                if self.realtime:  # reported after the last step (the agents behind the clock): never on the medium
                    extra["channel"]["broadcasts_after_the_last_step"] = len(self.reports.broadcasts_since)
            extra["identities"] = self.identities.summary()
            if self.real.faults:  # what the kernel was told to do to the hosts' links, and when (the launcher
                extra["hosts"] = {"faults": self.real.applied}  # adds the layout and the kernel's counters)
        series = {}
        if self.realtime:
            rt, series = self.clock.figures(self.intake)
            extra.update(rt)
            extra["realtime_priority"] = self.priority or "left as it was (--no-realtime-priority)"
        self.sup.release()
        return res, extra, series


def realtime_priority() -> dict:
    """Realtime mode, on the clock's thread once every agent is in: the clock at a realtime priority above
    the transport's threads (which take the agents' reports) and on one CPU of its own choosing, and quick
    hand-overs between threads. What each got, in words (``summary.json``'s ``realtime_priority``)."""
    scheduling.quick_thread_switches()
    transport_got = scheduling.realtime_transport()
    return {"clock": scheduling.realtime_clock_thread(), "clock_cpu": scheduling.pin_thread(),
            "transport": transport_got}


def forget_orphaned(cred_dir) -> None:
    """A run whose launcher is gone (killed): its credentials go with the processes that hold them."""
    if cred_dir:
        from etswarm.wire import credentials

        if credentials.remove_own(cred_dir, whole_run=True):
            print("sim_server: the launcher is gone; the run's credentials are removed", file=sys.stderr)


def main(argv=None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * args.verbose, format="plant: %(levelname)s %(message)s")
    stopping.install()  # (again, for a caller of main(): python -m sim_server installs it before its imports)
    try:
        scn = scenario.load(args.config, overrides=args.overrides, trigger=args.trigger, tasks=args.tasks)
        if args.run is None:
            args.run = keys.new_run_id()
        keys.check_run_id(args.run)
        ep = startup.endpoints(scn, args.run, acl.PLANT, credentials=args.credentials, insecure=args.insecure,
                               listen=args.listen or [f"{{scheme}}/127.0.0.1:{procargs.DEFAULT_PORT}"],
                               connect=args.connect, zenoh_config=args.zenoh_config)
        if args.observe:
            transport.session_config(args.zenoh_config, listen=[args.observe], tls=ep.tls)
        out = runfolder.fresh_out(args.out) if args.out else runfolder.new_run_dir("runs", f"{scn.name}-{args.mode}")
        largest = sizes.of_run(scn, realtime=args.mode == "realtime").plant()
        session = startup.open_session(ep, scn, max_message_bytes=sizes.process_limit(largest))
    except startup.SessionFailed as exc:
        print(f"sim_server: error: {exc}", file=sys.stderr)
        return EXIT_PORT_TAKEN if exc.taken else 2
    except (EtswarmError, ValueError) as exc:
        print(f"sim_server: error: {exc}", file=sys.stderr)
        return 2
    # the agents see the plant is there while it computes the design (seconds for hundreds of robots, longer on
    # a machine its agents keep busy): a ready agent waits for a live plant, and starts up on its own meanwhile
    token = session.liveliness().declare_token(keys.alive(args.run, "plant"))
    try:
        dsg = design(scn)
    except (EtswarmError, ValueError) as exc:
        session.close()
        print(f"sim_server: error: {exc}", file=sys.stderr)
        return 2
    bar = Progress(dt=scn.dt, enabled=not args.quiet, unit="ticks")
    from viz import rerun_log

    viz = rerun_log.process_logger(rerun_log.ViewerOptions.of(args, scn.dt), args.run, scn)
    if viz is not None:
        viz.static()
    plant = Plant(Options.of(args), scn, dsg, bar, viz=viz)
    if args.observe:
        try:
            plant.mirror.open(args.zenoh_config, args.observe, tls=ep.tls,
                              access_control=acl.for_mirror(args.run) if ep.tls else None)
        except Exception as exc:
            session.close()
            taken = transport.port_taken(exc)
            print(f"sim_server: error: cannot listen for observers on {args.observe}"
                  + (" (the port is taken)" if taken else f" ({exc})"), file=sys.stderr)
            return EXIT_PORT_TAKEN if taken else 2
    status, error, missing = 0, None, []
    t_start = time.monotonic()
    try:
        plant.open(session, token)
        plant.real.start()
        plant.execute()
    except RunAborted as exc:
        if stopping.orphaned():  # the agents leave as the plant does: the launcher's death is the cause
            status, error = 130, f"interrupted: the process that started the plant is gone (then: {exc})"
        else:
            status, error, missing = EXIT_FAILED, str(exc), exc.missing
        plant.outbox.abort(error)
    except KeyboardInterrupt:
        status, error = 130, ("interrupted: the process that started the plant is gone"
                              if stopping.parent_gone.is_set() else "interrupted")
        plant.outbox.abort(error)
    finally:
        # from here on the run folder is being written: a second Ctrl-C or SIGTERM must not cut it short
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        bar.close()
        plant.real.stop()  # (a fault still on is healed first)
        res, extra, series = plant.close(complete=status == 0, wall_s=time.monotonic() - t_start, error=error,
                                         missing=missing)
        if args.parts_closed:  # this process's part and its fresh agents' are complete: they may be merged now
            try:
                Path(args.parts_closed).touch()
            except OSError:
                pass
        try:
            summary_ = runfolder.write(res, out, extra_summary=extra, plots=not args.no_plots and res.steps_done > 1,
                                       extra_series=series, formats=args.format)
            print(runfolder.headline(out, summary_))
            if args.mode == "realtime" and not args.verdict_by_launcher and summary_.get("steps_done", 0) > 1:
                held, line = realtime.verdict(summary_)
                print(line if held else f"sim_server: {line}", file=sys.stdout if held else sys.stderr)
        finally:
            plant.mirror.close()
            session.close()
            forget_orphaned(args.credentials)
    if error and status != 130:  # (an interrupt is the user's own doing: the headline says INCOMPLETE)
        print(f"sim_server: run ended early: {error}", file=sys.stderr)
    return status
