"""Wire format of the distributed runtime (SPEC §6, §9): msgpack maps.

Every message is a map with ``v`` (schema version), ``kind``, ``from``
(sender robot 1..N, 0 for the plant), ``step`` (stamp), ``seq`` (sender's
sequence number for that kind) and named float64 arrays, each as
``{"shape": [...], "data": raw little-endian float64 bytes}``.

:func:`decode` validates everything; a bad message raises :class:`WireError`
whose ``reason`` is one of :data:`REASONS`, which receivers count and log.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from threading import get_ident, local

import msgpack
import numpy as np

SCHEMA_VERSION = 1
KINDS = ("hello", "estimate", "init", "state", "input", "stop", "bye")
REASONS = ("malformed", "version", "kind", "shape", "nonfinite", "foreign_sender", "sender_mismatch",
           "stale", "duplicate")
_F64 = np.dtype("<f8")


class WireError(ValueError):
    """A rejected message; ``reason`` names why (one of :data:`REASONS`)."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(slots=True)
class Message:
    kind: str
    sender: int  # 1..N, 0 = plant
    step: int
    seq: int
    arrays: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)


def encode(kind: str, sender: int, step: int, seq: int, arrays: dict | None = None, **meta) -> bytes:
    """Pack one message. ``arrays`` maps names to float64 arrays; ``meta`` holds plain msgpack values."""
    body = {"v": SCHEMA_VERSION, "kind": kind, "from": int(sender), "step": int(step), "seq": int(seq)}
    if arrays:
        body["arrays"] = {k: _array_spec(a) for k, a in arrays.items()}
    if meta:
        body["meta"] = meta
    try:
        packer = _LOCAL.packer
    except AttributeError:  # one Packer per thread (it holds a buffer), made on first use
        packer = _LOCAL.packer = msgpack.Packer(use_bin_type=True)
    return packer.pack(body)


def _array_spec(a) -> dict:
    if a.__class__ is not np.ndarray or a.dtype != _F64:
        a = np.asarray(a, dtype=_F64)
    return {"shape": list(a.shape), "data": a.tobytes()}  # tobytes: C order, whatever the strides


_LOCAL = local()
_KIND_SET = frozenset(KINDS)


def decode(payload: bytes, *, kinds: tuple | None = None, shapes: dict | None = None) -> Message:
    """Unpack and validate one message.

    Parameters
    ----------
    kinds : accepted kinds (others: ``kind``).
    shapes : required array shapes by name (missing or different: ``shape``).

    This runs for every message of a run, so it is written for speed, but it
    checks everything: types, version, kind, every array's byte length against
    its shape, and that no value is NaN or Inf.
    """
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types on garbage
        raise WireError("malformed", f"not msgpack ({type(exc).__name__})") from None
    if body.__class__ is not dict:
        raise WireError("malformed", "not a map")
    if body.get("v") != SCHEMA_VERSION:
        raise WireError("version", f"schema {body.get('v')!r}, expected {SCHEMA_VERSION}")
    kind = body.get("kind")
    if kind not in _KIND_SET or (kinds is not None and kind not in kinds):
        raise WireError("kind", f"unexpected kind {kind!r}")
    sender, step, seq = body.get("from"), body.get("step"), body.get("seq")
    if sender.__class__ is not int or step.__class__ is not int or seq.__class__ is not int:
        raise WireError("malformed", "'from', 'step' and 'seq' must be integers")
    raw_arrays = body.get("arrays", _EMPTY)
    if raw_arrays.__class__ is not dict:
        raise WireError("malformed", "arrays must be a map")
    arrays = {}
    for name, spec in raw_arrays.items():
        if spec.__class__ is not dict:
            raise WireError("malformed", f"array {name!r}")
        data, shape = spec.get("data"), spec.get("shape")
        if data.__class__ is not bytes or shape.__class__ is not list:
            raise WireError("malformed", f"array {name!r}")
        size = 1
        for n in shape:
            if n.__class__ is not int or n < 0:
                raise WireError("malformed", f"array {name!r}")
            size *= n
        if len(data) != 8 * size:
            raise WireError("shape", f"array {name!r}: {len(data)} bytes for shape {shape}")
        if size <= 1024:
            # a finite sum means every value is finite; otherwise look (finite values may overflow the sum)
            values = memoryview(data).cast("d")
            finite = math.isfinite(sum(values)) or all(map(math.isfinite, values))
        else:
            finite = bool(np.isfinite(np.frombuffer(data, dtype=_F64)).all())
        if not finite:
            raise WireError("nonfinite", f"array {name!r} has NaN or Inf")
        arrays[name] = np.frombuffer(data, dtype=_F64).reshape(shape)
    if shapes:
        for name, shape in shapes.items():
            a = arrays.get(name)
            if a is None or a.shape != shape:
                got = None if a is None else list(a.shape)
                raise WireError("shape", f"array {name!r}: expected {list(shape)}, got {got}")
    meta = body.get("meta", _EMPTY)
    if meta.__class__ is not dict:
        raise WireError("malformed", "meta must be a map")
    return Message(kind, sender, step, seq, arrays, meta)


