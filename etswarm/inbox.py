"""Checks of received messages against the run: who may send what, in which order (SPEC §9).

:mod:`etswarm.wire` checks a message's form; this module checks it against
what the receiver knows of the run: the sender is an in-neighbour and the
key's owner, the estimate has the team's shape, sequence numbers move on.
"""

from __future__ import annotations

from etswarm.layout import estimate_layout
from etswarm.wire import Message, WireError, decode


class EstimateInbox:
    """Validates estimates arriving at one agent: sender checks plus stale/duplicate sequence numbers.

    ``accept(key_sender, payload)`` returns the :class:`Message` or raises
    :class:`WireError`; ``key_sender`` is the robot named by the key the
    message arrived on.
    """

    def __init__(self, in_neighbours, shape):
        self.allowed = set(int(j) for j in in_neighbours)  # 1-based
        self.shape = tuple(shape)
        self.last_seq = {j: -1 for j in self.allowed}
        self.layouts = (estimate_layout(*self.shape), estimate_layout(*self.shape, stamped=True)) \
            if len(self.shape) == 2 else ()

    def accept(self, key_sender: int, payload: bytes) -> Message:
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
        last = self.last_seq[msg.sender]
        if msg.seq == last:
            raise WireError("duplicate", f"robot {msg.sender} seq {msg.seq}")
        if msg.seq < last:
            raise WireError("stale", f"robot {msg.sender} seq {msg.seq} after {last}")
        self.last_seq[msg.sender] = msg.seq
        return msg
