"""rerun logging of a run: one recording per run, each process logging its own part (SPEC §8).

Entities (robots 1..N):

- ``world/robots/<i>/true`` points, one colour per robot, labelled; ``world/robots/<i>/trail`` the last
  second of its path; ``world/desired/centroid``; ``world/desired/formation`` the desired polygon
  around the desired centroid; ``world/graph`` the communication graph as arrows (static);
- ``world/estimates/<i>`` where robot i believes every robot is (faded points in robot i's colour);
- ``errors/estimation/<i>``, ``errors/centroid``, ``errors/formation``, ``messages/per_second``;
- ``events/<i>``: a marker at each broadcast of robot i.

Two timelines: ``sim_time`` (seconds) and ``step``. Frames are buffered and
sent as columns (``send_columns``); only the trail and the formation polygon
go through ``log``, at a tenth of the frame rate. Visualisation is a sink: any
failure is reported once and logging stops, the run goes on.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

APP_ID = "etswarm"
FLUSH_FRAMES = 50  # frames buffered before a send_columns
TRAIL_S = 1.0  # seconds of path in each trail
SLOW_EVERY = 10  # trail and formation polygon: every SLOW_EVERY-th frame
FLUSH_TIMEOUT_S = 5.0  # a viewer that stopped reading never holds a process longer than this


def colours(n: int) -> np.ndarray:
    """One RGBA colour per robot (uint8, (N, 4))."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if n <= 10 else "viridis"]
    rgba = np.array([cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)])
    return (rgba * 255).astype(np.uint8)


# ----------------------------------------------------------------------------- streams


