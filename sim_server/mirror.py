"""The observers' mirror of a run: what the plant sends and hears, published again where a stalled observer
cannot slow the run.

An observer connects to the plant's observer endpoint (``--observe``), a Zenoh
session of its own that listens there, connects to nothing, tells nobody of
the run's peers, and publishes with congestion control DROP. Under
``etswarm/<run>/mirror/`` it carries every state the plant sends
(``plant/<i>/state``), every report it takes (``agent/<i>/input``) and every
broadcast those reports announce (``agent/<i>/estimate``, rebuilt from the
report: the estimate its agent sent, stamped and numbered as sent). Each
message keeps its own ``seq`` (a state's is its step, a report's and a
broadcast's count up by one), so an observer that fell behind sees what it
missed. Nothing is published while no observer listens.
"""

from __future__ import annotations

import logging
import threading

import numpy as np

from etswarm.wire import keys, layout, transport

logger = logging.getLogger(__name__)


class Mirror:
    """The mirror of run ``run_id`` of ``scn``; every method is safe to call whether or not it is open."""

    def __init__(self, scn, run_id: str):
        self.scn, self.run = scn, run_id
        self.session = None
        self.listening = threading.Event()  # some observer subscribes
        self.lay_est = layout.estimate_layout(scn.n_robots, scn.dims)
        self.shape = (scn.n_robots, scn.dims)
        self.published = 0
        self.failed = False

    def open(self, config_path, endpoint: str, *, tls: dict | None = None, access_control: dict | None = None) -> None:
        n, run = self.scn.n_robots, self.run
        self.session = transport.open_observer_session(config_path, listen=[endpoint], tls=tls,
                                                       access_control=access_control)
        self.pub_state = [transport.dropping_publisher(self.session, keys.mirror(run, keys.state(run, i + 1)))
                          for i in range(n)]
        self.pub_input = [transport.dropping_publisher(self.session, keys.mirror(run, keys.input_(run, i + 1)))
                          for i in range(n)]
        self.pub_est = [transport.dropping_publisher(self.session, keys.mirror(run, keys.estimate(run, i + 1)))
                        for i in range(n)]
        self.matching = {}
        self.listeners = [p.declare_matching_listener(lambda status, p=p: self._matching(p, status.matching))
                          for p in self.pub_state + self.pub_input + self.pub_est]

    def _matching(self, pub, on: bool) -> None:
        self.matching[id(pub)] = on
        if any(self.matching.values()):
            self.listening.set()
        else:
            self.listening.clear()

    def _put(self, pub, payload) -> None:
        try:
            pub.put(payload)
            self.published += 1
        except Exception as exc:  # the mirror is a courtesy: it never stops the run
            if not self.failed:
                self.failed = True
                logger.warning("observer mirror: %s", exc)

    def state(self, i: int, payload: bytes) -> None:
        """0-based agent i's state message, as sent."""
        if self.listening.is_set():
            self._put(self.pub_state[i], payload)

    def report(self, robot: int, kind: str, payload: bytes, report) -> None:
        """1-based ``robot``'s report (``kind`` init or input) as taken, and its broadcast if it fired."""
        if not self.listening.is_set():
            return
        self._put(self.pub_input[robot - 1], payload)
        step, xhat, count, fired = report[1], report[4], report[5], report[6]
        if fired:  # the estimate its agent broadcast: of the next step (an init report's own step)
            stamp = step + 1 if kind == "input" else step
            self._put(self.pub_est[robot - 1],
                      self.lay_est.encode(robot, stamp, count - 1, np.frombuffer(xhat).reshape(self.shape)))

    def close(self) -> None:
        if self.session is not None:
            try:
                self.session.close()
            except Exception:  # pragma: no cover - closing at exit
                pass
            self.session = None
