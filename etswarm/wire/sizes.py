"""The largest message each key of a run can carry, from the layouts: a receiver drops a larger one before decoding it.

Every message of a run has a bounded size: a tick's messages are fixed-width
layouts (:mod:`etswarm.wire.layout`), and the rest (init, stop, hello, status,
a final report) hold at most a known number of values of known widths. The
bounds here are those messages written with every value at its widest
(9-byte integers and floats, every optional field present, every array at
its longest), through the same encoder the processes use, plus
:data:`HEADROOM`. A receiver refuses anything longer (reason ``oversize``)
before msgpack sees it, so decoding one message costs at most the time and
memory of the largest message its run can send; Zenoh's own defragmentation
limit of each process is set from the same figures (:func:`process_limit`).

Pure computation: the processes put the figures in their checks and their
Zenoh configuration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from etswarm.maths import graph as graphs
from etswarm.network import accounting
from etswarm.wire.layout import estimate_layout, input_layout, state_layout
from etswarm.wire.schema import REASONS, encode

#: What another conforming encoder may add to a message at its widest (another order of the map's keys, a
#: meta key the receiver does not read) [bytes].
HEADROOM = 512
#: The longest reason a stop on the control key may give [characters] (:func:`etswarm.wire.inbox.control_reason`).
MAX_REASON = 500
_BIG = 2**62  # an integer msgpack writes at its full 9 bytes
_WIDE = 1e300  # a float (always 9 bytes)


@dataclass(frozen=True)
class Sizes:
    """The largest message of each of a run's keys [bytes], :data:`HEADROOM` included."""

    estimate: int  # agent j's estimate key (j's broadcasts and hellos)
    state: int  # the plant's state key of one agent (ticks, init, stop, hello requests)
    control: int  # the run's control key (the plant's stop)
    input: int  # agent i's input key (reports, status, final report)

    def agent(self) -> int:
        """The largest message an agent receives."""
        return max(self.estimate, self.state, self.control)

    def plant(self) -> int:
        """The largest message the plant receives."""
        return self.input


def of_run(scn, *, realtime: bool) -> Sizes:
    """The bounds of a run of ``scn`` in the given mode (lockstep or realtime)."""
    n, dims, steps = scn.n_robots, scn.dims, scn.steps
    degrees = [len(graphs.in_neighbours(scn.adjacency, i)) for i in range(n)]
    deg = max(degrees) if degrees else 0
    detect = scn.detection is not None
    hello = len(encode("hello", _BIG, _BIG, _BIG))

    est = max(estimate_layout(n, dims, stamped=realtime).size, hello)

    x = np.zeros(dims)
    shared = scn.model.channel.kind == "shared"
    plant_meta = {"counts": [_BIG] * deg, "final": True, "count": _BIG} | ({"frames": [_BIG] * deg} if shared else {})
    state = max([len(encode(k, 0, _BIG, _BIG, {"x": x}, **plant_meta)) for k in ("init", "state", "stop")]
                + [state_layout(dims, None if realtime else deg, frames=deg if shared else None).size, hello])

    control = len(encode("stop", 0, _BIG, _BIG, reason="\U0010ffff" * MAX_REASON))

    report = max(input_layout(k, n, dims, detect).size for k in ("init", "input"))
    senders = [_label(k) for k in range(deg)] + ["plant"]  # whom an agent hears: its in-neighbours, the plant
    rejected = {s: {r: _BIG for r in REASONS} for s in senders}
    received = {s: {kind: _BIG for kind in ("estimate", "hello", "init", "state", "stop")} for s in senders}
    waiting = {"robot": _BIG, "broadcast": _BIG, "heard": _BIG, "step": _BIG, "for_s": _WIDE}
    status = len(encode("status", _BIG, _BIG, _BIG, rejected=rejected, waiting_for=waiting))
    bye = len(encode("bye", _BIG, _BIG, _BIG, final_arrays(deg, steps, realtime),
                     delivered={_link(k): _BIG for k in range(deg)},
                     links={_link(k): {**{c: _BIG for c in accounting.FIELDS}, "mean_delay_steps": _WIDE,
                                       "max_delay_steps": _BIG} for k in range(deg)},
                     rejected=rejected, received=received, startup_s=_WIDE, estimate_published=_BIG,
                     waited_ticks=_BIG, wait_s=_WIDE, cpu_s=_WIDE, crash=True,
                     **({"residual": [_WIDE] * n, "alarm": _BIG} if detect else {})))
    return Sizes(estimate=est + HEADROOM, state=state + HEADROOM, control=control + HEADROOM,
                 input=max(report, status, bye) + HEADROOM)


def _label(k: int) -> str:
    """A robot's label at its widest (robots are numbered up to 100 000: six digits)."""
    return str(100_000 + k)


def _link(k: int) -> str:
    return f"{_label(k)}->{_label(k)}"


def final_arrays(in_degree: int, steps: int, realtime: bool) -> dict:
    """The longest arrays an agent's final report may hold: realtime, one latency sample per broadcast of
    each in-neighbour (K + 2 at most) and one information age per in-neighbour value used a step; none in
    lockstep. :class:`sim_server.intake.Intake` refuses longer ones."""
    if not realtime:
        return {}
    out = {f"latency_ms {_link(k)}": np.zeros(max_latency_samples(steps)) for k in range(in_degree)}
    out["age_ms"] = np.zeros(max_age_samples(in_degree, steps))
    return out


def max_latency_samples(steps: int) -> int:
    """The most latency samples of one in-link a final report holds: one per broadcast (stamps 0..K+1)."""
    return steps + 2


def max_age_samples(in_degree: int, steps: int) -> int:
    """The most information-age samples a final report holds: one per in-neighbour value per step."""
    return (steps + 1) * max(1, in_degree)


def process_limit(largest: int) -> int:
    """Zenoh's ``transport/link/rx/max_message_size`` for a process whose largest message is ``largest``:
    the same figure (Zenoh drops a longer message while it reassembles it, so it never costs that memory)."""
    return int(largest)
