"""Checks of the messages an agent receives against the run: who may send what, when, in which order (docs/reference/rejections.md).

:mod:`etswarm.wire.schema` checks a message's form; the inboxes here check it
against what the receiver knows of the run before any value reaches a kernel
or a buffer: the sender is the key's owner (and an in-neighbour), steps and
stamps lie inside the run and near the receiver's own step, sequence numbers
move on by exactly one, broadcast counts grow by at most one a step. A
message that fails raises :class:`etswarm.wire.schema.WireError` with its reason
(:data:`etswarm.wire.schema.REASONS`), which the receiver counts and logs.
"""

from __future__ import annotations

import math

from etswarm.wire.layout import estimate_layout, state_layout
from etswarm.wire.sizes import MAX_REASON
from etswarm.wire.schema import Message, WireError, decode

#: How far ahead of the receiver's own step an estimate's stamp may be, in lockstep: a neighbour may have
#: broadcast for the step after the one whose tick the receiver has not seen yet.
LOCKSTEP_AHEAD = 2


class EstimateInbox:
    """Validates estimates arriving at one agent from its in-neighbours (robots 1..N).

    ``accept(key_sender, payload, step)`` returns the :class:`Message` or raises :class:`WireError`;
    ``key_sender`` is the robot named by the key the message arrived on, ``step`` the receiver's own
    last step (-1 before it started). ``steps`` is K; ``ahead`` how far ahead of the receiver's step a
    stamp may be (:data:`LOCKSTEP_AHEAD` in lockstep; more in realtime, where a receiver may lag).
    """

    def __init__(self, in_neighbours, shape, *, steps: int = 2**62, ahead: int = 2**62):
        self.allowed = set(int(j) for j in in_neighbours)  # 1-based
        self.shape = tuple(shape)
        self.steps, self.ahead = steps, ahead
        self.last_seq = {j: -1 for j in self.allowed}
        self.last_stamp = {j: -1 for j in self.allowed}
        self.layouts = (estimate_layout(*self.shape), estimate_layout(*self.shape, stamped=True)) \
            if len(self.shape) == 2 else ()

    def accept(self, key_sender: int, payload: bytes, step: int = -1) -> Message:
        msg = decode(payload, kinds=("estimate", "hello"), layouts=self.layouts)
        if msg.sender != key_sender:
            raise WireError("sender_mismatch", f"robot {msg.sender} on robot {key_sender}'s key")
        if msg.sender not in self.allowed:
            raise WireError("foreign_sender", f"robot {msg.sender} is not an in-neighbour")
        if msg.kind == "hello":
            return msg
        if "xhat" not in msg.arrays or msg.arrays["xhat"].shape != self.shape:
            got = list(msg.arrays["xhat"].shape) if "xhat" in msg.arrays else None
            raise WireError("shape", f"estimate of robot {msg.sender}: expected {list(self.shape)}, got {got}")
        j, stamp, seq = msg.sender, msg.step, msg.seq
        if not 0 <= stamp <= self.steps or not 0 <= seq <= stamp:
            # one broadcast a step at most: its index never exceeds its stamp
            raise WireError("out_of_range", f"robot {j}'s estimate stamped {stamp}, seq {seq} (run of {self.steps} steps)")
        if stamp > step + self.ahead:
            raise WireError("future", f"robot {j}'s estimate stamped {stamp} while this agent is at step {step}")
        last = self.last_seq[j]
        if seq == last:
            raise WireError("duplicate", f"robot {j} seq {seq}")
        if seq < last:
            raise WireError("stale", f"robot {j} seq {seq} after {last}")
        if seq > last + 1:
            raise WireError("gap", f"robot {j} seq {seq} after {last}: the ones between never came")
        if stamp <= self.last_stamp[j]:
            raise WireError("stale", f"robot {j} stamp {stamp} after {self.last_stamp[j]}")
        self.last_seq[j], self.last_stamp[j] = seq, stamp
        return msg

    def heard(self, j: int) -> int:
        """How many of robot j's broadcasts have been accepted (its next seq)."""
        return self.last_seq[j] + 1

    def resume(self, j: int, count: int) -> None:
        """A fresh agent joins with robot j at ``count`` broadcasts: it never sees the earlier ones."""
        if count - 1 > self.last_seq[j]:
            self.last_seq[j] = count - 1


