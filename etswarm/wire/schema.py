"""The message schema of the distributed runtime (docs/guide/launch.md, §9): msgpack maps, encoded and validated.

Every message is a map with ``v`` (schema version), ``kind``, ``from``
(sender robot 1..N, 0 for the plant), ``step`` (stamp), ``seq`` (sender's
sequence number for that kind) and named float64 arrays, each as
``{"shape": [...], "data": raw little-endian float64 bytes}``.

:func:`decode` validates the form of a message; a bad one raises
:class:`WireError` whose ``reason`` is one of :data:`REASONS`, which receivers
count and log. The fixed-width layouts of a tick's messages live in
:mod:`etswarm.wire.layout`, checks against the run in :mod:`etswarm.wire.inbox`, the
Zenoh session in :mod:`etswarm.wire.transport`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from threading import local

import msgpack
import numpy as np

from etswarm.errors import WireError

SCHEMA_VERSION = 1
KINDS = ("hello", "estimate", "init", "state", "input", "stop", "bye", "status")
REASONS = ("malformed", "version", "kind", "shape", "nonfinite", "foreign_sender", "sender_mismatch",
           "stale", "duplicate", "gap", "out_of_range", "future", "bad_time", "overflow", "oversize")
#: Why a message is rejected, in words (the docs' reference table).
REASON_WORDS = {
    "malformed": "not msgpack, not a map, a field of the wrong type, a meta value that is not what it should be (a "
                 "count that is not an integer, a final report whose fields are not the run's)",
    "version": "another schema version",
    "kind": "a kind of message the key does not carry",
    "shape": "an array of the wrong shape or byte length",
    "nonfinite": "a NaN or Inf anywhere (arrays, norms)",
    "foreign_sender": "a robot that is not an in-neighbour of the receiver",
    "sender_mismatch": "a sender that is not the key's owner (the plant on a state or control key)",
    "stale": "an older seq, a stamp not after the last accepted one, a tick of a step already done",
    "duplicate": "a repeated seq, a report of a step already taken",
    "gap": "a seq that skips ahead: never accepted, so a receiver never waits for the ones between",
    "out_of_range": "a step or stamp outside the run, an estimate whose seq exceeds its stamp, a count that grows by "
                    "more than one broadcast a step, missed-message counts or norms out of range",
    "future": "a stamp further ahead of the receiver's own step than the protocol allows (lockstep: 2 steps), a "
              "report of a step the plant has not sent, a tick while another waits",
    "bad_time": "(realtime) a send time that is not a finite number within an hour of the receiver's clock: the "
                "estimate is used, its time is not",
    "overflow": "more estimates before an agent's start than it keeps (256): the oldest are dropped",
    "oversize": "longer than the largest message the run can send on the key (etswarm.wire.sizes): dropped before "
                "it is decoded",
}
F64 = np.dtype("<f8")  # every array on the wire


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
    a = as_f64(a)
    return {"shape": list(a.shape), "data": a.tobytes()}  # tobytes: C order, whatever the strides


def as_f64(a) -> np.ndarray:
    """``a`` as a float64 array (itself when it is one)."""
    return a if a.__class__ is np.ndarray and a.dtype == F64 else np.asarray(a, dtype=F64)


def all_finite(values) -> bool:
    """Whether every value is finite: a finite sum says so at once; otherwise look at each (finite values
    may overflow the sum)."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


_LOCAL = local()
_KIND_SET = frozenset(KINDS)


def decode(payload: bytes, *, kinds: tuple | None = None, shapes: dict | None = None, layouts=()) -> Message:
    """Unpack and validate one message.

    Parameters
    ----------
    kinds : accepted kinds (others: ``kind``).
    shapes : required array shapes by name (missing or different: ``shape``).
    layouts : :class:`etswarm.wire.layout.Layout` s the message probably has (each of an accepted kind, with
        the required shapes): a payload that matches one is read at fixed width, giving the same message.

    This runs for every message of a run, so it is written for speed, but it
    checks everything: types, version, kind, every array's byte length against
    its shape, and that no value is NaN or Inf.
    """
    for layout in layouts:
        values = layout.match(payload)
        if values is not None:
            return layout.message(values)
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
            finite = all_finite(memoryview(data).cast("d"))
        else:
            finite = bool(np.isfinite(np.frombuffer(data, dtype=F64)).all())
        if not finite:
            raise WireError("nonfinite", f"array {name!r} has NaN or Inf")
        arrays[name] = np.frombuffer(data, dtype=F64).reshape(shape)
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
