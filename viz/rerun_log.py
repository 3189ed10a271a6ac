"""rerun logging of a run: one recording per run, each process logging its own part (docs/reference/run-folder.md).

Entities (robots 1..N, links ``j-i``; 3-D archetypes when the scenario is 3-D, 2-D otherwise):

- the world: ``world/robots/<i>/true`` (one colour per robot, labelled), ``world/robots/<i>/trail`` (the
  last second of its path), ``world/robots/crashed`` (a ring on each robot whose agent is gone),
  ``world/desired/centroid`` and ``world/desired/formation`` (the desired polygon, when those tasks are on),
  ``world/estimates/<i>`` (where agent i believes every robot is, faded; every agent's up to 32 robots, else
  agent 1's, or ``--view-agent I``'s);
- the network, between the robots' current positions: ``world/network/links`` every link of the graph,
  ``world/network/cut`` the links a cut or partition blocks now, ``world/network/messages/<fate>`` each
  broadcast on each link it travels, in the frame after what happened to it (``delivered``,
  ``delivered_late`` (after a delay), ``lost``, ``cut``, ``stale``, ``dropped``); ``network/links/<j>-<i>/counts``
  the link's messages so far (sent, delivered, lost, cut, stale, dropped), up to 64 links;
- time series: ``errors/estimation/<i>``, ``errors/centroid``, ``errors/formation``,
  ``messages/per_second/<i>`` (robot i's broadcasts per second); realtime runs add
  ``realtime/latency_ms/<j>-<i>``, ``realtime/age_ms/<i>`` (logged by the receiving agent) and
  ``realtime/deadline_misses``; a shared channel (``channel.kind = "shared"``) adds ``channel/busy`` (the
  fraction of the time since the last frame it carried a frame) and ``channel/collided_per_s``, and draws
  no per-message fates (the medium, not the link model, decided those: see ``summary.json``);
- text logs: ``log/events`` (crash, restart, rejoin, cut and partition start and end, deadline misses, with
  levels) and ``log/broadcasts/<i>`` (each broadcast of robot i, level DEBUG).

The network view is :class:`etswarm.network.replay.Replay` of the run's broadcasts: the link model's fate of
each message, the same counts as ``summary.json`` in the batch and lockstep engines. Frames are logged every
``every`` steps and buffered, then sent as columns (``send_columns``); the messages of the steps between two
frames are drawn together in the later frame, so every broadcast is in the recording once per link. Two
timelines: ``sim_time`` (seconds) and ``step``. Visualisation is a sink: any failure is reported once and
logging stops, the run goes on.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

APP_ID = "etswarm"
FLUSH_FRAMES = 50  # frames buffered before a send_columns
TRAIL_S = 1.0  # seconds of path in each trail
HEADING_M = 0.3  # the length of a heading arrow in the view [m]
SLOW_EVERY = 10  # trails and the formation polygon: every SLOW_EVERY-th frame
LINK_SERIES_MAX = 64  # more links than this: no time series per link (summary.json has every link's counts)
FLUSH_TIMEOUT_S = 5.0  # a viewer that stopped reading never holds a process longer than this
FATES = ("delivered", "delivered_late", "lost", "cut", "stale", "dropped")
FATE_COLOURS = {"delivered": (44, 160, 44, 255), "delivered_late": (31, 119, 180, 255), "lost": (214, 39, 40, 255),
                "cut": (255, 127, 14, 255), "stale": (148, 103, 189, 255), "dropped": (40, 40, 40, 255)}
LANES = {"delivered": 0, "delivered_late": 1, "lost": -1, "cut": 2, "stale": -2, "dropped": 3}  # beside the link
LINK_COLOUR = (150, 150, 150, 160)
CUT_COLOUR = (255, 127, 14, 110)
COUNT_NAMES = ("sent", "delivered", "lost", "cut", "stale", "dropped")  # (the accounting's counter columns)
LEVELS = ("DEBUG", "INFO", "WARN", "ERROR")


# matplotlib's tab10, and viridis at nine stops: the figures' colours, without importing matplotlib here
TAB10 = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
         (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
VIRIDIS = [(68, 1, 84), (71, 45, 123), (59, 82, 139), (44, 114, 142), (33, 145, 140), (40, 174, 128),
           (94, 201, 98), (173, 220, 48), (253, 231, 37)]


def colours(n: int) -> np.ndarray:
    """One RGBA colour per robot (uint8, (N, 4)): tab10 up to ten robots, viridis (interpolated) above."""
    if n <= 10:
        rgb = np.array(TAB10[:n], dtype=float)
    else:
        stops = np.array(VIRIDIS, dtype=float)
        x = np.linspace(0.0, len(stops) - 1, n)
        rgb = np.stack([np.interp(x, np.arange(len(stops)), stops[:, c]) for c in range(3)], axis=1)
    return np.concatenate([np.round(rgb), np.full((n, 1), 255.0)], axis=1).astype(np.uint8)


def link_name(j: int, i: int) -> str:
    """``"j-i"`` of the 0-based link ``j -> i`` (robots 1..N)."""
    return f"{int(j) + 1}-{int(i) + 1}"


# ----------------------------------------------------------------------------- streams


def blueprint(n_robots: int, dims: int = 2):
    """The default layout, one for every kind of run: the world large (3-D for a 3-D scenario); beside it the
    estimation and tracking errors, broadcasts per second, messages per link and the realtime figures (tabs),
    and the event log. Time series show the whole run."""
    import rerun.blueprint as rrb

    everything = dict(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    series = dict(time_ranges=[rrb.VisibleTimeRange(tl, **everything) for tl in ("sim_time", "step")],
                  axis_x=rrb.TimeAxis(view_range=rrb.TimeRange(**everything)))  # the whole run, not a window
    world = (rrb.Spatial3DView(origin="world", name="world (robots, links, messages) [m]") if dims >= 3
             else rrb.Spatial2DView(origin="world", name="world (robots, links, messages) [m]"))
    return rrb.Blueprint(
        rrb.Horizontal(
            world,
            rrb.Vertical(
                rrb.TimeSeriesView(origin="errors/estimation", name="estimation errors ‖x − ⁱx̂‖ [m]",
                                   **series),
                rrb.TimeSeriesView(origin="errors", contents=["errors/centroid", "errors/formation"],
                                   name="tracking errors ‖σd − Jx‖ [m]", **series),
                rrb.TimeSeriesView(origin="messages/per_second", name="broadcasts per second per robot [1/s]",
                                   **series),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="network/links", name="messages per link, so far [messages]",
                                       **series),
                    rrb.TimeSeriesView(origin="realtime", name="realtime: latency, age [ms], misses [steps]",
                                       **series),
                    rrb.TimeSeriesView(origin="detection", name="fault detection: residuals ‖ⁱr_k‖ [m]", **series),
                    rrb.TimeSeriesView(origin="channel", name="shared channel: busy fraction, frames collided [1/s]",
                                       **series),
                ),
                rrb.TextLogView(origin="log", name="events and broadcasts"),
                row_shares=[2, 2, 2, 2, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def viewer_reachable(url: str, *, wait_s: float = 1.0) -> bool:
    """Whether something accepts TCP connections at the viewer URL's host and port (tried for ``wait_s``)."""
    import socket
    import time
    from urllib.parse import urlparse

    parsed = urlparse(url.replace("rerun+", "", 1))
    host, port = parsed.hostname or "127.0.0.1", parsed.port or 9876
    deadline = time.monotonic() + wait_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return True
        except OSError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.1)


