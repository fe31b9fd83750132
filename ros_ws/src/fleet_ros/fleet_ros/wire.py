"""The fleet's stamped messages as serialized CDR, without rclpy message objects on the way.

Why by hand: rclpy converts every message it publishes from a Python object
to a C struct and then to CDR, and every message it delivers back the other
way; for the fleet's small fixed messages that conversion costs about half
as much again as DDS itself (measured: 31 us of CPU per publish and 29 us
per delivery with objects, 20 and 19 us with bytes, ``benchmarks/bench_wire.py``). rclpy publishes
``bytes`` as they are (``Publisher.publish``) and hands them over as they
came (``create_subscription(raw=True)``); what it lacks is the thin layer
that writes and reads the stamp and the three values in those bytes, which
is this module.

No CDR rule is written here: :class:`StampedWire` asks rclpy to serialize
one template message (the node's frame_id, marker values), finds where the
stamp and the values sit in it and zeroes the bytes that carry nothing
(rclpy leaves alignment padding uninitialised, which would make two
processes write different bytes for the same message). Encoding is then one ``struct.pack`` of
the template's constant bytes and the new stamp and values, which gives the
bytes rclpy would have produced (:mod:`tests.test_wire` compares them).
Decoding reads the stamp and values at the template's offsets and takes
them only when encoding them again gives the very bytes received (same
length, frame_id, padding and every other field), which holds for every
message of the fleet's own nodes; anything else (another frame_id,
another DDS vendor's padding or byte order, a user's ``ros2 topic pub``) is
deserialized by rclpy and read through the layout table, so every valid
message is read right and a malformed one is a :class:`MessageError`.

One message of the fleet goes out every tick with strings in it: a
controller's ``input_stamps`` (a diagnostic_msgs/DiagnosticArray of one
status, the stamps as decimal strings). Its strings change length, so no
template of fixed offsets fits; :class:`StatusWire` writes it by the few
CDR rules such a message needs (a string is its uint32 length with the
NUL, the bytes and the NUL, the length 4-aligned; a sequence its uint32
count; alignment counted from the end of the encapsulation header, padding
zero), which costs a tenth of building the message object and having rclpy
convert and serialize it (the largest single cost of a free-running
controller's tick, measured). The bytes are rclpy's but for the padding,
which rclpy leaves uninitialised (:mod:`tests.test_wire` compares them).
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import struct
import sys
from collections.abc import Callable, Iterator, Sequence
from operator import attrgetter
from typing import Any

from rclpy.serialization import deserialize_message, serialize_message

from fleet_core.layouts import FOLLOWER_QUANTITIES, LAYOUTS

from .stamps import WORLD_FRAME, MessageError, time_ns_of, type_name

#: Marker values written into the template: patterns that no constant byte run of a small message repeats.
_SEC_MARK = 0x3C5A_1E2D
_NSEC_MARK = 0x2B4E_6F17  # < 10^9, as nanosec must be
_VALUE_MARKS = (1.2345678912345678e-300, -9.876543219876543e+299, 3.1415926535897932e+123)


def _deserializes(blob: bytes, msg_type: Any) -> bool:
    try:
        deserialize_message(blob, msg_type)
    except Exception:  # noqa: BLE001 - Fast CDR: not enough bytes
        return False
    return True


def _zero_padding(blob: bytes, msg_type: Any, variable: list[tuple[int, int]]) -> bytes:
    """``blob`` with every byte that carries nothing set to zero.

    rclpy's serializer leaves alignment padding uninitialised, so two processes
    would serialize the same message to different bytes. A byte carries nothing
    when zeroing it leaves the deserialized message equal; found by trying,
    once per wire, so no CDR alignment rule is needed here.
    """
    reference = deserialize_message(blob, msg_type)
    out = bytearray(blob)
    with _quiet_stderr():  # a zeroed count makes the C typesupport print its complaint
        for p in range(len(blob)):
            if any(a <= p < b for a, b in variable) or not out[p]:
                continue
            probe = bytearray(out)
            probe[p] = 0
            try:
                same = deserialize_message(bytes(probe), msg_type) == reference
            except Exception:  # noqa: BLE001 - a length or count byte: it carries something
                same = False
            if same:
                out[p] = 0
    return bytes(out)


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """File descriptor 2 to /dev/null for a moment (messages printed by C code, not Python)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _offset(blob: bytes, pattern: bytes, what: str) -> int:
    at = blob.find(pattern)
    if at < 0 or blob.find(pattern, at + 1) >= 0:  # pragma: no cover - a marker must be unique
        raise TypeError(f"cannot locate {what} in the serialized template")
    return at


