"""Fixed-width layouts of a lockstep tick's messages: the schema's maps, written and read in one go.

A :class:`Layout` is one message shape of :mod:`etswarm.wire.schema` (a kind, its
arrays' shapes, its meta keys and their types) with every integer and float
at full width, so all its messages have the same length and the same bytes
outside their values. The agents and the plant write and read their tick's
messages through the layouts defined here (:func:`input_layout`,
:func:`state_layout`, :func:`estimate_layout`); anything that does not match
one goes to :func:`etswarm.wire.schema.decode`.
"""

from __future__ import annotations

import struct
from functools import lru_cache

import msgpack
import numpy as np

from etswarm.wire.schema import F64, KINDS, SCHEMA_VERSION, Message, all_finite, as_f64

_KIND_SET = frozenset(KINDS)


class Layout:
    """One message shape — a kind, its arrays' shapes, its meta keys and their types — written at fixed width.

    The bytes are the same msgpack map :func:`encode` writes (any msgpack reader, and :func:`decode`,
    reads them), except that every integer is a 9-byte int64 and every float a 9-byte float64, which
    msgpack allows; so every message of the layout has the same length and the same bytes outside its
    values. That makes the hot path of a lockstep tick cheap on both sides:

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
        # (offset, count) of each array's doubles: the finite check reads them, in numpy for a large estimate
        # (hundreds of robots), else in one struct read of the arrays as little-endian doubles, the rest skipped
        self._spans, at = [], 0
        for f, c in pieces:
            at += len(f)
            width = struct.calcsize(">" + c)
            if c.endswith("s"):
                self._spans.append((at, width // 8))
            at += width
        floats, end = [], 0
        for o, n in self._spans:
            floats.append(f"{o - end}x{n}d")
            end = o + 8 * n
        self._floats = struct.Struct("<" + "".join(floats)) if floats else None
        self._big = sum(n for _, n in self._spans) > BIG_FLOATS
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
        # a small message is compared as one integer (one call); a large one region by region between its
        # arrays, whose own bytes are free: one integer of a whole 6 kB estimate cost more than the rest of its check
        edges = [0, len(mask)] if len(mask) <= WHOLE_BYTES else \
            [0] + [e for o, n in self._spans for e in (o, o + 8 * n)] + [len(mask)]
        self._regions = [(a, b, int.from_bytes(mask[a:b], "big"), int.from_bytes(want[a:b], "big"))
                         for a, b in zip(edges[::2], edges[1::2]) if b > a]
        self._specialise()

    def _bytes(self, a, s: int) -> bytes:
        """Array ``s``'s raw bytes, checked against its shape."""
        a = as_f64(a)
        if a.shape != self.shapes[s]:
            raise ValueError(f"{self.kind} layout: array {self.names[s]!r} of shape {a.shape}, "
                             f"expected {self.shapes[s]}")
        return a.tobytes()

    def _count(self, name, seq):
        raise ValueError(f"{self.kind} layout: meta {name!r} holds {len(seq)} values, expected {dict(self.meta)[name][1]}")

    def _specialise(self):
        """Write this layout's ``encode(sender, step, seq, *arrays, *meta) -> bytes`` (its arrays, then one
        value per meta key, a sequence of m integers for an ``("ints", m)``, in the layout's order): one
        ``struct.pack`` of the fixed bytes and the values, no loops, because it runs for every message of a
        tick."""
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
        scope = {"ndarray": np.ndarray, "F64": F64, "self": self, "pack": self._pack.pack}
        scope.update({f"F{i}": f for i, f in enumerate(self._fixed)})
        exec(src, scope)  # noqa: S102 - the source is built above from the layout's own names, nothing else
        self.encode = scope["encode"]

    def match(self, payload: bytes):
        """The validated values of ``payload`` if it is a message of this layout (arrays as raw bytes,
        bools as bools), else ``None``: then :func:`decode` it."""
        if len(payload) != self.size:
            return None
        for a, b, mask, want in self._regions:
            if int.from_bytes(payload[a:b], "big") & mask != want:
                return None
        if self._big:
            for at, n in self._spans:
                if not np.isfinite(np.frombuffer(payload, "<f8", n, at)).all():
                    return None  # decode() names it: nonfinite
        elif self._floats is not None:
            if not all_finite(self._floats.unpack_from(payload)):
                return None  # decode() names it: nonfinite
        vals = self._values.unpack(payload)
        if self.bools:
            vals = list(vals)
            for b in self.bools:
                vals[b] = vals[b] == 0xC3
        return vals

    def message(self, values) -> Message:
        """The :class:`Message` of the values :meth:`match` gave: what :func:`decode` gives for the payload."""
        arrays = {name: np.ndarray(shape, F64, values[s]) for name, s, shape in self._arrays}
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