def open_stream(run_id: str, *, n_robots: int, dims: int = 2, save: str | None = None, connect: str | None = None,
                spawn: bool = False, serve: bool = False, headless: bool = False):
    """A recording stream for this process's part of run ``run_id``, or None if no sink could be opened.

    Sinks: a file (``save``), a viewer (``connect`` URL, or one ``spawn`` starts on loopback), or a gRPC
    server for web viewers (``serve``). A viewer that is not there is reported once; the run goes on.
    """
    from etswarm.app import procargs

    try:
        import rerun as rr

        rec = rr.RecordingStream(APP_ID, recording_id=run_id)
        bp = blueprint(n_robots, dims)
        sinks = []
        if save:
            Path(save).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(save)))
        if spawn:
            rr.spawn(connect=False, hide_welcome_screen=True)
            connect = connect or "default"
        if connect:
            url = procargs.VIEWER_URL if connect == "default" else connect
            if viewer_reachable(url, wait_s=10.0 if spawn else 1.0):
                sinks.append(rr.GrpcSink(url))
            else:
                logger.warning("rerun: no viewer at %s; the run goes on without it", url)
        if serve:
            url = rec.serve_grpc(default_blueprint=bp)
            logger.warning("rerun: serving the recording at %s%s", url,
                           "" if headless else " (open it with `rerun --connect URL`)")
        elif sinks:
            rec.set_sinks(*sinks, default_blueprint=bp)
        else:
            return None
        if serve and sinks:
            logger.warning("rerun: --serve takes the place of the other sinks")
        return rec
    except Exception as exc:  # a viewer that is not there must never stop the run
        logger.warning("rerun: cannot open the recording (%s); the run goes on without it", exc)
        return None


class ViewerOptions:
    """Where a run process's part of the recording goes (its command line's rerun flags; the parsed ``args``
    stop at the process's ``main``)."""

    def __init__(self, *, connect=None, spawn=False, serve=False, headless=False, part=None, save=None,
                 every=1, background=False, view_agent=None):
        self.connect, self.spawn, self.serve, self.headless = connect, spawn, serve, headless
        self.part, self.save, self.every, self.background = part, save, every, background
        self.view_agent = view_agent

    @classmethod
    def of(cls, args, dt: float, *, part=None) -> "ViewerOptions":
        """The options of a process's command line; ``part``: this logger's part file, where a process runs
        several (an agent process of a group: one per robot), instead of ``--rerun-part``."""
        from etswarm.app import procargs

        # a realtime process logs from a sender thread: its clock (plant) or its ticks (agent) never wait for rerun
        return cls(connect=args.rerun_connect, spawn=args.spawn, serve=args.serve, headless=args.headless,
                   part=part if part is not None else _one(getattr(args, "rerun_part", None)), save=args.save,
                   every=procargs.rerun_every(args, dt),
                   background=getattr(args, "mode", "lockstep") == "realtime",
                   view_agent=getattr(args, "view_agent", None))


