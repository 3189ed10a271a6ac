"""The plant's intake: every message on the agents' input keys, read, checked against the run and counted (docs/reference/rejections.md).

:meth:`Intake.read` takes a payload from robot ``who``'s input key and gives
what it is: a tick's report (the values of :func:`etswarm.wire.layout.input_layout`),
an agent's status (its rejection counts while the run goes on), its final
report (kept here, every field checked, for the summary), or nothing
(rejected: counted under :attr:`Intake.rejected` with its reason, and logged).

A report is checked against the run before it reaches a buffer: its step lies
inside the run, its broadcast count grows by one exactly when it says its
trigger fired (an agent broadcasts at most once a step; a count is what other
agents wait for), its counts of missed messages and its norms are in range.
"""

from __future__ import annotations

import logging
import math
from collections import Counter

import numpy as np

from etswarm.maths import graph as graphs
from etswarm.wire import keys, layout, sizes, schema as wire
from etswarm.network import accounting

logger = logging.getLogger(__name__)

KINDS_IN = ("init", "input", "bye", "status")
MAX_COUNT = 2**62  # a counter beyond this is not one
AGENT_KINDS = ("estimate", "hello", "init", "state", "stop")  # what an agent takes, as its report counts them
LOGGED = 5  # rejections logged per sender and reason (the rest are counted)
DETAIL_CHARS = 300  # a rejection's detail in the log is cut here (it may quote the message)