class StampedWire:
    """Serialized CDR of one message type with a fixed frame: a stamp [ns] and ``n`` float64 values.

    Immutable once built, so one wire per (type, frame) serves a whole process
    (the factories below cache them).

    ``fill(msg, values)`` writes the values into a message object (the layout
    table's fields, or a JointState's ``position``); ``read(msg)`` reads them
    back, for the slow path. ``stamp_path`` is where the builtin_interfaces/Time
    sits (``header.stamp``; ``clock`` for rosgraph_msgs/Clock).
    """

    def __init__(self, msg_type: Any, n: int, fill: Callable[[Any, Sequence[float]], None],
                 read: Callable[[Any], tuple[float, ...]], *, frame: str | None = None,
                 stamp_path: str = "header.stamp", prepare: Callable[[Any], None] | None = None) -> None:
        self.msg_type = msg_type
        self.n = n
        self._read = read
        self._stamp = attrgetter(stamp_path)
        template = msg_type()
        if frame is not None:
            template.header.frame_id = frame
        if prepare is not None:
            prepare(template)
        stamp = self._stamp(template)
        stamp.sec, stamp.nanosec = _SEC_MARK, _NSEC_MARK
        fill(template, _VALUE_MARKS[:n])
        blob = bytes(serialize_message(template))
        # rclpy's serializer may report its size estimate, longer than the message (JointState: 8 bytes of
        # slack): the message ends where the shortest prefix that still deserializes ends
        with _quiet_stderr():
            while len(blob) > 4 and _deserializes(blob[:-1], msg_type):
                blob = blob[:-1]
        # (offset, struct code) of every variable field, in byte order
        fields = [(_offset(blob, struct.pack("<i", _SEC_MARK), "the stamp's sec"), "i"),
                  (_offset(blob, struct.pack("<I", _NSEC_MARK), "the stamp's nanosec"), "I")]
        fields += [(_offset(blob, struct.pack("<d", m), f"value {i}"), "d") for i, m in enumerate(_VALUE_MARKS[:n])]
        blob = _zero_padding(blob, msg_type, [(at, at + struct.calcsize(code)) for at, code in fields])
        order = sorted(range(len(fields)), key=lambda j: fields[j][0])
        if order[:2] != [0, 1]:  # pragma: no cover - every stamped type of the fleet starts with its stamp
            raise TypeError(f"{type_name(msg_type)}: the stamp is not the first variable field")
        # encode: constant runs as "Ns" arguments between the variable fields
        fmt, consts, pos = ["<"], [], 0
        for j in order:
            at, code = fields[j]
            fmt.append(f"{at - pos}s{code}")
            consts.append(blob[pos:at])
            pos = at + struct.calcsize(code)
        fmt.append(f"{len(blob) - pos}s")
        consts.append(blob[pos:])
        self._pack = struct.Struct("".join(fmt)).pack
        self._consts = consts
        #: value index of each variable field after the stamp, in byte order
        self._value_order = [j - 2 for j in order[2:]]
        # decode: one unpack from the stamp on, the constant runs skipped; they are compared instead
        self._start = fields[0][0]
        dfmt, pos = ["<"], self._start
        for j in order:
            at, code = fields[j]
            dfmt.append(f"{at - pos}x{code}")
            pos = at + struct.calcsize(code)
        self._unpack = struct.Struct("".join(dfmt)).unpack_from
        self._length = len(blob)
        self._inverse = [self._value_order.index(i) for i in range(n)]
        if n == 3:  # the fleet's vectors, every tick: one call with the arguments in place (no list built)
            self.encode = self._encoder3()  # type: ignore[method-assign,assignment]

    def encode(self, ns: int, values: Sequence[float]) -> bytes:
        """The CDR of the message stamped ``ns`` nanoseconds carrying ``values``."""
        sec, nsec = divmod(ns, 1_000_000_000)
        c = self._consts
        args: list[Any] = [c[0], sec, c[1], nsec]
        for j, i in enumerate(self._value_order):
            args += [c[j + 2], values[i]]
        args.append(c[-1])
        return self._pack(*args)

    def _encoder3(self) -> Callable[[int, Sequence[float]], bytes]:
        """:meth:`encode` of three values, the same bytes."""
        pack = self._pack
        c0, c1, c2, c3, c4, c5 = self._consts
        i0, i1, i2 = self._value_order

        def encode(ns: int, values: Sequence[float]) -> bytes:
            sec, nsec = divmod(ns, 1_000_000_000)
            return pack(c0, sec, c1, nsec, c2, values[i0], c3, values[i1], c4, values[i2], c5)

        return encode

    def decode(self, data: bytes, what: str) -> tuple[int, tuple[float, ...]]:
        """(stamp [ns], values) of a serialized message; MessageError when it is malformed or non-finite."""
        values: tuple[float, ...] | None = None
        if len(data) == self._length:
            got = self._unpack(data, self._start)
            ns = got[0] * 1_000_000_000 + got[1]
            vals = got[2:]
            values = tuple(vals[k] for k in self._inverse)
            # the fast path holds only for the template's layout: every other byte must be the template's
            if self.encode(ns, values) != data:
                values = None
        if values is None:
            try:
                msg = deserialize_message(data, self.msg_type)
            except Exception as exc:  # noqa: BLE001 - rclpy raises bare RuntimeError/TypeError on bad CDR
                raise MessageError(f"{what}: not a {type_name(self.msg_type)}: {exc}") from exc
            ns = time_ns_of(self._stamp(msg))
            values = self._read(msg)
            if len(values) != self.n:
                raise MessageError(f"{what}: expected {self.n} values, got {len(values)}")
        for v in values:
            if not math.isfinite(v):
                raise MessageError(f"{what}: non-finite value {values}")
        return ns, values