def _one(part):
    """A process's ``--rerun-part``: one path, or (an agent process, where it may repeat) the first given."""
    if isinstance(part, list):
        return part[0] if part else None
    return part


def process_logger(opts: ViewerOptions, run_id: str, scn):
    """The :class:`RunLogger` of a run process (plant or agent): a live viewer if asked, its part file if given;
    None if neither."""
    live = bool(opts.connect or opts.spawn or opts.serve)
    save = opts.part or (opts.save if live else None)
    if not (live or save):
        return None
    rec = open_stream(run_id, n_robots=scn.n_robots, dims=scn.dims, save=save, connect=opts.connect,
                      spawn=opts.spawn, serve=opts.serve, headless=opts.headless)
    return (RunLogger(rec, scn, every=opts.every, background=opts.background, view_agent=opts.view_agent)
            if rec is not None else None)


def merge_parts(parts: list[Path], out: Path, run_id: str, n_robots: int, dims: int = 2) -> Path | None:
    """Merge the per-process ``.rrd`` parts of one run into one recording file ``out``."""
    try:
        import rerun as rr
        import rerun.chunk as rch

        rec = rr.RecordingStream(APP_ID, recording_id=run_id, send_properties=False)
        rec.set_sinks(rr.FileSink(str(out)), default_blueprint=blueprint(n_robots, dims))
        for p in parts:
            if p.exists() and p.stat().st_size:
                rec.send_chunks(rch.RrdReader(str(p)).stream())
        rec.flush()
        rec.disconnect()
        return out
    except Exception as exc:
        logger.warning("rerun: could not merge the recording parts (%s)", exc)
        return None


# ----------------------------------------------------------------------------- the logger