BIG_FLOATS = 64  # a message of more array values than this is checked finite by numpy (faster above it)
WHOLE_BYTES = 1024  # a message up to this size has its fixed bytes compared as one integer (faster up to it)
_ABSENT = object()
_MAKE = {"int": int, "float": float, "bool": bool}  # a meta value of a layout's type, from what decode read


#: The meta values of an agent's report, in the order of its layout.
INPUT_META = (("count", "int"), ("fired", "bool"), ("missed", "int"), ("delta_norm", "float"), ("threshold", "float"))


#: A report's values as the plant reads them: the layout's, with a detecting run's residual and alarm moved to
#: the end (sender, step, seq, u, xhat, count, fired, missed, delta_norm, threshold[, residual, alarm]).
REPORT_BASE = 10


@lru_cache(maxsize=None)
def input_layout(kind: str, n_robots: int, dims: int, detect: bool = False) -> Layout:
    """An agent's report to the plant (``init`` or ``input``): its input ``u`` and its estimate ``xhat``; with
    ``detect`` (a run with ``[detection]``) also its residual norms ``residual`` (N,) [m] and its ``alarm``
    (the robot it isolates, 0 for none), for the record."""
    if not detect:
        return Layout(kind, {"u": (dims,), "xhat": (n_robots, dims)}, INPUT_META)
    return Layout(kind, {"u": (dims,), "xhat": (n_robots, dims), "residual": (n_robots,)},
                  INPUT_META + (("alarm", "int"),))


def report_values(values, detect: bool):
    """A report's values (:meth:`Layout.match` or :meth:`Layout.values` of :func:`input_layout`) in the
    plant's order, :data:`REPORT_BASE` first and a detecting run's residual (raw bytes) and alarm after."""
    if not detect:
        return values
    return (*values[:5], *values[6:11], values[5], values[11])


@lru_cache(maxsize=None)
def state_layout(dims: int, in_degree: int | None, frames: int | None = None) -> Layout:
    """The plant's tick to one agent: its position and its in-neighbours' broadcast counts so far
    (``in_degree`` None: no counts, the realtime mode's tick); with ``frames`` (a shared channel: the agent's
    in-degree) also, per in-link, the stamp of the frame the medium delivers at this step (-1: none)."""
    meta = [("counts", ("ints", in_degree))] if in_degree is not None else []
    return Layout("state", {"x": (dims,)}, meta + ([("frames", ("ints", frames))] if frames is not None else []))


def frame_bytes(n_robots: int, dims: int, overhead_bytes: int) -> int:
    """A broadcast's frame on a shared channel [bytes]: the estimate message as it is on the wire and the
    channel's PHY/MAC overhead."""
    return estimate_layout(n_robots, dims).size + overhead_bytes


@lru_cache(maxsize=None)
def estimate_layout(n_robots: int, dims: int, stamped: bool = False) -> Layout:
    """A broadcast estimate; ``stamped``: with its send time ``t`` [s since the epoch] (realtime mode)."""
    return Layout("estimate", {"xhat": (n_robots, dims)}, [("t", "float")] if stamped else ())