_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_PADS = (b"", b"\0", b"\0\0", b"\0\0\0")
#: CDR encapsulation header: plain CDR, little endian (what rclpy's serializer writes)
_CDR_LE = b"\0\1\0\0"


def _cdr_string(parts: list[bytes], pos: int, text: bytes) -> int:
    """Append the CDR of a string (``text`` without its NUL) at body offset ``pos``; the offset after it."""
    pad = -pos & 3
    parts.append(_PADS[pad] + _U32.pack(len(text) + 1) + text + b"\0")
    return pos + pad + 5 + len(text)


def _cdr_string_bytes(text: bytes, phase: int) -> bytes:
    """The CDR of a string (``text`` without its NUL) starting at a body offset that is ``phase`` mod 4."""
    parts: list[bytes] = []
    _cdr_string(parts, phase, text)
    return parts[0]


class StatusWire:
    """Serialized CDR of a diagnostic_msgs/DiagnosticArray holding one status whose frame_id, name,
    hardware_id and keys are fixed (a controller's ``input_stamps``): ``encode(ns, level, message, values)``
    (module docstring)."""

    def __init__(self, name: str, hardware_id: str, keys: Sequence[str], *, frame: str = "") -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.msg_type = DiagnosticArray
        self._keys = [k.encode() for k in keys]
        parts: list[bytes] = []
        # after the stamp (8 bytes): frame_id, the status count (1), then the status's level byte
        pos = _cdr_string(parts, 8, frame.encode())
        parts.append(_PADS[-pos & 3] + _U32.pack(1))
        self._head = b"".join(parts)
        self._after_head = pos + (-pos & 3) + 4
        self._name = name.encode()
        self._hardware_id = hardware_id.encode()
        # each key's CDR at each of the four body offsets mod 4 a string can start at (the keys are fixed, the
        # values before them are not): one lookup per key in encode instead of building it every tick
        self._key_cdr = [[_cdr_string_bytes(k, phase) for phase in range(4)] for k in self._keys]

    def encode(self, ns: int, level: bytes, message: str, values: Sequence[bytes]) -> bytes:
        """The CDR of the array stamped ``ns``, its status at ``level`` (one byte, DiagnosticStatus.OK ...)
        with ``message`` and one value per key (bytes, in the order of the keys)."""
        if len(values) != len(self._keys):
            raise ValueError(f"{len(self._keys)} values expected, got {len(values)}")
        parts = [_CDR_LE, _STAMP.pack(*divmod(ns, 1_000_000_000)), self._head, level]
        pos = self._after_head + 1
        pos = _cdr_string(parts, pos, self._name)
        pos = _cdr_string(parts, pos, message.encode())
        pos = _cdr_string(parts, pos, self._hardware_id)
        pad = -pos & 3
        parts.append(_PADS[pad] + _U32.pack(len(values)))
        pos += pad + 4
        append, pack = parts.append, _U32.pack
        for key, value in zip(self._key_cdr, values):
            cdr = key[pos & 3]
            append(cdr)
            pos += len(cdr)
            cdr = _PADS[-pos & 3] + pack(len(value) + 1) + value + b"\0"  # _cdr_string, inlined
            append(cdr)
            pos += len(cdr)
        return b"".join(parts)