class PlantInbox:
    """Validates the plant's messages to one agent (``robot`` 0-based): its ticks, init, stop and hellos.

    ``accept(payload)`` returns ``(kind, step, x, counts, meta)`` (``x`` the own position, as raw bytes
    from a fixed-width tick; ``counts`` the in-neighbours' broadcast counts; ``meta`` the rest) or raises
    :class:`WireError`. Ticks come in order: each is the step after the last one accepted; a counter grows
    by at most one a step; the ``final`` tick (the agent dies before the next step) only where the
    scenario's crash schedule ``down_row`` (K+1,) says so. With ``frames`` (a shared channel) a tick
    and the stop also say, per in-link, the stamp of the frame the medium delivers at their step (-1: none),
    in ``meta["frames"]``: each an earlier step than the tick's, later than the link's last one.
    """

    def __init__(self, *, dims: int, in_degree: int, steps: int, realtime: bool, down_row, robot_state: int = 0,
                 frames: bool = False):
        self.dims, self.deg, self.steps, self.realtime = dims, in_degree, steps, realtime
        self.robot_state = robot_state  # the length of the robot model's state an init carries (0: a point)
        self.frames = frames
        self.lay = state_layout(dims, None if realtime else in_degree, frames=in_degree if frames else None)
        self.last_frames = [-1] * in_degree  # the stamp last delivered on each in-link
        self.down = down_row
        self.started = False
        self.last_step = -1
        self.after_init = False
        self.counts = [0] * in_degree  # as last announced
        self.counts_step = -1  # the last step whose broadcasts those counts include

    def accept(self, payload: bytes, *, commit: bool = True):
        """The message's ``(kind, step, x, counts, meta)``; with ``commit`` False only checked (the inbox does
        not move on)."""
        values = self.lay.match(payload)  # a tick, read at fixed width
        if values is not None:
            if values[0] != 0:
                raise WireError("sender_mismatch", f"robot {values[0]} on the plant's key")
            tail = 4 + (0 if self.realtime else self.deg)
            kind, step, x, counts, meta = "state", values[1], values[3], values[4:tail], _NO_META
            if self.frames:
                meta = {"frames": values[tail:]}
        else:
            msg = decode(payload, kinds=("init", "state", "stop", "hello"))
            if msg.sender != 0:
                raise WireError("sender_mismatch", f"robot {msg.sender} on the plant's key")
            if msg.kind == "hello":
                return "hello", msg.step, None, (), msg.meta
            x = msg.arrays.get("x")
            if x is None or x.shape != (self.dims,):
                raise WireError("shape", f"plant message without a position of shape ({self.dims},)")
            kind, step, counts, meta = msg.kind, msg.step, msg.meta.get("counts", ()), msg.meta
            z = msg.arrays.get("z")
            if kind == "init" and self.robot_state:
                if z is None or z.shape != (self.robot_state,) or not all(map(math.isfinite, z.tolist())):
                    raise WireError("shape", f"an init without a finite robot state of shape ({self.robot_state},)")
                meta = {**meta, "z": z}
            elif z is not None:
                raise WireError("shape", f"a robot state in a plant {kind} (only an init of a robot model has one)")
        if not 0 <= step <= self.steps:
            raise WireError("out_of_range", f"plant {kind} of step {step} (run of {self.steps} steps)")
        if kind == "init":
            self._init(step, counts, meta, commit)
        else:
            if not self.started:
                raise WireError("stale", f"plant {kind} of step {step} before init")
            # a tick computes its step: after init(k) comes tick k (realtime: or k+1, the plant went on), after
            # tick k tick k+1
            first = self.last_step if self.after_init else self.last_step + 1
            last = first + 1 if (self.after_init and self.realtime) else first
            if not first <= step <= last:
                reason = "stale" if step < first else "future"
                raise WireError(reason, f"plant {kind} of step {step} after step {self.last_step}")
            if kind == "state" and step == self.steps:
                raise WireError("out_of_range", f"a tick of step {step}, the last (only a stop)")
            if kind == "stop" and step != self.steps:
                raise WireError("out_of_range", f"a stop at step {step} before the last step {self.steps}")
            if meta.get("final") and not (self.down[step + 1] and not self.down[step]):
                raise WireError("malformed", f"a final tick at step {step} that the crash schedule does not hold")
            self._counts(step, counts, commit=commit)
            if self.frames and not meta.get("final"):
                self._frames(step, meta.get("frames"), commit)
        if commit:
            self.last_step, self.after_init = step, kind == "init"
        return kind, step, x, counts, meta

    def _init(self, step, counts, meta, commit):
        if self.started:
            raise WireError("stale", f"a second init (step {step})")
        count = meta.get("count", 0)
        if count.__class__ is not int or not 0 <= count <= step + 1:
            raise WireError("out_of_range", f"init count {count!r} at step {step}")
        self._counts(step, counts, first=True, commit=commit)
        if commit:
            self.started = True

    def _counts(self, step, counts, first=False, commit=True):
        if self.realtime and not counts:
            return
        if counts.__class__ not in (list, tuple) or len(counts) != self.deg:
            raise WireError("malformed", f"counts {counts!r}: expected {self.deg} integers")
        # the counts of a tick (or stop) of step k are the broadcasts stamped up to k, so they grow by one a step
        # at most; an init's may lack those of its own step (the first init comes before any report)
        grow = step - self.counts_step
        for s, c in enumerate(counts):
            if c.__class__ is not int or not 0 <= c <= step + 1 or (
                    not first and not self.counts[s] <= c <= self.counts[s] + grow):
                raise WireError("out_of_range", f"in-neighbour count {c!r} at step {step} (was {self.counts[s]} "
                                f"up to step {self.counts_step})")
        if commit:
            self.counts, self.counts_step = list(counts), step - 1 if first else step


    def _frames(self, step, frames, commit):
        if frames.__class__ not in (list, tuple) or len(frames) != self.deg:
            raise WireError("malformed", f"frames {frames!r}: expected {self.deg} stamps")
        for s, f in enumerate(frames):
            if f.__class__ is not int or not (f == -1 or self.last_frames[s] < f < step):
                raise WireError("out_of_range", f"a frame stamped {f!r} delivered at step {step} (the last on "
                                f"that link was stamped {self.last_frames[s]})")
        if commit:
            self.last_frames = [max(a, b) for a, b in zip(self.last_frames, frames)]


_NO_META: dict = {}


def control_reason(msg: Message) -> str:
    """The reason of a ``stop`` on the control key, checked: from the plant, a short text."""
    if msg.sender != 0:
        raise WireError("sender_mismatch", f"robot {msg.sender} on the control key")
    reason = msg.meta.get("reason", "")
    if reason.__class__ is not str or len(reason) > MAX_REASON:
        raise WireError("malformed", "a stop whose reason is not a short text")
    return "".join(c if c.isprintable() else "?" for c in reason)


def finite_float(v) -> bool:
    return v.__class__ is float and math.isfinite(v)
