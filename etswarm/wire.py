"""Wire format of the distributed runtime (SPEC §6, §9): msgpack maps.

Every message is a map with ``v`` (schema version), ``kind``, ``from``
(sender robot 1..N, 0 for the plant), ``step`` (stamp), ``seq`` (sender's
sequence number for that kind) and named float64 arrays, each as
``{"shape": [...], "data": raw little-endian float64 bytes}``.

:func:`decode` validates everything; a bad message raises :class:`WireError`
whose ``reason`` is one of :data:`REASONS`, which receivers count and log.
The messages of a lockstep tick are written at fixed width (:class:`Layout`:
the same maps, every integer and float at full width), so the receivers
check and read them in one go; anything else takes the general path.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass, field
from functools import lru_cache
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
    a = _as_f64(a)
    return {"shape": list(a.shape), "data": a.tobytes()}  # tobytes: C order, whatever the strides


def _as_f64(a) -> np.ndarray:
    return a if a.__class__ is np.ndarray and a.dtype == _F64 else np.asarray(a, dtype=_F64)


def _finite(values) -> bool:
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
    layouts : :class:`Layout` s the message probably has (each of an accepted kind, with the required
        shapes): a payload that matches one is read at fixed width, giving the same message.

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
            finite = _finite(memoryview(data).cast("d"))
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


class Layout:
    """One message shape — a kind, its arrays' shapes, its meta keys and their types — written at fixed width.

    The bytes are the same msgpack map :func:`encode` writes (any msgpack reader, and :func:`decode`,
    reads them), except that every integer is a 9-byte int64 and every float a 9-byte float64, which
    msgpack allows; so every message of the layout has the same length and the same bytes outside its
    values. That makes the hot path of a lockstep tick cheap on both sides (~1 µs instead of ~5 to
    write, ~2 µs instead of ~6-10 to read and validate):

    - ``encode(sender, step, seq, *values)`` is one ``struct.pack`` (see :meth:`_specialise`);
    - :meth:`match` checks the length and every fixed byte of the payload at once (the payload as one
      big integer, masked, against the layout's), reads the values with one ``struct.unpack`` and
      checks every array value is finite. A payload that matches is exactly a valid message of this
      layout; one that does not (another layout, another encoder's valid bytes, garbage) gives ``None``,
      and the receiver then calls :func:`decode`, which accepts it or rejects it with its reason.

    ``meta`` is a sequence of ``(name, type)``, type ``"int"``, ``"float"``, ``"bool"`` or ``("ints", m)``
    (a list of m integers). Values are, in order: sender, step, seq, then each array (a float64 array
    of its shape to ``encode``; its raw bytes from :meth:`match`), then each meta value (an ``("ints", m)``
    one sequence to ``encode``, m separate values from :meth:`match`).
    """

    def __init__(self, kind: str, arrays: dict | None = None, meta=()):
        if kind not in _KIND_SET:
            raise ValueError(f"unknown kind {kind!r}")
        arrays, meta = dict(arrays or {}), list(meta)
        if len(arrays) > 15 or len(meta) > 15:
            raise ValueError("a layout holds at most 15 arrays and 15 meta keys")

        def p(obj):
            return msgpack.packb(obj, use_bin_type=True)

        pieces = []  # (the fixed bytes before a value, the value's struct code)
        fixed = bytearray()

        def value(code):
            pieces.append((bytes(fixed), code))
            fixed.clear()

        fixed += bytes([0x80 | (5 + bool(arrays) + bool(meta))]) + p("v") + p(SCHEMA_VERSION) + p("kind") + p(kind)
        for name in ("from", "step", "seq"):
            fixed += p(name) + b"\xd3"
            value("q")
        self.names, self.shapes = list(arrays), []
        if arrays:
            fixed += p("arrays") + bytes([0x80 | len(arrays)])
            for name, shape in arrays.items():
                shape = tuple(int(n) for n in shape)
                nbytes = 8 * int(np.prod(shape, dtype=np.int64))
                bin_head = p(bytes(nbytes))[:-nbytes or None]  # the header msgpack writes before that many bytes
                fixed += p(name) + b"\x82" + p("shape") + p(list(shape)) + p("data") + bin_head
                value(f"{nbytes}s")
                self.shapes.append(shape)
        self.bools = []  # positions of the bool values (their byte is 0xc2 or 0xc3)
        if meta:
            fixed += p("meta") + bytes([0x80 | len(meta)])
            for name, typ in meta:
                fixed += p(name)
                if typ == "int":
                    fixed += b"\xd3"
                    value("q")
                elif typ == "float":
                    fixed += b"\xcb"
                    value("d")
                elif typ == "bool":
                    self.bools.append(len(pieces))
                    value("B")
                elif isinstance(typ, tuple) and typ[0] == "ints" and 0 <= typ[1] < 16:
                    fixed += bytes([0x90 | typ[1]])
                    for _ in range(typ[1]):
                        fixed += b"\xd3"
                        value("q")
                else:
                    raise ValueError(f"meta {name!r}: unknown type {typ!r}")
        tail = bytes(fixed)  # fixed bytes after the last value (an empty list, say)
        self.kind, self.meta = kind, meta
        self._pack = struct.Struct(">" + "".join(f"{len(f)}s{c}" for f, c in pieces) + f"{len(tail)}s")
        self._values = struct.Struct(">" + "".join(f"{len(f)}x{c}" for f, c in pieces) + f"{len(tail)}x")
        self._fixed = [f for f, _ in pieces] + [tail]  # the fixed bytes before each value, and after the last
        self._arrays = [(name, 3 + s, shape) for s, (name, shape) in enumerate(zip(self.names, self.shapes))]
        self._metas, at = [], 3 + len(self.names)  # (name, position of its value, length of a list or None)
        for name, typ in meta:
            m = typ[1] if typ.__class__ is tuple else None
            self._metas.append((name, at, m))
            at += 1 if m is None else m
        # the array bytes as little-endian doubles, everything else skipped: one read for the finite check
        floats, skip = [], 0
        for f, c in pieces:
            skip += len(f)
            if c.endswith("s"):
                floats.append(f"{skip}x{int(c[:-1]) // 8}d")
                skip = 0
            else:
                skip += struct.calcsize(">" + c)
        self._floats = struct.Struct("<" + "".join(floats)) if floats else None
        self.size = self._pack.size
        mask, want = bytearray(), bytearray()
        for f, c in pieces + [(tail, "")]:
            mask += b"\xff" * len(f)
            want += f
            if c == "B":  # a bool: 0xc2 or 0xc3, the last bit free
                mask += b"\xfe"
                want += b"\xc2"
            else:  # a value: any bytes
                width = struct.calcsize(">" + c)
                mask += bytes(width)
                want += bytes(width)
        self._mask, self._want = int.from_bytes(mask, "big"), int.from_bytes(want, "big")
        self._specialise()

    def _bytes(self, a, s: int) -> bytes:
        """Array ``s``'s raw bytes, checked against its shape."""
        a = _as_f64(a)
        if a.shape != self.shapes[s]:
            raise ValueError(f"{self.kind} layout: array {self.names[s]!r} of shape {a.shape}, "
                             f"expected {self.shapes[s]}")
        return a.tobytes()

    def _count(self, name, seq):
        raise ValueError(f"{self.kind} layout: meta {name!r} holds {len(seq)} values, expected {dict(self.meta)[name][1]}")

    def _specialise(self):
        """Write this layout's ``encode(sender, step, seq, *arrays, *meta) -> bytes`` (its arrays, then one
        value per meta key, a sequence of m integers for an ``("ints", m)``, in the layout's order): one
        ``struct.pack`` of the fixed bytes and the values, no loops; it runs for every message of a tick
        (~0.6-1 µs; a generic one with loops took twice as long)."""
        params = ["sender", "step", "seq"] + [f"a{s}" for s in range(len(self.shapes))] + [f"m{i}" for i in
                                                                                          range(len(self.meta))]
        body, flat = [], params[:3 + len(self.shapes)]  # flat: the expression of each packed value
        for s, shape in enumerate(self.shapes):
            body.append(f"    a{s} = a{s}.tobytes() if a{s}.__class__ is ndarray and a{s}.dtype is F64 and "
                        f"a{s}.shape == {shape!r} else self._bytes(a{s}, {s})")
        for i, (name, typ) in enumerate(self.meta):
            if typ == "bool":
                flat.append(f"0xC3 if m{i} else 0xC2")
            elif typ.__class__ is tuple:
                body.append(f"    if len(m{i}) != {typ[1]}:\n        self._count({name!r}, m{i})")
                flat += [f"m{i}[{j}]" for j in range(typ[1])]
            else:
                flat.append(f"m{i}")
        args = "".join(f"F{i}, {v}, " for i, v in enumerate(flat)) + f"F{len(flat)}"
        src = f"def encode({', '.join(params)}):\n" + "\n".join(body) + f"\n    return pack({args})\n"
        scope = {"ndarray": np.ndarray, "F64": _F64, "self": self, "pack": self._pack.pack}
        scope.update({f"F{i}": f for i, f in enumerate(self._fixed)})
        exec(src, scope)  # noqa: S102 - the source is built above from the layout's own names, nothing else
        self.encode = scope["encode"]

    def match(self, payload: bytes):
        """The validated values of ``payload`` if it is a message of this layout (arrays as raw bytes,
        bools as bools), else ``None``: then :func:`decode` it."""
        if len(payload) != self.size or int.from_bytes(payload, "big") & self._mask != self._want:
            return None
        if self._floats is not None:
            if not _finite(self._floats.unpack_from(payload)):
                return None  # decode() names it: nonfinite
        vals = self._values.unpack(payload)
        if self.bools:
            vals = list(vals)
            for b in self.bools:
                vals[b] = vals[b] == 0xC3
        return vals

    def message(self, values) -> Message:
        """The :class:`Message` of the values :meth:`match` gave: what :func:`decode` gives for the payload."""
        arrays = {name: np.ndarray(shape, _F64, values[s]) for name, s, shape in self._arrays}
        meta = {name: values[at] if m is None else list(values[at:at + m]) for name, at, m in self._metas}
        return Message(self.kind, values[0], values[1], values[2], arrays, meta)

    def values(self, msg: Message) -> list:
        """The values :meth:`match` gives, from a message :func:`decode` read (the inverse of
        :meth:`message`): arrays as raw bytes (of this layout's shapes, else ``ValueError``), each meta
        value as its type (a missing one as its type's zero); ``TypeError``/``ValueError``/``OverflowError``
        if one is not of its type."""
        out = [msg.sender, msg.step, msg.seq] + [self._bytes(msg.arrays.get(name), s)
                                                  for s, name in enumerate(self.names)]
        for name, typ in self.meta:
            v = msg.meta.get(name, _ABSENT)
            if typ.__class__ is tuple:
                v = () if v is _ABSENT else v
                if len(v) != typ[1]:
                    self._count(name, v)
                out += [int(c) for c in v]
            else:
                out.append(_MAKE[typ](0 if v is _ABSENT else v))
        return out


_ABSENT = object()
_MAKE = {"int": int, "float": float, "bool": bool}  # a meta value of a layout's type, from what decode read


# The layouts of a lockstep tick's messages (the agents and the plant write and read the same ones)
INPUT_META = (("count", "int"), ("fired", "bool"), ("missed", "int"), ("delta_norm", "float"), ("threshold", "float"))


@lru_cache(maxsize=None)
def input_layout(kind: str, n_robots: int, dims: int) -> Layout:
    """An agent's report to the plant (``init`` or ``input``): its input ``u`` and its estimate ``xhat``."""
    return Layout(kind, {"u": (dims,), "xhat": (n_robots, dims)}, INPUT_META)


@lru_cache(maxsize=None)
def state_layout(dims: int, in_degree: int | None) -> Layout:
    """The plant's tick to one agent: its position and its in-neighbours' broadcast counts so far
    (``in_degree`` None: no counts, the realtime mode's tick)."""
    return Layout("state", {"x": (dims,)}, [("counts", ("ints", in_degree))] if in_degree is not None else ())


@lru_cache(maxsize=None)
def estimate_layout(n_robots: int, dims: int, stamped: bool = False) -> Layout:
    """A broadcast estimate; ``stamped``: with its send time ``t`` [s since the epoch] (realtime mode)."""
    return Layout("estimate", {"xhat": (n_robots, dims)}, [("t", "float")] if stamped else ())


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
