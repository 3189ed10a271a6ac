"""The plant's real faults between hosts: it runs the kernel commands the launcher planned, at the run's steps.

A fault (:meth:`etswarm.app.hosts.Deployment.fault_commands`) starts when the run
reaches its start step and ends ``duration_s`` seconds of wall time later: in
realtime mode that is the same as simulated time; in lockstep mode a real
outage stops simulated time (the plant waits for the reports TCP holds back),
so only the wall clock can end it. What happened, and when, goes to the
summary and the recording's event log.
"""

from __future__ import annotations

import json
import logging
import subprocess
import threading
import time

logger = logging.getLogger(__name__)

POLL_S = 0.001  # how often the step is looked at


def parse(text: str | None) -> list[dict]:
    """``--host-faults`` JSON: a list of ``{kind, what, start_step, duration_s, down: [argv], up: [argv]}``;
    ValueError naming what is wrong."""
    if not text:
        return []
    faults = json.loads(text)
    ok = isinstance(faults, list) and all(
        isinstance(f, dict) and isinstance(f.get("start_step"), int) and f["start_step"] >= 0
        and isinstance(f.get("duration_s"), int | float) and 0 < f["duration_s"] < 3600
        and all(isinstance(c, list) and c and all(isinstance(a, str) for a in c) and c[0] == "ip"
                for c in f.get("down", []) + f.get("up", []))
        for f in faults)
    if not ok:
        raise ValueError('expected [{"start_step": k, "duration_s": s, "down": [["ip", ...]], "up": [...]}, ...]')
    return faults


class RealFaults:
    """Applies the planned faults of a run from a thread of its own, watching ``run.step``."""

    def __init__(self, faults: list[dict], run, on_event=None, alive=None):
        self.faults = sorted(faults, key=lambda f: f["start_step"])
        self.run = run
        self.alive = alive or (lambda: set())  # the robots whose agents the plant sees alive (liveliness)
        self.on_event = on_event or (lambda step, level, text: None)
        self.applied: list[dict] = []  # what happened: summary.json's hosts.faults
        self.thread = None
        self.stopped = threading.Event()

    def start(self) -> None:
        if self.faults:
            self.thread = threading.Thread(target=self._loop, name="real-faults", daemon=True)
            self.thread.start()

    def stop(self) -> None:
        """End the thread; a fault still on is ended now (the hosts are healed before the run folder)."""
        self.stopped.set()
        if self.thread is not None:
            self.thread.join(10.0)

    def _apply(self, cmds) -> list[str]:
        errors = []
        for c in cmds:
            proc = subprocess.run(c, capture_output=True, text=True)
            if proc.returncode != 0:
                errors.append(f"{' '.join(c)}: {proc.stderr.strip()}")
        return errors

    def _loop(self) -> None:
        for f in self.faults:
            while self.run.step < f["start_step"] and not self.run.done.is_set():
                if self.stopped.wait(POLL_S):
                    return
            if self.run.done.is_set() or self.stopped.is_set():
                return
            k0, t0 = self.run.step, time.monotonic()
            before = self.alive()
            errors = self._apply(f["down"])
            self.on_event(k0, "ERROR", f"real fault: {f['what']} (for {f['duration_s']:g} s of wall time)")
            lost = set()  # agents whose liveliness the plant lost meanwhile (a lease that expired)
            while time.monotonic() - t0 < f["duration_s"] and not self.stopped.wait(0.05):
                lost |= before - self.alive()
            errors += self._apply(f["up"])
            k1 = self.run.step
            if lost:
                self.on_event(k1, "WARN", f"during {f['what']} the plant lost sight of the agents of robots "
                                          f"{sorted(lost)} (their links' lease expired)")
            self.on_event(k1, "INFO", f"real fault over: {f['what']}")
            row = {"kind": f["kind"], "what": f["what"], "planned_step": f["start_step"], "applied_step": k0,
                   "healed_step": k1, "wall_s": time.monotonic() - t0, "liveliness_lost": sorted(lost),
                   "errors": errors}
            self.applied.append(row)
            if errors:
                logger.warning("real fault %s: %s", f["what"], "; ".join(errors))
