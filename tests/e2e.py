"""Helpers for end-to-end tests: real processes, real Zenoh sessions on loopback."""

import itertools
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import psutil

from etswarm.app import launch
from etswarm.wire import transport, schema as wire

ROOT = Path(__file__).resolve().parents[1]
THESIS = ROOT / "config" / "thesis.toml"
SESSION = ROOT / "config" / "zenoh-session.json5"
ETSWARM = shutil.which("etswarm") or f"{sys.executable} -m etswarm.app.cli"

_ports = itertools.count(random.Random(os.getpid()).randrange(0, 40) * 300 + 12000, 100)


def free_port(count=20) -> int:
    """A base of ``count`` free loopback ports for one run (fixed ports below 32768)."""
    while True:
        base = next(_ports)
        if all(launch.port_free(base + i) for i in range(count)):
            return base


def project_processes(tag: str):
    """Live processes whose command line mentions ``tag`` (a run id)."""
    out = []
    for p in psutil.process_iter(["pid", "cmdline"]):
        try:
            if p.info["cmdline"] and any(tag in a for a in p.info["cmdline"]) and p.pid != os.getpid():
                out.append(p)
        except psutil.Error:
            pass
    return out


def assert_no_process_left(tag: str, within=8.0):
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        left = [p for p in project_processes(tag) if p.status() != psutil.STATUS_ZOMBIE]
        if not left:
            return
        time.sleep(0.2)
    raise AssertionError(f"processes left behind: {[' '.join(p.cmdline()) for p in left]}")


def kill_tagged(tag: str):
    for p in project_processes(tag):
        try:
            p.kill()
        except psutil.Error:
            pass


class Observer:
    """An independent Zenoh peer that subscribes to ``etswarm/**`` and counts what it sees."""

    def __init__(self, port):
        self.port = port
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.session = transport.open_session(str(SESSION), listen=[self.endpoint])
        self.counts = Counter()
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber("etswarm/**", self._on)

    def _on(self, sample):
        key = str(sample.key_expr)
        try:
            kind = wire.decode(sample.payload.to_bytes()).kind
        except wire.WireError:
            kind = "rejected"
        parts = key.split("/")
        with self.lock:
            self.counts[(parts[2], parts[3] if len(parts) > 3 else "", parts[-1], kind)] += 1

    def count(self, role=None, who=None, leaf=None, kind=None):
        with self.lock:
            return sum(v for (r, w, l, k), v in self.counts.items()
                       if (role is None or r == role) and (who is None or w == str(who))
                       and (leaf is None or l == leaf) and (kind is None or k == kind))

    def close(self):
        self.session.close()


def launch_cmd(out, run_id, port, *extra):
    """``etswarm launch`` of the thesis scenario; a run that an :class:`Observer` joins (a plain TCP peer that
    counts the run's own traffic) is launched ``--insecure``."""
    extra = [str(a) for a in extra]
    if any(a.startswith("tcp/") for a in extra):
        extra.append("--insecure")
    return ETSWARM.split() + ["launch", str(THESIS), "--out", str(out), "--run", run_id, "--port", str(port),
                              "--quiet", "--no-plots", *extra]


def run_launch(out, run_id, *extra, timeout=120):
    port = free_port()
    proc = subprocess.run(launch_cmd(out, run_id, port, *extra), capture_output=True, text=True, timeout=timeout,
                          start_new_session=True)
    return proc


def load_run(out):
    summary = json.loads((Path(out) / "summary.json").read_text())
    with np.load(Path(out) / "timeseries.npz") as z:
        ts = {k: z[k] for k in z.files}
    return summary, ts


def terminate(proc, sig=signal.SIGTERM):
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


def start_observed_launch(out, run_id, obs: "Observer", duration: float, *, min_ticks: int):
    """Start ``etswarm launch`` (connected to ``obs``) and return once ``min_ticks`` state messages were seen."""
    proc = subprocess.Popen(launch_cmd(out, run_id, free_port(), "--set", f"duration={duration}",
                                       "--connect", obs.endpoint),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        wait_for_states(obs, proc, min_ticks, timeout=60)
    except AssertionError as exc:
        terminate(proc, signal.SIGKILL)
        raise AssertionError(f"{exc}: {proc.communicate()[1]}") from None
    return proc


def wait_for_states(obs: "Observer", proc, count: int, timeout: float = 90):
    """Return once ``obs`` has seen ``count`` state messages of a run; fail if ``proc`` ends or time runs out."""
    deadline = time.monotonic() + timeout
    while obs.count("plant", None, "state", "state") < count:
        assert time.monotonic() < deadline and proc.poll() is None, f"the run never reached {count} state messages"
        time.sleep(0.05)


class SecureLaunch:
    """``etswarm launch`` (secure, the default) in the background; the observer's session file it prints."""

    def __init__(self, tmp_path, run_id, duration, *extra):
        self.out = tmp_path / "run"
        self.proc = subprocess.Popen(ETSWARM.split() + ["launch", str(THESIS), "--out", str(self.out),
                                                        "--run", run_id, "--port", str(free_port()),
                                                        "--quiet", "--no-plots", "--no-rerun",
                                                        "--set", f"duration={duration}", *map(str, extra)],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)
        self.err = []
        self.observer_file = None
        deadline = time.monotonic() + 60
        while self.observer_file is None:
            line = self.proc.stderr.readline()
            assert line and time.monotonic() < deadline, "no observer line: " + "".join(self.err)
            self.err.append(line)
            m = re.search(r"from_file\('([^']+)'\)", line)
            if m:
                self.observer_file = Path(m.group(1))
        self.cred = self.observer_file.parent.parent
        self.plant_endpoint = re.search(r"plant on (tls/[0-9.:]+)", "".join(self.err)).group(1)
        self._rest = threading.Thread(target=lambda: self.err.extend(self.proc.stderr), daemon=True)
        self._rest.start()

    def wait(self, timeout=120):
        self.proc.wait(timeout=timeout)
        self._rest.join(5)
        return self.proc.returncode

    def kill(self):
        terminate(self.proc, signal.SIGKILL)
        self.proc.wait()
        self._rest.join(5)
        for f in (self.proc.stdout, self.proc.stderr):
            f.close()
