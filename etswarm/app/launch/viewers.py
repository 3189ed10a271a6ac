"""The viewers of a launch or a batch run: a native rerun viewer, rerun's web viewer, a batch run's recording process."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from urllib.parse import quote

from etswarm.app import procargs
from etswarm.app.launch.ports import port_free
from etswarm.app.launch import supervise
from etswarm.errors import EtswarmError

EXIT_PORT_TAKEN = procargs.EXIT_PORT_TAKEN
VIEWER_URL = procargs.VIEWER_URL


def spawn_viewer() -> bool:
    """Start a rerun viewer for this machine's runs (``python -m viz spawn``); True once it accepts
    connections."""
    return subprocess.run([sys.executable, "-m", "viz", "spawn"], env=procargs.child_env()).returncode == 0


WEB_PORT = 9090  # where --serve-web hosts the web viewer (or the next free port)
WEB_GRPC_PORT = 9877  # and the gRPC server the run's processes stream to (9876 is a native viewer's)


@dataclass
class WebViewer:
    """rerun's web viewer and the gRPC server behind it, serving a run to browsers (``--serve-web``)."""

    proc: subprocess.Popen
    bind: str
    grpc_url: str  # what the run's processes stream to
    url: str  # what a browser opens

    def stop(self) -> None:
        supervise.stop([self.proc], signal.SIGTERM, 5.0)
        supervise.stop([self.proc], signal.SIGKILL, 2.0)


def _free_from(port: int, host: str) -> int:
    while not port_free(port, host):
        port += 1
    return port


def serve_web(bind: str = "127.0.0.1") -> WebViewer:
    """Start rerun's web viewer and its gRPC server on ``bind`` (``rerun --serve-web --bind``; rerun's own
    default would be every interface); returns once both accept connections."""
    host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
    grpc = _free_from(WEB_GRPC_PORT, bind)
    web = _free_from(WEB_PORT if WEB_PORT != grpc else WEB_PORT + 1, bind)
    cmd = [sys.executable, "-m", "rerun", "--serve-web", "--bind", bind, "--port", str(grpc),
           "--web-viewer-port", str(web)]
    proc = subprocess.Popen(cmd, env=procargs.child_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)  # (its own session: a Ctrl-C of the run does not end it)
    grpc_url = f"rerun+http://{host}:{grpc}/proxy"
    viewer = WebViewer(proc, bind, grpc_url, f"http://{host}:{web}/?url={quote(grpc_url, safe='')}")
    deadline = time.monotonic() + 30.0
    while not all(_accepts(host, p) for p in (grpc, web)):
        if proc.poll() is not None or time.monotonic() > deadline:
            viewer.stop()
            raise EtswarmError(f"the web viewer did not start on {bind} (ports {grpc}, {web})")
        time.sleep(0.1)
    return viewer


def _accepts(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


class Recording:
    """A batch run's recording process (``python -m viz record --wait``): started with the run, so its imports
    overlap the run's, and told to go once the run folder's data is written (:meth:`go`); :meth:`finish` waits
    for it (or lets it go without drawing, if the data never came)."""

    def __init__(self, proc: subprocess.Popen):
        self.proc, self.told = proc, False

    def go(self) -> None:
        try:
            self.proc.stdin.write(b"go\n")
            self.proc.stdin.close()
            self.told = True
        except (OSError, ValueError):
            pass

    def finish(self) -> int | None:
        if not self.told:
            try:
                self.proc.stdin.close()  # (end of input: it leaves without a recording)
            except (OSError, ValueError):
                pass
        return self.proc.wait()


def record_run(run_dir, *, save: str, connect: str | None = None, spawn: bool = False, serve: bool = False,
               headless: bool = False, every: int | None = None, wait: bool = False, view_agent=None):
    """Start the process that makes a batch run's recording from its run folder (``python -m viz record``):
    a ``subprocess.Popen``, or with ``wait`` a :class:`Recording` that draws once told."""
    cmd = [sys.executable, "-m", "viz", "record", str(run_dir), "--save", str(save)]
    if connect:
        cmd += ["--connect", VIEWER_URL if connect == "default" else connect]
    cmd += ["--spawn"] * spawn + ["--serve"] * serve + ["--headless"] * headless + ["--wait"] * wait
    if every:
        cmd += ["--rerun-every", str(every)]
    if view_agent is not None:
        cmd += ["--view-agent", str(view_agent)]
    if not wait:
        return subprocess.Popen(cmd, env=procargs.child_env())
    return Recording(subprocess.Popen(cmd, env=procargs.child_env(), stdin=subprocess.PIPE))


def web_viewer(bind: str | None, *, no_rerun: bool = False, say=None) -> WebViewer | None:
    """``--serve-web [ADDR]``: rerun's web viewer for this run, serving on ``bind`` (127.0.0.1 by default); its
    URL is said at once. None without ``bind``."""
    if bind is None:
        return None
    if no_rerun:
        raise EtswarmError("--serve-web and --no-rerun: the web viewer shows the recording; give one")
    viewer = serve_web(bind)
    where = ("every interface: anyone who reaches this machine can watch the run" if bind in ("0.0.0.0", "::")
             else f"{bind} only")
    (say or _stderr)(f"etswarm: watch the run in a browser: {viewer.url} (serving on {where})")
    return viewer


def keep_serving(viewer: WebViewer, *, say=None) -> None:
    """After the run: the web viewer keeps the recording for browsers until Ctrl-C."""
    (say or _stderr)(f"etswarm: the web viewer keeps serving the run at {viewer.url}; Ctrl-C stops it")
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        viewer.proc.wait()
    except KeyboardInterrupt:
        pass


def _stderr(text: str, **_) -> None:
    print(text, file=sys.stderr, flush=True)