@functools.lru_cache(maxsize=None)
def layout_wire(msg_type: Any, frame: str = WORLD_FRAME) -> StampedWire:
    """The wire of a 3-vector message type of the layout table (fleet_core.layouts), frame_id ``frame``."""
    layout = LAYOUTS.get(type_name(msg_type))
    if layout is None:  # pragma: no cover - programming error
        raise TypeError(f"unsupported message type {msg_type}")
    getter = attrgetter(*layout.fields)
    paths = [path.rpartition(".") for path in layout.fields]  # e.g. twist.linear.x -> (twist.linear, x)

    def fill(msg: Any, values: Sequence[float]) -> None:
        for (parent, _, leaf), v in zip(paths, values):
            setattr(attrgetter(parent)(msg), leaf, v)

    return StampedWire(msg_type, 3, fill, getter, frame=frame)


@functools.lru_cache(maxsize=None)
def named_wire(leaf: str) -> StampedWire:
    """The wire of a named quantity of the layout table (a JointState: name = the names, position = the values)."""
    from sensor_msgs.msg import JointState

    quantity = FOLLOWER_QUANTITIES[leaf]
    if not quantity.named:  # pragma: no cover - programming error
        raise TypeError(f"{leaf} is not a named quantity")
    names = list(quantity.values)

    def prepare(msg: Any) -> None:
        msg.name = names

    def fill(msg: Any, values: Sequence[float]) -> None:
        msg.position = [float(v) for v in values]

    def read(msg: Any) -> tuple[float, ...]:
        if list(msg.name) != names:
            raise MessageError(f"{leaf}: names {list(msg.name)}, expected {names}")
        return tuple(msg.position)

    return StampedWire(JointState, len(names), fill, read, prepare=prepare)


@functools.lru_cache(maxsize=None)
def clock_wire() -> StampedWire:
    """The wire of rosgraph_msgs/Clock (a stamp, no values)."""
    from rosgraph_msgs.msg import Clock

    return StampedWire(Clock, 0, lambda msg, values: None, lambda msg: (), stamp_path="clock")