class Intake:
    """Reads the messages of N agents' input keys (robots 1..N) of a run of ``scn``; ``counts`` are the
    broadcast counts the plant has taken (updated in place by the plant), what a report's count must follow.
    ``realtime``: the run's mode (its final reports carry timing samples); ``run``: its id, for the log."""

    def __init__(self, scn, counts, *, realtime: bool = False, run: str = "<run>"):
        self.n, self.steps, self.run = scn.n_robots, scn.steps, run
        self.limit = sizes.of_run(scn, realtime=realtime).input  # the largest message an input key carries
        self.counts = counts
        self.detect = scn.detection is not None
        self.lay_input = layout.input_layout("input", scn.n_robots, scn.dims, self.detect)
        self.shapes = {"u": (scn.dims,), "xhat": (scn.n_robots, scn.dims)}
        if self.detect:
            self.shapes["residual"] = (scn.n_robots,)
        self.in_nb = [(graphs.in_neighbours(scn.adjacency, i) + 1).tolist() for i in range(scn.n_robots)]
        self.links_of = [{f"{j}->{i + 1}" for j in self.in_nb[i]} for i in range(scn.n_robots)]
        self.rejected: Counter = Counter()  # reason -> messages
        self.rejected_from: Counter = Counter()  # (robot whose key carried it, reason) -> messages
        self.received: Counter = Counter()  # (robot, kind) -> messages taken
        self.finals: dict = {}  # robot -> meta of its final report
        self.final_arrays: dict = {}  # robot -> arrays of its final report (realtime: latency and age samples)
        self.crash_finals: dict = {}  # robot -> [meta of the report of each of its agents that died by a fault]
        self.crash_arrays: dict = {}
        self.statuses: dict = {}  # robot -> its latest status (rejection counts, what it waits for)

    def read(self, who: int, payload: bytes):
        """``(kind, value)``: ``("init"|"input", report values)``, ``("status", meta)``, ``("bye", meta)``,
        ``("crash", meta)`` (the last report of an agent a crash fault ends), or ``(None, None)`` for a
        rejected message."""
        try:
            if len(payload) > self.limit:  # before any decoding: its cost is bounded by the run's largest message
                raise wire.WireError("oversize", f"{len(payload)} bytes, more than the {self.limit} of the run's "
                                                 "largest report (not decoded)")
            report = self.lay_input.match(payload)  # a tick's report, read at fixed width
            if report is not None and report[0] == who:
                report = layout.report_values(report, self.detect)
                self._check(who, report)
                self.received[who, "input"] += 1
                return "input", report
            msg = wire.decode(payload, kinds=KINDS_IN)
            if msg.sender != who or not 1 <= msg.sender <= self.n:
                raise wire.WireError("sender_mismatch", f"robot {msg.sender} on robot {who}'s key")
            if msg.kind in ("init", "input"):
                for name, shape in self.shapes.items():
                    a = msg.arrays.get(name)
                    if a is None or a.shape != shape:
                        raise wire.WireError("shape", f"array {name!r}: expected {list(shape)}")
                try:
                    values = layout.report_values(self.lay_input.values(msg), self.detect)  # as the fixed-width path
                except (TypeError, ValueError, OverflowError):
                    raise wire.WireError("malformed", "count, missed, delta_norm, threshold or alarm is not a "
                                                      "number") from None
                self._check(who, values)
                self.received[who, msg.kind] += 1
                return msg.kind, values
            if msg.kind == "status":
                self.statuses[who] = self._status(who, msg.meta)
                self.received[who, "status"] += 1
                return "status", self.statuses[who]
            meta, arrays = self._final(who, msg)
        except wire.WireError as exc:
            self.reject(exc.reason, str(exc), who=who)
            return None, None
        self.received[who, "bye"] += 1
        meta["step"] = msg.step  # (decode checked it is an int; the plant uses it only if it is the last step)
        if meta.get("crash"):
            self.crash_finals.setdefault(who, []).append(meta)
            self.crash_arrays.setdefault(who, []).append(arrays)
            return "crash", meta
        self.finals[who] = meta
        self.final_arrays[who] = arrays
        return "bye", meta

    def reject(self, reason: str, detail: str = "", who: int | None = None) -> None:
        """Count (and log, the first few of each robot and reason) one rejected message on robot ``who``'s
        input key (in a secure run only agent ``who`` may write there)."""
        self.rejected[reason] += 1
        if who is not None:
            self.rejected_from[who, reason] += 1
        if detail and (who is None or self.rejected_from[who, reason] <= LOGGED):
            where = f"from robot {who} on {keys.input_(self.run, who)}" if who is not None else "an input message"
            logger.warning("rejected a message %s: %s", where, detail[:DETAIL_CHARS])

    def rejected_by_sender(self) -> dict:
        """What the plant rejected, by robot and reason: ``{"2": {"oversize": 17}}``."""
        out: dict = {}
        for (who, reason), n in sorted(self.rejected_from.items()):
            out.setdefault(str(who), {})[reason] = n
        return out

    def receipts(self) -> dict:
        """What the plant took, by robot and kind: ``{"1": {"init": 1, "input": 12000, "bye": 1}}``."""
        out: dict = {}
        for (who, kind), n in sorted(self.received.items()):
            out.setdefault(str(who), {})[kind] = n
        return out

    def evidence(self, robot: int) -> str:
        """What the plant knows of 1-based ``robot``'s trouble, for a failed run's ``error``: the messages it
        rejected (its own counts, from its status or final report) and the broadcast it waits for."""
        meta = self.finals.get(robot) or self.statuses.get(robot) or {}
        parts = []
        rej = [(reason, n, sender) for sender, reasons in (meta.get("rejected") or {}).items()
               for reason, n in reasons.items()]
        if rej:
            detail = ", ".join(f"{reason} {n} from " + ("the plant" if sender == "plant" else f"robot {sender}")
                               for reason, n, sender in sorted(rej, key=lambda r: -r[1]))
            parts.append(f"it had rejected {sum(n for _, n, _ in rej)} messages ({detail})")
        mine = sum(n for (who, _), n in self.rejected_from.items() if who == robot)
        if mine:
            parts.append(f"the plant rejected {mine} messages on its input key")
        w = meta.get("waiting_for")
        if w:
            parts.append(f"it was waiting for robot {w['robot']}'s broadcast #{w['broadcast']} at step {w['step']} "
                         f"(it had heard {w['heard']} of them) for {w['for_s']:.1f} s")
        return "; ".join(parts)

    # ------------------------------------------------------------------ checks against the run
    def _check(self, who, report) -> None:
        _, step, _, _, _, count, fired, missed, dn, thr = report[:layout.REPORT_BASE]
        if not 0 <= step <= self.steps:
            raise wire.WireError("out_of_range", f"robot {who}'s report of step {step} (run of {self.steps} steps)")
        have = int(self.counts[who - 1])
        if count - have != (1 if fired else 0):
            raise wire.WireError("out_of_range", f"robot {who}'s count {count} after {have} with fired={fired} "
                                 "(one broadcast a step at most)")
        if not 0 <= missed <= len(self.in_nb[who - 1]) * (self.steps + 1):
            raise wire.WireError("out_of_range", f"robot {who}'s missed messages {missed}")
        if not (math.isfinite(dn) and math.isfinite(thr)):
            raise wire.WireError("nonfinite", f"robot {who}'s delta_norm {dn} or threshold {thr}")
        if dn < 0 or thr < 0:
            raise wire.WireError("out_of_range", f"robot {who}'s delta_norm {dn} or threshold {thr} below 0")
        if self.detect:
            residual, alarm = report[layout.REPORT_BASE:]
            if not 0 <= alarm <= self.n:
                raise wire.WireError("out_of_range", f"robot {who}'s alarm {alarm} (robots 1..{self.n}, 0: none)")
            if min(np.frombuffer(residual)) < 0:  # (finite: checked with the layout)
                raise wire.WireError("out_of_range", f"robot {who}'s residual norms below 0")

    def _status(self, who, meta) -> dict:
        out = {"rejected": self._by_sender(meta.get("rejected", {}), who, wire.REASONS, "rejection counts")}
        w = meta.get("waiting_for")
        if w is not None:
            if w.__class__ is not dict or not all(_count(w.get(k)) for k in ("robot", "broadcast", "heard", "step")) \
                    or w["robot"] not in self.in_nb[who - 1]:
                raise wire.WireError("malformed", f"robot {who}'s status: waiting_for {w!r}")
            out["waiting_for"] = {k: w[k] for k in ("robot", "broadcast", "heard", "step")}
            out["waiting_for"]["for_s"] = _seconds(w.get("for_s"), who, "waiting_for.for_s")
        return out

    def _final(self, who, msg) -> tuple[dict, dict]:
        """A final report's meta and arrays, every field checked (the summary is built from them)."""
        meta, out = msg.meta, {}
        mine = self.links_of[who - 1]
        for key, value in meta.items():
            if key == "crash":
                out[key] = value is True
            elif key == "delivered":
                if value.__class__ is not dict or not set(value) <= mine or not all(map(_count, value.values())):
                    raise wire.WireError("malformed", f"robot {who}'s final report: delivered {value!r}")
                out[key] = dict(value)
            elif key == "links":
                out[key] = _links(value, mine, who)
            elif key == "rejected":
                out[key] = self._by_sender(value, who, wire.REASONS, "rejection counts")
            elif key == "received":
                out[key] = self._by_sender(value, who, AGENT_KINDS, "message counts")
            elif key in ("estimate_published", "waited_ticks"):
                if not _count(value):
                    raise wire.WireError("malformed", f"robot {who}'s final report: {key} {value!r}")
                out[key] = value
            elif key in ("startup_s", "wait_s", "cpu_s"):
                out[key] = _seconds(value, who, key)
            elif key == "residual" and self.detect:  # the last step's residual norms and alarm (etswarm.maths.detection)
                if value.__class__ is not list or len(value) != self.n or not all(
                        v.__class__ in (int, float) and math.isfinite(v) and v >= 0 for v in value):
                    raise wire.WireError("malformed", f"robot {who}'s final report: residual {value!r}")
                out[key] = [float(v) for v in value]
            elif key == "alarm" and self.detect:
                if value.__class__ is not int or not 0 <= value <= self.n:
                    raise wire.WireError("malformed", f"robot {who}'s final report: alarm {value!r}")
                out[key] = value
            # anything else is not read: left out
        arrays = {}
        deg = len(self.in_nb[who - 1])
        caps = {f"latency_ms {name}": sizes.max_latency_samples(self.steps) for name in mine}
        caps["age_ms"] = sizes.max_age_samples(deg, self.steps)
        for name, a in msg.arrays.items():
            if name not in caps or a.ndim != 1 or a.size > caps[name]:
                raise wire.WireError("malformed", f"robot {who}'s final report: array {name!r} of shape {a.shape}")
            arrays[name] = np.array(a)
        return out, arrays

    def _by_sender(self, value, who, names, what) -> dict:
        """An agent's counts by sender (``"plant"`` or one of its in-neighbours) and name (a reason, a kind)."""
        senders = {"plant", *map(str, self.in_nb[who - 1])}
        if value.__class__ is not dict or not set(value) <= senders or not all(
                v.__class__ is dict and set(v) <= set(names) and all(map(_count, v.values())) for v in value.values()):
            raise wire.WireError("malformed", f"robot {who}'s {what} {value!r}")
        return {s: dict(v) for s, v in value.items()}


