"""Vectorised CDR (XCDR1, little endian) decoding of flat message layouts with numpy.

A message type is *flat* when, after recursively expanding nested messages, it only
holds primitives, fixed-size arrays of primitives, strings and sequences of primitives
or strings (no arrays or sequences of messages). Its CDR body is then a fixed sequence
of items whose positions depend only on the string lengths and sequence counts, so the
positions can be computed for all messages at once: every item is aligned to its size
(4 for a string length or a sequence count), relative to the start of the body after
the 4-byte encapsulation header; a string is ``u32 length (including NUL) + bytes``, a
sequence ``u32 count`` then its elements (aligned to their size when there are any).
A sequence decodes in bulk when it has the same count in every message (a
``sensor_msgs/JointState`` with the same joints: an n x count array); otherwise, and
whenever the computed end of a message is not its length, the caller falls back to
deserializing message by message.

Example, geometry_msgs/msg/Vector3Stamped with frame_id 'map':
``00 01 00 00 | sec i32 | nanosec u32 | len=4 u32 | 'map\\0' | x f64 | y f64 | z f64``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

PRIMITIVES: dict[str, str] = {
    'bool': '?',
    'byte': 'u1',
    'char': 'u1',
    'int8': 'i1',
    'uint8': 'u1',
    'int16': '<i2',
    'uint16': '<u2',
    'int32': '<i4',
    'uint32': '<u4',
    'int64': '<i8',
    'uint64': '<u8',
    'float32': '<f4',
    'float64': '<f8',
}

TIME_TYPES = ('builtin_interfaces/msg/Time', 'builtin_interfaces/msg/Duration')


@dataclass(frozen=True)
class Item:
    """One leaf of a flat layout."""

    path: str
    dtype: str  # numpy dtype string, or 'string'
    count: int  # 0: scalar, n: fixed array of n
    seq: bool = False  # a sequence (count read from each message)

    @property
    def align(self) -> int:
        return 4 if self.dtype == 'string' else np.dtype(self.dtype).itemsize

    @property
    def nbytes(self) -> int:
        return np.dtype(self.dtype).itemsize * max(self.count, 1)


@dataclass(frozen=True)
class Layout:
    items: tuple[Item, ...]
    #: paths of builtin_interfaces/Time (or Duration) sub-messages, in field order.
    time_paths: tuple[str, ...]
    #: all leaf paths (also for non-flat types, for field-name resolution).
    flat: bool


def _walk(
    store: Typestore, msgtype: str, prefix: str, items: list[Item], times: list[str]
) -> bool:
    """Append leaves of msgtype; return False if the type is not flat."""
    from rosbags.interfaces import Nodetype

    flat = True
    _, fields = store.fielddefs[msgtype]
    if not fields:
        return False  # empty structs carry a dummy byte; not worth special-casing
    for name, desc in fields:
        path = f'{prefix}{name}'
        kind, rest = cast('tuple[int, Any]', desc)
        if kind == Nodetype.NAME:
            sub = str(rest)
            if sub in TIME_TYPES:
                times.append(path)
            flat = _walk(store, sub, f'{path}.', items, times) and flat
        elif kind == Nodetype.BASE:
            base = rest[0]
            if base == 'string':
                items.append(Item(path, 'string', 0))
            elif base in PRIMITIVES:
                items.append(Item(path, PRIMITIVES[base], 0))
            else:
                flat = False
                items.append(Item(path, 'object', 0))
        elif kind == Nodetype.ARRAY:
            (subkind, subrest), count = rest
            if subkind == Nodetype.BASE and subrest[0] in PRIMITIVES:
                items.append(Item(path, PRIMITIVES[subrest[0]], int(count)))
            else:
                flat = False
                items.append(Item(path, 'object', 0))
        elif kind == Nodetype.SEQUENCE:
            (subkind, subrest), _bound = rest
            if subkind == Nodetype.BASE and subrest[0] in PRIMITIVES:
                items.append(Item(path, PRIMITIVES[subrest[0]], 0, seq=True))
            elif subkind == Nodetype.BASE and subrest[0] == 'string':
                items.append(Item(path, 'string', 0, seq=True))
            else:
                flat = False
                items.append(Item(path, 'object', 0))
        else:
            flat = False
            items.append(Item(path, 'object', 0))
    return flat


def layout_of(store: Typestore, msgtype: str) -> Layout:
    items: list[Item] = []
    times: list[str] = []
    flat = _walk(store, msgtype, '', items, times)
    return Layout(tuple(items), tuple(times), flat)


def gather(
    blob: npt.NDArray[np.uint8], pos: npt.NDArray[np.int64], item: Item
) -> npt.NDArray[Any]:
    """Read ``item`` at absolute byte positions ``pos`` (one per message)."""
    nbytes = item.nbytes
    raw = blob[pos[:, None] + np.arange(nbytes, dtype=np.int64)]
    out = np.ascontiguousarray(raw).view(np.dtype(item.dtype))
    if item.count:
        return out.reshape(len(pos), item.count)
    return out.reshape(len(pos))


def decode(
    blob: npt.NDArray[np.uint8],
    data_start: npt.NDArray[np.int64],
    data_len: npt.NDArray[np.int64],
    layout: Layout,
    wanted: set[str],
) -> dict[str, npt.NDArray[Any]] | None:
    """Decode the wanted leaf paths of all messages; None if the fast path cannot be used.

    ``data_start``/``data_len`` locate each message's CDR bytes (incl. encapsulation
    header) in ``blob``.
    """
    n = len(data_start)
    if not layout.flat:
        return None
    if n == 0:
        return {
            it.path: np.zeros((0, it.count) if it.count else 0, dtype=object
                              if it.dtype == 'string' else np.dtype(it.dtype))
            for it in layout.items if it.path in wanted
        }
    if int(data_len.min()) < 4:
        return None
    # Encapsulation: 0x00 0x01 = CDR little endian (plain CDR / XCDR1).
    if not (np.all(blob[data_start] == 0) and np.all(blob[data_start + 1] == 1)):
        return None
    origin = data_start + 4
    end = data_start + data_len
    cursor = np.zeros(n, dtype=np.int64)
    out: dict[str, npt.NDArray[Any]] = {}
    any_seq = False
    for item in layout.items:
        if item.seq:
            any_seq = True
            cursor = (cursor + 3) & ~3
            if np.any(origin + cursor + 4 > end):
                return None
            counts = gather(blob, origin + cursor, _U32)
            count = int(counts[0])
            if not np.all(counts == count):
                return None  # not the same count everywhere: message by message
            cursor = cursor + 4
            if item.dtype == 'string':
                cols = []
                for _ in range(count):
                    after, col = _string(blob, origin, cursor, end, item.path in wanted)
                    if after is None:
                        return None
                    cursor = after
                    cols.append(col)
                if item.path in wanted:
                    out[item.path] = (np.stack(cols, axis=1) if cols else np.zeros((n, 0), dtype=object))
            elif count:
                elem = Item(item.path, item.dtype, count)
                a = elem.align
                cursor = (cursor + (a - 1)) & ~(a - 1)
                if np.any(origin + cursor + elem.nbytes > end):
                    return None
                if item.path in wanted:
                    out[item.path] = gather(blob, origin + cursor, elem)
                cursor = cursor + elem.nbytes
            elif item.path in wanted:
                out[item.path] = np.zeros((n, 0), dtype=np.dtype(item.dtype))
            continue
        a = item.align
        cursor = (cursor + (a - 1)) & ~(a - 1)
        if item.dtype == 'string':
            after, col = _string(blob, origin, cursor, end, item.path in wanted)
            if after is None:
                return None
            cursor = after
            if item.path in wanted:
                out[item.path] = col
        else:
            if item.path in wanted:
                if np.any(origin + cursor + item.nbytes > end):
                    return None
                out[item.path] = gather(blob, origin + cursor, item)
            cursor = cursor + item.nbytes
    if np.any(origin + cursor > end):
        return None
    if any_seq and np.any(end - (origin + cursor) >= 4):  # more than padding left: another convention
        return None
    return out


_U32 = Item('', '<u4', 0)


def _string(
    blob: npt.NDArray[np.uint8], origin: npt.NDArray[np.int64], cursor: npt.NDArray[np.int64],
    end: npt.NDArray[np.int64], want: bool,
) -> tuple[npt.NDArray[np.int64] | None, npt.NDArray[Any]]:
    """One string per message at ``cursor``: (cursor after it or None if out of bounds, the strings)."""
    cursor = (cursor + 3) & ~3
    if np.any(origin + cursor + 4 > end):
        return None, np.zeros(0, dtype=object)
    length = gather(blob, origin + cursor, _U32).astype(np.int64)
    if np.any(origin + cursor + 4 + length > end):
        return None, np.zeros(0, dtype=object)
    col = np.zeros(0, dtype=object)
    if want:
        starts = origin + cursor + 4
        col = np.array(
            [
                blob[s:s + max(ln - 1, 0)].tobytes().decode('utf-8', 'replace')
                for s, ln in zip(starts.tolist(), length.tolist(), strict=True)
            ],
            dtype=object,
        )
    return cursor + 4 + length, col