_EMPTY: dict = {}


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

    def accept(self, key_sender: int, payload: bytes) -> Message:
        msg = decode(payload, kinds=("estimate", "hello"))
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


# ----------------------------------------------------------------------------- Zenoh sessions


def session_config(config_path: str | None, *, listen=(), connect=()):
    """A ``zenoh.Config`` from the project's JSON5 session file plus ``--listen/--connect`` overrides."""
    import json

    import zenoh

    conf = zenoh.Config.from_file(str(config_path)) if config_path else zenoh.Config()
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def open_session(config_path: str | None, *, listen=(), connect=()):
    """Open a Zenoh session (peer, loopback, multicast scouting off by the session file).

    Zenoh's receiving runtime gets one worker thread (``ZENOH_RUNTIME``, unless the environment sets it):
    every subscriber callback of the process then runs on that one thread, so they never contend for
    the interpreter lock, and a lockstep tick costs a tenth less CPU.
    """
    import os

    os.environ.setdefault("ZENOH_RUNTIME", RUNTIME)
    import zenoh

    return zenoh.open(session_config(config_path, listen=listen, connect=connect))


RUNTIME = "(rx: (worker_threads: 1))"  # Zenoh's runtime settings (RON), see open_session


def reliable_publisher(session, key: str):
    """A publisher that never drops under load (congestion control BLOCK, reliable).

    Loss is the network model's job, never the transport's.
    """
    import zenoh

    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                     reliability=zenoh.Reliability.RELIABLE)


def has_subscriber(publisher) -> bool:
    """Whether a publisher currently reaches at least one subscriber."""
    return bool(publisher.matching_status.matching)


def subscribe(session, key: str, callback):
    """Subscribe ``callback`` to ``key``; it runs on Zenoh's receiving thread itself.

    zenoh-python's default ("indirect") callbacks hand each sample to one extra
    Python thread per subscriber: a thread switch per message. A direct
    callback skips it, but the Rust thread then gets a fresh Python thread
    state for every call (an mmap/munmap of its frame stack each time), unless
    the thread's state is kept: the first call on each receiving thread takes
    a lasting reference to it (``PyGILState_Ensure`` without its release).
    Measured: ~10 % less CPU per lockstep tick than the default callbacks (plant 1.81 -> 1.60 s per 3000 ticks).
    """
    import zenoh

    def direct(sample):
        if get_ident() not in _PINNED:
            _keep_thread_state()
        try:
            callback(sample)
        except Exception:  # zenoh-python drops what a direct callback raises: say it
            _logger.exception("the callback of %s failed", key)

    return session.declare_subscriber(key, zenoh.handlers.Callback(direct, indirect=False))


_logger = logging.getLogger(__name__)
_PINNED: set = set()  # idents of the receiving threads whose Python thread state is kept


def _keep_thread_state():
    import ctypes

    ctypes.pythonapi.PyGILState_Ensure()  # the GIL is held here: this only raises the thread's count
    _PINNED.add(get_ident())
