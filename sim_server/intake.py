"""The plant's intake: every message on the agents' input keys, read, checked and counted (SPEC §9).

:meth:`Intake.read` takes a payload from robot ``who``'s input key and gives
what it is: a tick's report (the values of :func:`etswarm.layout.input_layout`),
an agent's final report (kept here for the summary), or nothing (rejected:
counted under :attr:`Intake.rejected` with its reason, and logged).
"""

from __future__ import annotations

import logging
from collections import Counter

from etswarm import layout, wire

logger = logging.getLogger(__name__)

KINDS_IN = ("init", "input", "bye")


class Intake:
    """Reads the messages of N agents' input keys (robots 1..N)."""

    def __init__(self, n_robots: int, dims: int):
        self.n = n_robots
        self.lay_input = layout.input_layout("input", n_robots, dims)
        self.shapes = {"u": (dims,), "xhat": (n_robots, dims)}
        self.rejected: Counter = Counter()
        self.finals: dict = {}  # robot -> meta of its final report
        self.final_arrays: dict = {}  # robot -> arrays of its final report (realtime: latency and age samples)
        self.crash_finals: dict = {}  # robot -> [meta of the report of each of its agents that died by a fault]
        self.crash_arrays: dict = {}

    def read(self, who: int, payload: bytes):
        """``(kind, value)``: ``("init"|"input", report values)``, ``("bye", meta)``, ``("crash", meta)``
        (the last report of an agent a crash fault ends), or ``(None, None)`` for a rejected message."""
        report = self.lay_input.match(payload)  # a tick's report, read at fixed width
        if report is not None and report[0] == who:
            return "input", report
        try:
            msg = wire.decode(payload, kinds=KINDS_IN)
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
            self.reject(exc.reason, str(exc))
            return None, None
        if msg.meta.get("crash"):
            self.crash_finals.setdefault(msg.sender, []).append(msg.meta)
            self.crash_arrays.setdefault(msg.sender, []).append(dict(msg.arrays))
            return "crash", msg.meta
        self.finals[msg.sender] = msg.meta
        self.final_arrays[msg.sender] = dict(msg.arrays)
        return "bye", msg.meta

    def reject(self, reason: str, detail: str = "") -> None:
        """Count (and log) one rejected message."""
        self.rejected[reason] += 1
        if detail:
            logger.warning("rejected an input message: %s", detail)