def _count(v) -> bool:
    return v.__class__ is int and 0 <= v <= MAX_COUNT


def _seconds(v, who, key):
    if v is None:
        return None
    if v.__class__ not in (int, float) or not (math.isfinite(v) and v >= 0):
        raise wire.WireError("malformed", f"robot {who}'s report: {key} {v!r}")
    return float(v)


def _links(value, mine, who) -> dict:
    if value.__class__ is not dict or not set(value) <= mine:
        raise wire.WireError("malformed", f"robot {who}'s link report {value!r}")
    out = {}
    for name, row in value.items():
        if row.__class__ is not dict or not all(_count(row.get(c, 0)) for c in accounting.FIELDS):
            raise wire.WireError("malformed", f"robot {who}'s link report of {name}")
        counted = {c: row.get(c, 0) for c in accounting.FIELDS}
        if accounting.unaccounted(counted):
            raise wire.WireError("malformed", f"robot {who}'s link report of {name} does not add up (sent "
                                 f"{counted['sent']}, ended {counted['sent'] - accounting.unaccounted(counted)})")
        mean, mx = row.get("mean_delay_steps"), row.get("max_delay_steps")
        if mean is not None and (mean.__class__ not in (int, float) or not math.isfinite(mean) or mean < 0):
            raise wire.WireError("malformed", f"robot {who}'s mean delay on {name}: {mean!r}")
        if mx is not None and not _count(mx):
            raise wire.WireError("malformed", f"robot {who}'s max delay on {name}: {mx!r}")
        out[name] = {**counted, "mean_delay_steps": mean, "max_delay_steps": mx}
    return out