class RunLogger:
    """Buffers frames of one process's part and sends them as columns. Every method is failure-safe; with
    ``background`` the work is done by a sender thread at a low priority (a realtime process's clock and
    ticks never wait for rerun)."""

    def __init__(self, rec, scn, *, every: int, background: bool = False, view_agent=None):
        from etswarm.app.procargs import view_agents
        from etswarm.maths import graph as graphs

        self.rec = rec
        self.scn = scn
        self.every = every
        self.n = scn.n_robots
        self.view = view_agents(view_agent, self.n)  # whose estimates it shows (N² points a frame for all)
        self.d3 = scn.dims >= 3
        self.col = colours(self.n)
        self.faded = self.col.copy()
        self.faded[:, 3] = 90
        self.links = graphs.links(scn.adjacency)
        self.frames: dict[str, list] = {}  # entity -> [(step, payload)]
        self.kinds: dict[str, str] = {}  # entity -> scalar | vector | points | arrows | text
        self.trail_len = max(2, int(round(TRAIL_S / (scn.dt * every))))
        self.trail: list = []
        self.frame_no = 0
        self.shown: dict[str, bool] = {}  # sparse entity -> whether its last frame showed anything
        self.alarm_prev = None  # each agent's alarm at the last detection frame
        self.replay = None  # the network view (plant and batch recordings), made at the first frame
        # a shared medium carries the broadcasts: the link model's replay would draw fates that never happened
        self.shared = scn.model.channel.kind == "shared"
        self.channel_prev = 0  # the step of the previous channel frame
        self.rate_prev = (0, np.zeros(self.n))  # (step, counts) of the previous frame: broadcasts per second
        self.schedule = _schedule_events(scn)
        self.next_event = 0
        self.misses = 0
        self.ok = rec is not None
        self.queue = None  # background: the frames go to a sender thread, off the caller's (a clock's) path
        if background and self.ok:
            import queue
            import threading

            self.queue = queue.SimpleQueue()
            self.sender = threading.Thread(target=self._send_queued, name="rerun-sender", daemon=True)
            self.sender.start()

    def _send_queued(self):
        """The sender thread: it logs what the caller queued, at a lower priority than the caller."""
        from etswarm.runtime import scheduling

        scheduling.background_thread()
        while True:
            job = self.queue.get()
            if job is None:
                return
            self._guard(*job)

    def _run(self, fn, *a):
        """``fn(*a)`` now, or on the sender thread."""
        if self.queue is not None:
            self.queue.put((fn, *a))
        else:
            self._guard(fn, *a)

    def _guard(self, fn, *a):
        if not self.ok:
            return
        try:
            fn(*a)
        except Exception as exc:
            self.ok = False
            logger.warning("rerun logging failed (%s); the run goes on without it", exc)

    def _p(self, a) -> np.ndarray:
        """World coordinates of positions ``a`` (..., n): x, y, z for a 3-D run, else x, y (a 1-D run on y = 0)."""
        a = np.asarray(a, dtype=float)
        d = 3 if self.d3 else 2
        if a.shape[-1] >= d:
            return a[..., :d]
        return np.concatenate([a, np.zeros(a.shape[:-1] + (d - a.shape[-1],))], axis=-1)

    def _buf(self, entity, kind, k, value):
        self.kinds[entity] = kind
        self.frames.setdefault(entity, []).append((int(k), value))

    def warm_up(self):
        """Load (or compile) the network view's kernel now, on a scratch replay: a link model's replay compiled
        at the first frame would stall a run that logs as it goes."""
        net = self.scn.network
        if self.ok and net is not None and net.active:
            from etswarm.network import replay as rp

            rp.Replay(self.scn).advance(np.zeros((1, self.n), dtype=np.bool_))

    # --- static
    def static(self):
        self._run(self._static)

    def _static(self):
        import rerun as rr

        scn, rec = self.scn, self.rec
        P, L, A = (rr.Points3D, rr.LineStrips3D, rr.Arrows3D) if self.d3 else (rr.Points2D, rr.LineStrips2D,
                                                                                 rr.Arrows2D)
        for i in range(self.n):
            rec.log(f"world/robots/{i + 1}/true", P.from_fields(colors=self.col[i], labels=str(i + 1), radii=0.08,
                                                                 show_labels=True), static=True)
            rec.log(f"world/robots/{i + 1}/trail", L.from_fields(colors=self.col[i], radii=0.01), static=True)
            if i in self.view:
                rec.log(f"world/estimates/{i + 1}", P.from_fields(colors=self.faded[i], radii=0.05), static=True)
            rec.log(f"errors/estimation/{i + 1}", rr.SeriesLines(colors=self.col[i], names=f"robot {i + 1} [m]"),
                    static=True)
            rec.log(f"messages/per_second/{i + 1}", rr.SeriesLines(colors=self.col[i], names=f"robot {i + 1} [1/s]"),
                    static=True)
            rec.log(f"realtime/age_ms/{i + 1}", rr.SeriesLines(colors=self.col[i], names=f"age at robot {i + 1} [ms]"),
                    static=True)
        rec.log("world/robots/crashed", P.from_fields(colors=[0, 0, 0, 90], radii=0.2, labels="crashed",
                                                      show_labels=True), static=True)
        rec.log("world/desired/centroid", P.from_fields(colors=[0, 0, 0, 255], radii=0.06, labels="desired centroid"),
                static=True)
        rec.log("world/desired/formation", L.from_fields(colors=[120, 120, 120, 255], radii=0.015), static=True)
        rec.log("world/network/links", A.from_fields(colors=LINK_COLOUR, radii=0.012), static=True)
        rec.log("world/network/cut", A.from_fields(colors=CUT_COLOUR, radii=0.03, labels="cut", show_labels=False),
                static=True)
        for fate in FATES:
            rec.log(f"world/network/messages/{fate}", A.from_fields(colors=FATE_COLOURS[fate], radii=0.028,
                                                                    labels=fate.replace("_", " "), show_labels=False),
                    static=True)
        rec.log("errors/centroid", rr.SeriesLines(names="centroid ‖σ1d − J1 x‖ [m]"), static=True)
        rec.log("errors/formation", rr.SeriesLines(names="formation ‖σ2d − J2 x‖ [m]"), static=True)
        rec.log("realtime/deadline_misses", rr.SeriesLines(names="deadline misses so far [steps]"), static=True)
        shades = [(127, 127, 127, 255), FATE_COLOURS["delivered"], FATE_COLOURS["lost"], FATE_COLOURS["cut"],
                  FATE_COLOURS["stale"], FATE_COLOURS["dropped"]]
        for j, i in self.links if len(self.links) <= LINK_SERIES_MAX else ():
            name = link_name(j, i)
            rec.log(f"network/links/{name}/counts", rr.SeriesLines(
                colors=shades, names=[f"{name} {c} [messages]" for c in COUNT_NAMES]), static=True)
            rec.log(f"realtime/latency_ms/{name}", rr.SeriesLines(names=f"latency {name} [ms]"), static=True)
        if scn.detection is not None:
            for i in range(self.n):
                rec.log(f"detection/residual/{i + 1}", rr.SeriesLines(
                    colors=self.col, names=[f"agent {i + 1}: ‖r{k + 1}‖ [m]" for k in range(self.n)]), static=True)
            rec.log("detection/threshold", rr.SeriesLines(colors=(0, 0, 0, 255), names="threshold [m]"),
                    static=True)

    # --- fault detection (etswarm.maths.detection)
    def detection_frame(self, k, residual, alarm_rows, k0):
        """At step k: each agent's residual norms ``residual`` (N, N) [m] and the threshold, and a text log
        entry wherever an agent's alarm (``alarm_rows`` (R, N), steps ``k0 .. k0 + R - 1``) was raised, moved to
        another robot, or cleared."""
        self._run(self._detection_frame, int(k), np.array(residual, dtype=float), np.array(alarm_rows,
                                                                                           dtype=np.int64), int(k0))

    def _detection_frame(self, k, residual, alarm_rows, k0):
        from etswarm.maths import detection

        for i in range(self.n):
            if np.isfinite(residual[i]).all():
                self._buf(f"detection/residual/{i + 1}", "vector", k, residual[i])
        self._buf("detection/threshold", "scalar", k,
                  float(detection.threshold(k * self.scn.dt, self.scn.detection.params)))
        prev = self.alarm_prev if self.alarm_prev is not None else np.zeros(self.n, dtype=np.int64)
        for r, row in enumerate(alarm_rows):
            for i in np.flatnonzero(row != prev):
                ks, now, was = k0 + r, int(row[i]), int(prev[i])
                text = (f"agent {i + 1} cleared its alarm (robot {was}) at step {ks}" if now == 0 else
                        f"agent {i + 1} isolates robot {now} at step {ks} (t = {ks * self.scn.dt:.3f} s)")
                self._buf("log/detection", "text", ks, (text, "INFO" if now == 0 else "WARN"))
            prev = row
        self.alarm_prev = prev.copy()

    # --- the plant's (and a batch run's) frames
    def plant_frame(self, k, x, s1d, cen, form, est, fired_since, counts, *, xhat=None, dn_since=None,
                    thr_since=None, heading=None):
        """The plant's part at step k: true positions, the desired centroid and formation, the errors, each robot's
        broadcasts per second, the agents' estimates ``xhat`` (N, N, n) if given, and the network: links between
        the current positions, the fate of every message of the steps since the last frame (``fired_since``: who
        broadcast at each of them, with their ‖δ‖ and thresholds ``dn_since``, ``thr_since`` [m] for the log of
        broadcasts), crashed robots. The plant logs what the agents reported, so an agent needs no recording of
        its own (a realtime agent adds its latency and information age); ``heading`` (N,) [rad]: robots that have
        one (unicycles). One frame of :meth:`plant_frames`."""
        rows = (lambda a: None if a is None else np.array(a, dtype=float))
        self._run(self._plant_frames, np.array([int(k)]), np.array(x, dtype=float)[None],
                  np.array(s1d, dtype=float)[None], np.array([float(cen)]), np.array([float(form)]),
                  np.array(est, dtype=float)[None], np.array(counts, dtype=float)[None],
                  np.array(fired_since, dtype=np.bool_), rows(dn_since), rows(thr_since),
                  None if xhat is None else [np.array(xhat, dtype=float)],
                  None if heading is None else np.array(heading, dtype=float)[None])

    def plant_frames(self, ks, x, s1d, cen, form, est, counts, fired, dn=None, thr=None, xhat=None, heading=None):
        """F frames at once, at steps ``ks`` (F,): positions ``x`` (F, N, n) [m], the desired centroid ``s1d``
        (F, n) [m], the tracking errors ``cen``, ``form`` (F,) [m], the estimation errors ``est`` (F, N) [m], the
        broadcasts so far ``counts`` (F, N); ``fired`` (R, N) who broadcast at every step from the one after the
        previous frame to ``ks[-1]`` (with ``dn``, ``thr`` (R, N) [m]); ``xhat``: per frame (N, N, n) estimates
        [m] or None; ``heading`` (F, N) [rad] or None. What :meth:`plant_frame` logs, frame by frame."""
        self._run(self._plant_frames, np.asarray(ks, dtype=np.int64), np.asarray(x, dtype=float),
                  np.asarray(s1d, dtype=float), np.asarray(cen, dtype=float), np.asarray(form, dtype=float),
                  np.asarray(est, dtype=float), np.asarray(counts, dtype=float), np.asarray(fired, dtype=np.bool_),
                  None if dn is None else np.asarray(dn, dtype=float),
                  None if thr is None else np.asarray(thr, dtype=float), xhat,
                  None if heading is None else np.asarray(heading, dtype=float))

    def _plant_frames(self, ks, x, s1d, cen, form, est, counts, fired, dn, thr, xhat, heading=None):
        scn, dt, n, nf = self.scn, self.scn.dt, self.n, len(ks)
        p = self._p(x)  # (F, N, d)
        steps = ks.tolist()
        for i in range(n):
            self._bufs(f"world/robots/{i + 1}/true", "points", steps, [p[f, i:i + 1] for f in range(nf)])
            self._bufs(f"errors/estimation/{i + 1}", "scalar", steps, est[:, i].tolist())
        if heading is not None:  # where each robot points (a unicycle's heading), an arrow of HEADING_M
            vec = HEADING_M * np.stack([np.cos(heading), np.sin(heading)], axis=2)  # (F, N, 2)
            self._bufs("world/robots/headings", "arrows", steps, [(p[f], vec[f]) for f in range(nf)])
        k_prev = np.concatenate([[self.rate_prev[0]], ks[:-1]])
        c_prev = np.concatenate([np.asarray(self.rate_prev[1], dtype=float)[None], counts[:-1]])
        span = (ks - k_prev) * dt
        rate = np.where((ks > k_prev)[:, None], (counts - c_prev) / np.where(span > 0, span, 1.0)[:, None], 0.0)
        self.rate_prev = (int(ks[-1]), counts[-1])
        for i in range(n):
            self._bufs(f"messages/per_second/{i + 1}", "scalar", steps, rate[:, i].tolist())
        if scn.s1:
            self._bufs("world/desired/centroid", "points", steps, [self._p(s1d[f][None, :]) for f in range(nf)])
        self._bufs("errors/centroid", "scalar", steps, cen.tolist())
        self._bufs("errors/formation", "scalar", steps, form.tolist())
        k_first = int(ks[-1]) - len(fired) + 1
        self._network(ks, p, fired, k_first)
        for f, xh in enumerate(xhat or ()):
            if xh is not None:
                for i in self.view:
                    self._buf(f"world/estimates/{i + 1}", "points", steps[f], self._p(xh[i]))
        self._broadcasts(k_first, fired, dn, thr)
        while self.next_event < len(self.schedule) and self.schedule[self.next_event][0] <= ks[-1]:
            k_ev, level, text = self.schedule[self.next_event]
            self._buf("log/events", "text", k_ev, (text, level))
            self.next_event += 1
        for f in range(nf):
            self.trail.append(p[f].copy())
            if len(self.trail) > self.trail_len:
                self.trail.pop(0)
            if (self.frame_no + f) % SLOW_EVERY == 0:
                self._slow(steps[f], s1d[f], np.stack(self.trail))
        self.frame_no += nf
        if len(self.frames.get("errors/centroid", ())) >= FLUSH_FRAMES:
            self._flush()

    def _network(self, ks, p, fired, k_first):
        """The network view of frames ``ks``: the links between the robots' positions ``p`` (F, N, d), every
        message's fate (the link model replayed over ``fired``, rows from step ``k_first``), cut links, crashed
        robots, and the per-link counts at the slow frames."""
        from etswarm.network import replay as rp

        scn, nf = self.scn, len(ks)
        if self.replay is None:
            self.replay = rp.Replay(scn)
        src, dst = self.links[:, 0], self.links[:, 1]
        d = p[:, dst] - p[:, src]  # (F, E, d)
        lane_w = 0.04 * np.linalg.norm(d, axis=2).mean(axis=1) if len(src) else np.zeros(nf)
        # one geometry per frame: each link's arrow clear of the robots' markers at both ends, and its sideways
        # unit, so messages of different fates on one link take different lanes and never hide each other
        origin, vector = p[:, src] + 0.1 * d, 0.8 * d
        perp = np.stack([-d[..., 1], d[..., 0]] + ([np.zeros(d.shape[:2])] if self.d3 else []), axis=2)
        perp /= np.maximum(np.linalg.norm(perp, axis=2, keepdims=True), 1e-12)
        steps = ks.tolist()
        self._bufs("world/network/links", "arrows", steps, [(origin[f], vector[f]) for f in range(nf)])
        if self.shared:
            return

        def arrows(f, e, lane=0):
            return (origin[f, e] + (lane * lane_w[f]) * perp[f, e] if lane else origin[f, e]), vector[f, e]

        net = scn.network
        on = net is not None and net.active
        blocked = net.blocked[:, np.minimum(ks, net.blocked.shape[1] - 1)].T if on else np.zeros((nf, len(src)), bool)
        self._sparse("world/network/cut", "arrows", steps,
                     [arrows(f, np.flatnonzero(blocked[f])) for f in range(nf)], blocked.sum(axis=1))
        # replay up to each frame that shows the per-link counts (a slow series, and the end), then the rest
        slow = [f for f in range(nf) if (self.frame_no + f) % SLOW_EVERY == 0 or ks[f] == scn.steps]
        events, counts, row = [], {}, 0
        for f in [*slow, nf - 1]:
            upto = int(ks[f]) - k_first + 1
            if upto > row:
                events.append(self.replay.advance(fired[row:upto]))
                row = upto
            if f in slow:
                counts[f] = self.replay.counters.copy()
        events = np.concatenate(events) if events else np.zeros((0, 4), dtype=np.int64)
        frame_of = np.searchsorted(ks, events[:, rp.STEP], side="left")  # an event is shown at the next frame
        fate = events[:, rp.FATE]
        late = (fate == rp.DELIVERED) & (events[:, rp.STAMP] >= 0) & (events[:, rp.STAMP] < events[:, rp.STEP])
        masks = {"delivered": (fate == rp.DELIVERED) & ~late, "delivered_late": late, "lost": fate == rp.LOST,
                 "cut": fate == rp.CUT, "stale": fate == rp.STALE, "dropped": fate == rp.DROPPED}
        for name in FATES:
            sel = masks[name]
            at, links_ = frame_of[sel], events[sel, rp.LINK]
            bounds = np.searchsorted(at, np.arange(nf + 1))
            self._sparse(f"world/network/messages/{name}", "arrows", steps,
                         [arrows(f, links_[bounds[f]:bounds[f + 1]], LANES[name]) for f in range(nf)],
                         np.diff(bounds))
        gone = net.down[:, ks].T if on else np.zeros((nf, self.n), dtype=bool)  # (until the fresh agent starts)
        self._sparse("world/robots/crashed", "points", steps, [p[f][gone[f]] for f in range(nf)], gone.sum(axis=1))
        for f, counters in counts.items() if len(self.links) <= LINK_SERIES_MAX else ():
            for e, (j, i) in enumerate(self.links):
                self._buf(f"network/links/{link_name(j, i)}/counts", "vector", steps[f], counters[e].astype(float))

    def _sparse(self, entity, kind, steps, values, counts):
        """Buffer each frame's value only if it shows something (``counts``: its instances) or clears what the
        frame before showed: most frames have no lost, cut or stale message, and an empty frame costs as much to
        send as a full one."""
        shown = self.shown.get(entity, False)
        for k, v, c in zip(steps, values, counts):
            if c or shown:
                self._buf(entity, kind, k, v)
            shown = bool(c)
        self.shown[entity] = shown

    def _bufs(self, entity, kind, steps, values):
        self.kinds[entity] = kind
        self.frames.setdefault(entity, []).extend(zip(steps, values))

    def _slow(self, k, s1d, path):
        import rerun as rr

        rec = self.rec
        rec.set_time("step", sequence=int(k))
        rec.set_time("sim_time", duration=k * self.scn.dt)
        L = rr.LineStrips3D if self.d3 else rr.LineStrips2D
        for i in range(self.n):  # path: the trail (T, N, d)
            rec.log(f"world/robots/{i + 1}/trail", L([path[:, i]]))
        if self.scn.s2:
            poly = self._p(self.scn.offsets + np.asarray(s1d))  # in the order formation_shape lists the vertices
            rec.log("world/desired/formation", L([np.vstack([poly, poly[:1]])]))

    # --- the agents' frames and what a process sees happen
    def _broadcasts(self, k0, fired, dn, thr):
        """Each broadcast of steps ``k0 ..`` (rows of ``fired``, with their ‖δ‖ and thresholds [m]): a DEBUG entry
        of its robot's log."""
        rows, robots = np.nonzero(fired)
        if not len(rows):
            return
        dt = self.scn.dt
        dns = (np.zeros(len(rows)) if dn is None else dn[rows, robots]).tolist()
        thrs = (np.zeros(len(rows)) if thr is None else thr[rows, robots]).tolist()
        for r, i, d, h in zip((rows + k0).tolist(), (robots + 1).tolist(), dns, thrs):
            entity = f"log/broadcasts/{i}"
            text = f"robot {i} broadcasts at step {r} (t = {r * dt:.3f} s): ‖δ‖ = {d:.3g} m, threshold {h:.3g} m"
            self.frames.setdefault(entity, []).append((r, (text, "DEBUG")))
            self.kinds[entity] = "text"

    def channel_frames(self, ks, busy, frames, collided):
        """A shared medium at frames ``ks``: the fraction of time it carried a frame and the frames that
        collided per second, each over the steps since the previous frame (``busy``, ``frames``, ``collided``
        per step, (K+1,))."""
        dt, steps = self.scn.dt, [int(k) for k in ks]
        load, lost = [], []
        for k in steps:
            a = self.channel_prev + 1 if k > self.channel_prev else k
            load.append(float(np.mean(busy[a:k + 1])))
            lost.append(float(collided[a:k + 1].sum()) / max(dt * (k + 1 - a), dt))
            self.channel_prev = k
        self._run(self._bufs, "channel/busy", "scalar", steps, load)
        self._run(self._bufs, "channel/collided_per_s", "scalar", steps, lost)

    def event(self, k, level, text):
        """Something the process saw happen at step k (``level``: DEBUG, INFO, WARN, ERROR)."""
        self._run(self._buf, "log/events", "text", int(k), (str(text), level if level in LEVELS else "INFO"))

    def deadline_miss(self, k, late_ms):
        """The plant's step k overran the next step's start by ``late_ms``."""
        self.misses += 1
        self.event(k, "WARN", f"deadline missed at step {int(k)}: the step's work ended {late_ms:.2f} ms late")
        self._run(self._buf, "realtime/deadline_misses", "scalar", int(k), float(self.misses))

    def timing(self, robot, k, latency_ms: dict, age_ms):
        """Realtime agent ``robot``: the median latency per in-link ``{"j-i": ms}`` and information age [ms]
        of the samples since its last frame."""
        for name, v in latency_ms.items():
            self._run(self._buf, f"realtime/latency_ms/{name}", "scalar", int(k), float(v))
        if age_ms is not None:
            self._run(self._buf, f"realtime/age_ms/{robot}", "scalar", int(k), float(age_ms))

    def _flush_if_full(self, entity):
        if len(self.frames.get(entity, ())) >= FLUSH_FRAMES:
            self._flush()

    def flush(self):
        self._run(self._flush)

    def _flush(self):
        import rerun as rr

        frames, self.frames = self.frames, {}
        dt = self.scn.dt
        P, A = (rr.Points3D, rr.Arrows3D) if self.d3 else (rr.Points2D, rr.Arrows2D)
        for entity, items in frames.items():
            if not items:
                continue
            kind = self.kinds[entity]
            steps = np.array([k for k, _ in items], dtype=np.int64)
            idx = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=steps * dt)]
            values = [v for _, v in items]
            if kind == "scalar":
                cols = rr.Scalars.columns(scalars=np.array(values, dtype=float))
            elif kind == "vector":
                arr = np.stack(values)
                cols = rr.Scalars.columns(scalars=arr).partition([arr.shape[1]] * len(values))
            elif kind == "text":
                cols = rr.TextLog.columns(text=[t for t, _ in values], level=[lv for _, lv in values])
            elif kind == "points":
                d = 3 if self.d3 else 2
                pts = np.concatenate([np.asarray(v, dtype=float).reshape(-1, d) for v in values])
                cols = P.columns(positions=pts).partition([len(v) for v in values])
            else:  # arrows: (origins, vectors)
                d = 3 if self.d3 else 2
                org = np.concatenate([np.asarray(o, dtype=float).reshape(-1, d) for o, _ in values])
                vec = np.concatenate([np.asarray(v, dtype=float).reshape(-1, d) for _, v in values])
                cols = A.columns(origins=org, vectors=vec).partition([len(o) for o, _ in values])
            self.rec.send_columns(entity, indexes=idx, columns=cols)

    def close(self):
        """Send what is buffered and end this process's stream: a file part gets its footer now (a part
        read while its process lives on would otherwise be an unfinished file), a viewer sees the end."""
        self.flush()
        if self.queue is not None:
            self.queue.put(None)
            self.sender.join()
            self.queue = None
        if self.rec is not None:
            try:
                self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
                self.rec.disconnect()
            except Exception:  # pragma: no cover - sink already gone
                pass
            self.ok = False  # nothing is logged after the end