def blueprint(n_robots: int):
    """The default layout: the 2-D world large, errors and broadcast events beside it."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="world", name="world"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="errors/estimation", name="estimation errors [m]"),
                rrb.TimeSeriesView(origin="errors", contents=["errors/centroid", "errors/formation"],
                                   name="tracking errors [m]"),
                rrb.TimeSeriesView(origin="events", name="broadcasts (robot number)"),
                rrb.TimeSeriesView(origin="messages", name="messages per second"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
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


def open_stream(run_id: str, *, n_robots: int, save: str | None = None, connect: str | None = None,
                spawn: bool = False, serve: bool = False, headless: bool = False):
    """A recording stream for this process's part of run ``run_id``, or None if no sink could be opened.

    Sinks: a file (``save``), a viewer (``connect`` URL, or one ``spawn`` starts on loopback), or a gRPC
    server for web viewers (``serve``). A viewer that is not there is reported once; the run goes on.
    """
    from etswarm import procargs

    try:
        import rerun as rr

        rec = rr.RecordingStream(APP_ID, recording_id=run_id)
        bp = blueprint(n_robots)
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


def process_logger(args, run_id: str, scn):
    """The :class:`RunLogger` of a run process (plant or agent) from its command line: a live viewer if
    asked, its part file if given; None if neither."""
    from etswarm import procargs

    live = bool(args.rerun_connect or args.spawn or args.serve)
    save = args.rerun_part or (args.save if live else None)
    if not (live or save):
        return None
    rec = open_stream(run_id, n_robots=scn.n_robots, save=save, connect=args.rerun_connect, spawn=args.spawn,
                      serve=args.serve, headless=args.headless)
    # a realtime process logs from a sender thread: its clock (plant) or its ticks (agent) never wait for rerun
    background = getattr(args, "mode", "lockstep") == "realtime"
    return (RunLogger(rec, scn, every=procargs.rerun_every(args, scn.dt), background=background)
            if rec is not None else None)


def merge_parts(parts: list[Path], out: Path, run_id: str, n_robots: int) -> Path | None:
    """Merge the per-process ``.rrd`` parts of one run into one recording file ``out``."""
    try:
        import rerun as rr
        import rerun.chunk as rch

        rec = rr.RecordingStream(APP_ID, recording_id=run_id, send_properties=False)
        rec.set_sinks(rr.FileSink(str(out)), default_blueprint=blueprint(n_robots))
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
    """Buffers frames of one process's part and sends them as columns. Every method is failure-safe."""

    def __init__(self, rec, scn, *, every: int, background: bool = False):
        self.rec = rec
        self.scn = scn
        self.every = every
        self.n = scn.n_robots
        self.col = colours(self.n)
        self.faded = self.col.copy()
        self.faded[:, 3] = 90
        self.frames: dict[str, list] = {}
        self.trail_len = max(2, int(round(TRAIL_S / (scn.dt * every))))
        self.trail: list = []
        self.frame_no = 0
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
        from etswarm import scheduling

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

    # --- static
    def static(self):
        self._guard(self._static)

    def _static(self):
        import rerun as rr

        scn, rec = self.scn, self.rec
        labels = [str(i + 1) for i in range(self.n)]
        for i in range(self.n):
            rec.log(f"world/robots/{i + 1}/true", rr.Points2D.from_fields(colors=self.col[i], labels=labels[i],
                                                                             radii=0.08, show_labels=True), static=True)
            rec.log(f"world/robots/{i + 1}/trail", rr.LineStrips2D.from_fields(colors=self.col[i], radii=0.02),
                    static=True)
            rec.log(f"world/estimates/{i + 1}", rr.Points2D.from_fields(colors=self.faded[i], radii=0.05), static=True)
            rec.log(f"errors/estimation/{i + 1}", rr.SeriesLines(colors=self.col[i], names=f"robot {i + 1}"),
                    static=True)
            rec.log(f"events/{i + 1}", rr.SeriesPoints(colors=self.col[i], names=f"robot {i + 1}", marker_sizes=2.0),
                    static=True)
        rec.log("world/desired/centroid", rr.Points2D.from_fields(colors=[0, 0, 0, 255], radii=0.06,
                                                                   labels="desired centroid"), static=True)
        rec.log("world/desired/formation", rr.LineStrips2D.from_fields(colors=[120, 120, 120, 255], radii=0.015),
                static=True)
        rec.log("errors/centroid", rr.SeriesLines(names="centroid ‖σ1d − J1 x‖"), static=True)
        rec.log("errors/formation", rr.SeriesLines(names="formation ‖σ2d − J2 x‖"), static=True)
        rec.log("messages/per_second", rr.SeriesLines(names="broadcasts per second"), static=True)
        # the graph, drawn on the formation shape around the start of the desired path
        base = scn.offsets[:, :2] + scn.path_start[:2]
        src, dst = np.nonzero(scn.adjacency.T)  # j -> i
        rec.log("world/graph", rr.Arrows2D(origins=base[src], vectors=(base[dst] - base[src]) * 0.9,
                                           colors=self.col[src], radii=0.01), static=True)

    # --- frames
    def _buf(self, entity, k, value):
        self.frames.setdefault(entity, []).append((k, value))

    def plant_frame(self, k, x, s1d, cen, form, est, msgs_per_s):
        """The plant's part at step k: true positions, desired centroid/formation, errors, message rate."""
        if not self.ok:
            return
        for i in range(self.n):
            self._buf(f"world/robots/{i + 1}/true", k, x[i, :2].copy())
            self._buf(f"errors/estimation/{i + 1}", k, float(est[i]))
        self._buf("world/desired/centroid", k, np.asarray(s1d[:2], float).copy())
        self._buf("errors/centroid", k, float(cen))
        self._buf("errors/formation", k, float(form))
        self._buf("messages/per_second", k, float(msgs_per_s))
        self.trail.append(x[:, :2].copy())
        if len(self.trail) > self.trail_len:
            self.trail.pop(0)
        if self.frame_no % SLOW_EVERY == 0:
            self._run(self._slow, k, np.asarray(s1d).copy(), np.stack(self.trail))
        self.frame_no += 1
        if len(self.frames.get("errors/centroid", ())) >= FLUSH_FRAMES:
            self.flush()

    def _slow(self, k, s1d, path):
        import rerun as rr

        rec = self.rec
        rec.set_time("step", sequence=int(k))
        rec.set_time("sim_time", duration=k * self.scn.dt)
        # path: the trail (T, N, 2)
        for i in range(self.n):
            rec.log(f"world/robots/{i + 1}/trail", rr.LineStrips2D([path[:, i]]))
        poly = self.scn.offsets[:, :2] + np.asarray(s1d[:2])
        rec.log("world/desired/formation", rr.LineStrips2D([np.vstack([poly, poly[:1]])]))

    def agent_frame(self, robot, k, xhat):
        """Agent ``robot`` (1..N): where it believes every robot is, at step k."""
        if self.ok:
            self._buf(f"world/estimates/{robot}", k, np.asarray(xhat)[:, :2].copy())
            if len(self.frames[f"world/estimates/{robot}"]) >= FLUSH_FRAMES:
                self.flush()

    def event(self, robot, k):
        """A broadcast of ``robot`` (1..N) at step k."""
        if self.ok:
            self._buf(f"events/{robot}", k, float(robot))

    def flush(self):
        frames, self.frames = self.frames, {}
        if frames:
            self._run(self._flush, frames)

    def _flush(self, frames):
        import rerun as rr

        dt = self.scn.dt
        for entity, items in frames.items():
            if not items:
                continue
            steps = np.array([k for k, _ in items], dtype=np.int64)
            idx = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=steps * dt)]
            values = [v for _, v in items]
            if entity.startswith(("errors/", "events/", "messages/")):
                cols = rr.Scalars.columns(scalars=np.array(values, dtype=float))
            else:
                arr = np.array(values, dtype=float)
                pts = arr.reshape(-1, 2)
                per = 1 if arr.ndim == 2 else arr.shape[1]
                cols = rr.Points2D.columns(positions=pts).partition([per] * len(items))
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


def log_run(scn, ts: dict, rec, *, every: int) -> None:
    """A batch run's recording from its run folder's arrays (``timeseries.npz``): the same entities the
    plant and the agents log live."""
    lg = RunLogger(rec, scn, every=every)
    lg.static()
    t = ts["t"]
    n = t.size
    s1d, _ = scn.desired_centroid(t)
    fired = ts["fired"]
    cum = np.cumsum(fired.sum(axis=1))
    window = max(1, every)
    xh_every, xhat = int(ts["xhat_every"]), ts["xhat"]
    for k in range(0, n, every):
        k0 = max(0, k - window)
        rate = (cum[k] - cum[k0]) / (max(k - k0, 1) * scn.dt)
        lg.plant_frame(k, ts["x"][k], s1d[k], ts["centroid_error"][k], ts["formation_error"][k],
                       ts["estimation_error"][k], rate)
        if xh_every and k % xh_every == 0 and k // xh_every < len(xhat):
            for i in range(scn.n_robots):
                lg.agent_frame(i + 1, k, xhat[k // xh_every, i])
    steps, robots = np.nonzero(fired)
    for k, i in zip(steps.tolist(), robots.tolist()):
        lg.event(i + 1, k)
    lg.close()
