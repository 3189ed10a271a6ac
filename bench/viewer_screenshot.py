"""Serve a run's recording to rerun's web viewer and take a headless-Chromium screenshot of it.

    python bench/viewer_screenshot.py RUN_DIR --out docs/img/viewer-2d.png [--until 5.2] [--wait 40] [--size 1600x900]
    python bench/viewer_screenshot.py RECORDING.rrd --out shot.png

With a run folder and ``--until S`` the recording is made afresh up to simulated time S
(``python -m viz record --until``), so the viewer opens at that moment. Chromium comes
from Debian's packages (``apt-get install chromium``); WebGL runs on SwiftShader. The
viewer needs tens of seconds to load: the page handed to Chromium holds the viewer in a
frame and an image this script serves only after ``--wait`` seconds, so Chromium's
screenshot (taken once the page has loaded) shows the viewer with the data in it.
Everything listens on 127.0.0.1 only. Prints where the screenshot is; asserts nothing.
"""

import argparse
import base64
import http.server
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import quote

PIXEL = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAQAAAC1HAwCAAAAC0lEQVR42mNkYAAAAAYAAjCB0C8AAAAASUVORK5CYII=")
CHROMIUM_GL = ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def page_server(viewer_url: str, wait_s: float) -> tuple[http.server.ThreadingHTTPServer, str]:
    """A page with the viewer in a frame whose load event comes ``wait_s`` after the request."""
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            if self.path.startswith("/later"):
                time.sleep(wait_s)
                body, kind = PIXEL, "image/png"
            else:
                body = (f'<html><body style="margin:0;background:#000"><iframe src="{viewer_url}" '
                        'style="border:0;width:100vw;height:100vh"></iframe>'
                        '<img src="/later" style="display:none"></body></html>').encode()
                kind = "text/html"
            self.send_response(200)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *_):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source", help="a run folder (its recording.rrd, or one made with --until) or an .rrd file")
    ap.add_argument("--out", required=True, help="the PNG to write")
    ap.add_argument("--until", type=float, default=None, help="a run folder's recording up to this time [s]")
    ap.add_argument("--wait", type=float, default=40.0, help="seconds the viewer gets to load [s]")
    ap.add_argument("--size", default="1600x900", help="window size WIDTHxHEIGHT [px]")
    args = ap.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if not chromium:
        print("viewer_screenshot: error: no chromium (apt-get install chromium)", file=sys.stderr)
        return 2
    src = Path(args.source)
    with tempfile.TemporaryDirectory() as tmp:
        if src.is_dir():
            rrd = src / "recording.rrd"
            if args.until is not None:
                rrd = Path(tmp) / "until.rrd"
                subprocess.run([sys.executable, "-m", "viz", "record", str(src), "--save", str(rrd), "--until",
                                str(args.until)], check=True)
        else:
            rrd = src
        if not rrd.exists():
            print(f"viewer_screenshot: error: no recording at {rrd}", file=sys.stderr)
            return 2
        grpc, web = free_port(), free_port()
        server = subprocess.Popen(["rerun", "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc),
                                   "--web-viewer-port", str(web), str(rrd)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        page = None
        try:
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                try:
                    with socket.create_connection(("127.0.0.1", web), timeout=0.5):
                        break
                except OSError:
                    time.sleep(0.2)
            viewer = f"http://127.0.0.1:{web}/?url={quote(f'rerun+http://127.0.0.1:{grpc}/proxy', safe='')}"
            page, url = page_server(viewer, args.wait)
            w, h = args.size.split("x")
            t0 = time.monotonic()
            subprocess.run([chromium, "--headless=new", "--no-sandbox", *CHROMIUM_GL, f"--window-size={w},{h}",
                            "--hide-scrollbars", f"--screenshot={Path(args.out).resolve()}", url],
                           check=True, capture_output=True, timeout=args.wait + 120)
            print(f"screenshot: {args.out} ({Path(args.out).stat().st_size} bytes, {time.monotonic() - t0:.0f} s)")
        finally:
            if page is not None:
                page.shutdown()
            try:
                os.killpg(server.pid, signal.SIGTERM)  # (the rerun command runs the viewer as a child)
            except ProcessLookupError:
                pass
            server.wait(10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