def _schedule_events(scn) -> list:
    """The fault schedule as ``(step, level, text)`` log entries: crash and restart, cut and partition start
    and end, actuator faults."""
    from etswarm.network import accounting

    out = []
    for f in accounting.fault_timeline(scn):
        what, k0, k1, end = f["what"], f["start_step"], f["end_step"], f["end_step"] <= scn.steps
        if f["kind"] == "crash":
            last = bool(scn.network.hold_last[int(what.split()[-1]) - 1])
            out.append((k0, "ERROR", f"{what} crashes: its agent's process ends, its robot "
                                     f"{'keeps its last input' if last else 'holds still'}"))
            if end:
                out.append((k1, "INFO", f"{what}: its fresh agent starts"))
        else:
            out.append((k0, "WARN", f"{f['kind']} {what} starts"))
            if end:
                out.append((k1, "INFO", f"{f['kind']} {what} ends"))
    for f in (scn.actuator.described if scn.actuator is not None else ()):
        out.append((f["start_step"], "ERROR", f"robot {f['robot']}'s actuators fail: {f['what']}"))
        if f["end_step"] <= scn.steps:
            out.append((f["end_step"], "INFO", f"robot {f['robot']}'s actuators work again"))
    return sorted(out, key=lambda e: e[0])


def log_run(scn, ts: dict, rec, *, every: int, until: int | None = None, view_agent=None) -> None:
    """A batch run's recording from its run folder's arrays (``timeseries.npz``): the same entities the
    plant and the agents log live, logged a block of frames at a time (``until``: its steps up to that one
    only; ``view_agent``: whose estimates, ``--view-agent``)."""
    lg = RunLogger(rec, scn, every=every, view_agent=view_agent)
    lg.static()
    t = ts["t"]
    n = t.size if until is None else min(t.size, int(until) + 1)
    s1d, _ = scn.desired_centroid(t[:n])
    fired = ts["fired"][:n]
    cum = np.cumsum(fired, axis=0)
    xh_every, xhat = int(ts["xhat_every"]), ts["xhat"]
    dn, thr = ts.get("delta_norm"), ts.get("threshold")
    detect = "residual" in ts and scn.detection is not None
    frames = np.asarray(frame_steps(n - 1, every), dtype=np.int64)
    block = FLUSH_FRAMES * 4
    prev = -1
    for b0 in range(0, len(frames), block):
        ks = frames[b0:b0 + block]
        rows = slice(prev + 1, int(ks[-1]) + 1)
        kept = [xhat[k // xh_every] if xh_every and k % xh_every == 0 and k // xh_every < len(xhat) else None
                for k in ks.tolist()]  # (estimates are kept at ~100 Hz)
        lg.plant_frames(ks, ts["x"][ks], s1d[ks], ts["centroid_error"][ks], ts["formation_error"][ks],
                        ts["estimation_error"][ks], cum[ks], fired[rows], None if dn is None else dn[rows],
                        None if thr is None else thr[rows], kept,
                        ts["heading"][ks] if "heading" in ts else None)
        if "channel_busy" in ts:
            lg.channel_frames(ks, ts["channel_busy"][:n], ts["channel_frames"][:n], ts["channel_collided"][:n])
        if detect:
            k_prev = prev
            for k in ks.tolist():
                lg.detection_frame(k, ts["residual"][k], ts["alarm"][k_prev + 1:k + 1], k_prev + 1)
                k_prev = k
        prev = int(ks[-1])
    lg.close()


def frame_steps(last: int, every: int):
    """The steps a recording has a frame at: every ``every``-th, and the last one."""
    steps = list(range(0, last + 1, every))
    if steps[-1] != last:
        steps.append(last)
    return steps
