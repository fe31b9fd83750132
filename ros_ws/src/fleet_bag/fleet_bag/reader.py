"""Fast reader for rosbag2 MCAP bags (directories or single .mcap files).

The MCAP file is read into memory once and scanned record by record (no reliance on the
summary section, so files of killed recorders read the same way as finished ones).
Chunk message indexes give each message's position without touching it; where they are
missing (unindexed or last, possibly cut, chunk) the chunk is walked record by record.
Bulk access (:meth:`Bag.read_arrays`) decodes fixed-layout CDR with numpy gathers.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from . import _cdr
from . import _mcap as m
from .errors import BagContentError, BagCorruptError, BagError, BagNotFoundError
from .qos import QosSpec, qos_list_from_yaml, safe_load_yaml
from .typesupport import jazzy_typestore
from .writer import ROSBAG2_METADATA_NAME, RUN_METADATA_NAME

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ['Bag', 'McapFileInfo', 'TopicInfo', 'open_bag']

_CHUNK_HEAD = struct.Struct('<QQQI')
_I64 = np.int64


@dataclass(frozen=True)
class TopicInfo:
    """What the bag holds for one topic."""

    name: str
    msgtype: str
    count: int
    offered_qos: tuple[QosSpec, ...]
    type_hash: str
    serialization_format: str
    msgdef: str


@dataclass(frozen=True)
class McapFileInfo:
    """Scan result of one MCAP file."""

    path: Path
    size: int
    #: True if the file ends before its footer (killed writer) or holds a damaged record.
    truncated: bool
    #: Byte offset just past the last complete, valid record that was used.
    valid_bytes: int
    #: Why reading stopped early ('' if the file is complete).
    reason: str
    profile: str
    library: str
    chunk_count: int


@dataclass
class _Channel:
    id: int
    topic: str
    schema_id: int
    encoding: str
    metadata: dict[str, str]
    times: list[npt.NDArray[np.uint64]] = field(default_factory=list)
    offsets: list[npt.NDArray[np.int64]] = field(default_factory=list)


@dataclass
class _Chunk:
    base: int  # absolute position of the records in the blob
    size: int
    indexes: list[tuple[int, npt.NDArray[np.uint64]]] = field(default_factory=list)
    indexes_complete: bool = False


class _McapFile:
    """One scanned MCAP file: records, per-channel message positions, blob."""

    def __init__(self, path: Path, *, validate_crcs: bool) -> None:
        self.path = path
        try:
            data = path.read_bytes()
        except FileNotFoundError as exc:
            raise BagNotFoundError(path, 'MCAP file does not exist') from exc
        except OSError as exc:
            raise BagCorruptError(path, f'cannot read file: {exc}') from exc
        self.data = data
        self.validate_crcs = validate_crcs
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, _Channel] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.attachments: dict[str, bytes] = {}
        self.extra: list[bytes] = []  # decompressed chunks, appended after data in the blob
        self.extra_size = 0
        self.profile = ''
        self.library = ''
        self.nchunks = 0
        try:
            self._scan()
        except BagError:
            raise
        except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
            raise BagCorruptError(path, f'malformed MCAP record: {exc}') from exc
        if self.extra:
            whole = b''.join([data, *self.extra])
        else:
            whole = data
        #: file bytes followed by decompressed chunks; message positions index into it.
        self.buffer = memoryview(whole)
        self.blob: npt.NDArray[np.uint8] = np.frombuffer(whole, dtype=np.uint8)
        self.times: dict[int, npt.NDArray[np.int64]] = {}
        self.offsets: dict[int, npt.NDArray[np.int64]] = {}
        for cid, ch in self.channels.items():
            if ch.times:
                t = np.concatenate(ch.times).astype(np.int64)
                o = np.concatenate(ch.offsets)
                order = np.lexsort((o, t))
                self.times[cid], self.offsets[cid] = t[order], o[order]
            else:
                self.times[cid] = np.zeros(0, dtype=_I64)
                self.offsets[cid] = np.zeros(0, dtype=_I64)
            ch.times.clear()
            ch.offsets.clear()
        self._check_offsets()

    # -------------------------------------------------------------- scanning
    def _stop(self, pos: int, reason: str) -> None:
        self.truncated = True
        self.valid_bytes = pos
        self.reason = reason

    def _scan(self) -> None:
        data = self.data
        n = len(data)
        if n < len(m.MAGIC) or data[: len(m.MAGIC)] != m.MAGIC:
            if n == 0:
                raise BagCorruptError(self.path, 'file is empty, not an MCAP file')
            raise BagCorruptError(self.path, 'not an MCAP file (bad magic bytes)')
        self.truncated = False
        self.reason = ''
        self.valid_bytes = n
        pos = len(m.MAGIC)
        chunk: _Chunk | None = None
        first = True
        unpack_rec = m.REC_HEADER.unpack_from
        while True:
            if pos + 9 > n:
                self._stop(pos, f'file ends inside a record header at byte {pos} (no footer)')
                break
            op, length = unpack_rec(data, pos)
            body = pos + 9
            end = body + length
            if first:
                if op != m.OP_HEADER or end > n:
                    raise BagCorruptError(self.path, 'MCAP header record missing or broken')
                first = False
            if end > n:
                self._stop(
                    pos, f'file ends inside a record (opcode 0x{op:02x}) starting at byte {pos}'
                )
                break
            if op != m.OP_MESSAGE_INDEX and chunk is not None:
                chunk.indexes_complete = True
                self._add_chunk(chunk)
                chunk = None
            if op == m.OP_MESSAGE_INDEX:
                if chunk is not None:
                    (cid,) = m.U16.unpack_from(data, body)
                    (alen,) = m.U32.unpack_from(data, body + 2)
                    if alen % 16 or body + 6 + alen > end:
                        self._stop(pos, f'malformed message index at byte {pos}')
                        break
                    arr = np.frombuffer(data, dtype='<u8', count=alen // 8, offset=body + 6)
                    chunk.indexes.append((cid, arr))
            elif op == m.OP_CHUNK:
                new = self._read_chunk(body, end, pos)
                if new is None:
                    break
                chunk = new
            elif op == m.OP_HEADER:
                self.profile, p = _str(data, body)
                self.library, _ = _str(data, p)
            elif op == m.OP_SCHEMA:
                self._schema(data, body)
            elif op == m.OP_CHANNEL:
                self._channel(data, body)
            elif op == m.OP_MESSAGE:  # unchunked message
                cid, _, log_time, _ = struct.unpack_from('<HIQQ', data, body)
                ch = self.channels.get(cid)
                if ch is not None:
                    ch.times.append(np.array([log_time], dtype=np.uint64))
                    ch.offsets.append(np.array([pos], dtype=_I64))
            elif op == m.OP_METADATA:
                name, p = _str(data, body)
                self.metadata.append((name, _map(data, p)))
            elif op == m.OP_ATTACHMENT:
                if not self._attachment(data, body, end):
                    self._stop(pos, f'attachment CRC mismatch at byte {pos}')
                    break
            elif op == m.OP_DATA_END:
                if self._footer_ok():
                    self.valid_bytes = n
                else:
                    self.valid_bytes = end
                    self.truncated = True
                    self.reason = 'summary section or footer missing or damaged'
                break
            elif op == m.OP_FOOTER:
                self.valid_bytes = end
                if data[end:end + len(m.MAGIC)] != m.MAGIC:
                    self.truncated = True
                    self.reason = 'closing magic bytes missing'
                break
            pos = end
        if chunk is not None:  # last chunk, its message indexes may be cut short
            chunk.indexes_complete = False
            self._add_chunk(chunk)

    def _footer_ok(self) -> bool:
        data = self.data
        n = len(data)
        fpos = n - len(m.MAGIC) - 29
        if fpos < 0 or data[n - len(m.MAGIC):] != m.MAGIC:
            return False
        op, length = m.REC_HEADER.unpack_from(data, fpos)
        return bool(op == m.OP_FOOTER and length == 20)

    def _read_chunk(self, body: int, end: int, pos: int) -> _Chunk | None:
        data = self.data
        _, _, usize, crc = _CHUNK_HEAD.unpack_from(data, body)
        compression, p = _str(data, body + 28)
        (csize,) = m.U64.unpack_from(data, p)
        rec_start = p + 8
        if rec_start + csize > end:
            self._stop(pos, f'chunk at byte {pos} has an inconsistent length')
            return None
        if compression == '':
            if csize != usize:
                self._stop(pos, f'chunk at byte {pos} has inconsistent sizes')
                return None
            base = rec_start
            raw: bytes | memoryview = memoryview(data)[rec_start:rec_start + usize]
        else:
            comp = memoryview(data)[rec_start:rec_start + csize]
            try:
                out = _decompress(compression, bytes(comp), usize)
            except Exception as exc:  # noqa: BLE001 - any codec failure means damage
                self._stop(pos, f'chunk at byte {pos} does not decompress ({compression}): {exc}')
                return None
            if len(out) != usize:
                self._stop(pos, f'chunk at byte {pos} decompresses to a wrong size')
                return None
            base = len(data) + self.extra_size
            self.extra.append(out)
            self.extra_size += len(out)
            raw = out
        if self.validate_crcs and crc and zlib.crc32(raw) != crc:
            self._stop(pos, f'chunk at byte {pos} fails its CRC check')
            if compression:
                self.extra.pop()
                self.extra_size -= usize
            return None
        self.nchunks += 1
        return _Chunk(base, usize)

    def _chunk_bytes(self, chunk: _Chunk) -> memoryview:
        if chunk.base < len(self.data):
            return memoryview(self.data)[chunk.base:chunk.base + chunk.size]
        start = chunk.base - len(self.data)
        acc = 0
        for part in self.extra:
            if acc == start:
                return memoryview(part)
            acc += len(part)
        raise AssertionError('chunk not found')

    def _add_chunk(self, chunk: _Chunk) -> None:
        """Register the messages of a chunk, from its indexes or by walking it."""
        if chunk.indexes_complete and chunk.indexes:
            limit = chunk.size - m.MSG_HEADER.size
            staged: list[tuple[_Channel, npt.NDArray[np.uint64], npt.NDArray[np.uint64]]] = []
            for cid, arr in chunk.indexes:
                ch = self.channels.get(cid)
                offs = arr[1::2]
                # Unknown channel: it is defined inside this chunk (as libmcap/Jazzy
                # writes them) -> walk the chunk to pick up its schema/channel records.
                if ch is None or (len(offs) and int(offs.max()) > limit):
                    staged = []
                    break
                staged.append((ch, arr[0::2], offs))
            else:
                for ch, times, offs in staged:
                    ch.times.append(times)
                    ch.offsets.append(offs.astype(_I64) + chunk.base)
                return
        self._walk_chunk(chunk)

    def _walk_chunk(self, chunk: _Chunk) -> None:
        view = self._chunk_bytes(chunk)
        size = len(view)
        pos = 0
        found: dict[int, tuple[list[int], list[int]]] = {}
        unpack = m.MSG_HEADER.unpack_from
        while pos + 9 <= size:
            op, length = m.REC_HEADER.unpack_from(view, pos)
            end = pos + 9 + length
            if end > size:
                break
            if op == m.OP_MESSAGE and length >= m.MSG_FIXED:
                _, _, cid, _, log_time, _ = unpack(view, pos)
                lst = found.setdefault(cid, ([], []))
                lst[0].append(log_time)
                lst[1].append(pos + chunk.base)
            elif op == m.OP_SCHEMA:
                self._schema(view, pos + 9)
            elif op == m.OP_CHANNEL:
                self._channel(view, pos + 9)
            pos = end
        for cid, (times, offs) in found.items():
            ch = self.channels.get(cid)
            if ch is not None:
                ch.times.append(np.array(times, dtype=np.uint64))
                ch.offsets.append(np.array(offs, dtype=_I64))

    def _schema(self, data: bytes | memoryview, body: int) -> None:
        (sid,) = m.U16.unpack_from(data, body)
        name, p = _str(data, body + 2)
        enc, p = _str(data, p)
        (dlen,) = m.U32.unpack_from(data, p)
        self.schemas[sid] = (name, enc, bytes(data[p + 4:p + 4 + dlen]))

    def _channel(self, data: bytes | memoryview, body: int) -> None:
        cid, sid = struct.unpack_from('<HH', data, body)
        topic, p = _str(data, body + 4)
        enc, p = _str(data, p)
        if cid not in self.channels:
            self.channels[cid] = _Channel(cid, topic, sid, enc, _map(data, p))

    def _attachment(self, data: bytes, body: int, end: int) -> bool:
        name, p = _str(data, body + 16)
        _media, p = _str(data, p)
        (dlen,) = m.U64.unpack_from(data, p)
        payload = data[p + 8:p + 8 + dlen]
        (crc,) = m.U32.unpack_from(data, p + 8 + dlen)
        if self.validate_crcs and crc and zlib.crc32(data[body:p + 8 + dlen]) != crc:
            return False
        self.attachments[name] = payload
        return True

    def _check_offsets(self) -> None:
        blob = self.blob
        for cid, offs in self.offsets.items():
            if len(offs) and not np.all(blob[offs] == m.OP_MESSAGE):
                raise BagCorruptError(
                    self.path, f'message index of channel {cid} points at non-message records'
                )

    # -------------------------------------------------------------- access
    def info(self) -> McapFileInfo:
        return McapFileInfo(
            self.path, len(self.data), self.truncated, self.valid_bytes, self.reason,
            self.profile, self.library, self.nchunks,
        )

    def data_span(self, cid: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """(start, length) of each message's serialized data for channel ``cid``."""
        offs = self.offsets[cid]
        if not len(offs):
            return offs, offs
        idx = offs[:, None] + np.arange(1, 9, dtype=_I64)
        rec_len = np.ascontiguousarray(self.blob[idx]).view('<u8').reshape(-1).astype(_I64)
        return offs + m.MSG_HEADER.size, rec_len - m.MSG_FIXED

    def publish_times(self, cid: int) -> npt.NDArray[np.int64]:
        offs = self.offsets[cid]
        idx = offs[:, None] + np.arange(23, 31, dtype=_I64)
        return np.ascontiguousarray(self.blob[idx]).view('<u8').reshape(-1).astype(_I64)


def _str(data: bytes | memoryview, pos: int) -> tuple[str, int]:
    (ln,) = m.U32.unpack_from(data, pos)
    end = pos + 4 + ln
    if end > len(data):
        raise ValueError('string runs past its record')
    return bytes(data[pos + 4:end]).decode('utf-8'), end


def _map(data: bytes | memoryview, pos: int) -> dict[str, str]:
    (ln,) = m.U32.unpack_from(data, pos)
    p, end = pos + 4, pos + 4 + ln
    out: dict[str, str] = {}
    while p < end:
        k, p = _str(data, p)
        v, p = _str(data, p)
        out[k] = v
    return out


def _decompress(compression: str, data: bytes, usize: int) -> bytes:
    if compression == 'zstd':
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
    if compression == 'lz4':
        import lz4.frame  # type: ignore[import-untyped]

        out: bytes = lz4.frame.decompress(data)
        return out
    raise ValueError(f'unsupported compression {compression!r}')


# ====================================================================== public
class Bag:
    """An opened bag. Create with :func:`open_bag`."""

    def __init__(
        self,
        path: Path,
        files: Sequence[_McapFile],
        yaml_metadata: dict[str, Any] | None,
    ) -> None:
        self.path = path
        self._files = list(files)
        #: rosbag2 bag information (metadata.yaml, else the last ``rosbag2`` MCAP record).
        self.rosbag2_metadata: dict[str, Any] | None = yaml_metadata
        self._store: Typestore | None = None
        self._layouts: dict[str, _cdr.Layout] = {}
        # topic -> list of (file, channel id)
        self._chan: dict[str, list[tuple[_McapFile, int]]] = {}
        types: dict[str, tuple[str, str, str, str, tuple[QosSpec, ...]]] = {}
        for f in self._files:
            for cid, ch in f.channels.items():
                schema = f.schemas.get(ch.schema_id)
                if schema is None:
                    raise BagCorruptError(
                        f.path, f'channel {ch.topic!r} refers to missing schema {ch.schema_id}'
                    )
                self._chan.setdefault(ch.topic, []).append((f, cid))
                if ch.topic not in types:
                    try:
                        qos = qos_list_from_yaml(ch.metadata.get('offered_qos_profiles', ''))
                    except Exception as exc:
                        raise BagCorruptError(
                            f.path, f'unparsable offered_qos_profiles of {ch.topic!r}: {exc}'
                        ) from exc
                    types[ch.topic] = (
                        schema[0], ch.metadata.get('topic_type_hash', ''), ch.encoding,
                        schema[2].decode('utf-8', 'replace'), qos,
                    )
        yaml_topics = _yaml_topics(yaml_metadata)
        self.topics: dict[str, TopicInfo] = {}
        for topic, (msgtype, thash, enc, msgdef, qos) in types.items():
            ytopic = yaml_topics.get(topic, {})
            if not qos and ytopic.get('offered_qos_profiles'):
                qos = qos_list_from_yaml(ytopic['offered_qos_profiles'])
            self.topics[topic] = TopicInfo(
                topic, msgtype,
                sum(len(f.times[cid]) for f, cid in self._chan[topic]),
                qos, thash or str(ytopic.get('type_description_hash', '')), enc, msgdef,
            )
        self.metadata: dict[str, str] = {}
        custom = (yaml_metadata or {}).get('custom_data') or {}
        if isinstance(custom, Mapping):
            self.metadata.update({str(k): str(v) for k, v in custom.items()})
        for f in self._files:
            for name, rec in f.metadata:
                if name == RUN_METADATA_NAME:
                    self.metadata.update(rec)
        self.attachments: dict[str, bytes] = {}
        for f in self._files:
            self.attachments.update(f.attachments)

    # -------------------------------------------------------------- properties
    @property
    def files(self) -> list[McapFileInfo]:
        return [f.info() for f in self._files]

    @property
    def truncated(self) -> bool:
        """True if any file of the bag ends early (killed recorder) or is damaged."""
        return any(f.truncated for f in self._files)

    @property
    def truncated_at(self) -> int | None:
        """Byte offset where the valid data of the first truncated file ends."""
        for f in self._files:
            if f.truncated:
                return f.valid_bytes
        return None

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def start_time_ns(self) -> int | None:
        times = [int(f.times[c][0]) for f in self._files for c in f.times if len(f.times[c])]
        return min(times) if times else None

    @property
    def end_time_ns(self) -> int | None:
        """Log time of the last message that could be read."""
        times = [int(f.times[c][-1]) for f in self._files for c in f.times if len(f.times[c])]
        return max(times) if times else None

    def __repr__(self) -> str:
        return (
            f'Bag({str(self.path)!r}, topics={len(self.topics)}, '
            f'messages={self.message_count}, truncated={self.truncated})'
        )

    # -------------------------------------------------------------- type support
    @property
    def typestore(self) -> Typestore:
        """Jazzy type store, extended by definitions embedded in the bag when needed."""
        if self._store is None:
            self._store = jazzy_typestore()
        return self._store

    def _ensure_type(self, topic: str) -> str:
        info = self.topics[topic]
        store = self.typestore
        if info.msgtype not in store.fielddefs:
            from rosbags.typesys import Stores, get_types_from_msg, get_typestore

            try:
                types = get_types_from_msg(info.msgdef, info.msgtype)
            except Exception as exc:
                raise BagContentError(
                    self.path, f'cannot parse embedded definition of {info.msgtype!r}: {exc}'
                ) from exc
            if self._store is jazzy_typestore():
                self._store = get_typestore(Stores.ROS2_JAZZY)  # private copy
            assert self._store is not None
            self._store.register(types)
        return info.msgtype

    def _topic(self, topic: str) -> TopicInfo:
        try:
            return self.topics[topic]
        except KeyError:
            known = ', '.join(sorted(self.topics)) or 'none'
            raise BagContentError(
                self.path, f'topic {topic!r} is not in the bag (topics: {known})'
            ) from None

    # -------------------------------------------------------------- iteration
    def _selection(
        self, topics: Iterable[str] | None
    ) -> tuple[list[tuple[str, _McapFile, int]], npt.NDArray[np.int64], npt.NDArray[np.int64],
               npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        names = list(self.topics) if topics is None else list(topics)
        for name in names:
            self._topic(name)
        sel: list[tuple[str, _McapFile, int]] = []
        times, offs, keys, fidx = [], [], [], []
        file_no = {id(f): i for i, f in enumerate(self._files)}
        for name in names:
            for f, cid in self._chan[name]:
                k = len(sel)
                sel.append((name, f, cid))
                times.append(f.times[cid])
                offs.append(f.offsets[cid])
                keys.append(np.full(len(f.times[cid]), k, dtype=_I64))
                fidx.append(np.full(len(f.times[cid]), file_no[id(f)], dtype=_I64))
        if not sel:
            z = np.zeros(0, dtype=_I64)
            return sel, z, z, z, z
        t, o, k_, fi = (np.concatenate(x) for x in (times, offs, keys, fidx))
        order = np.lexsort((o, fi, t))
        return sel, t[order], o[order], k_[order], fi[order]

    def raw_messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, bytes]]:
        """Yield ``(topic, log_time_ns, cdr_bytes)`` in log-time order."""
        sel, times, offs, keys, _ = self._selection(topics)
        unpack = m.MSG_HEADER.unpack_from
        blobs = [f.buffer for _, f, _ in sel]
        for t, o, k in zip(times.tolist(), offs.tolist(), keys.tolist(), strict=True):
            blob = blobs[k]
            length = unpack(blob, o)[1]
            yield sel[k][0], t, bytes(blob[o + m.MSG_HEADER.size:o + 9 + length])

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
        """Yield ``(topic, log_time_ns, message)`` in log-time order (rosbags objects)."""
        names = list(self.topics) if topics is None else list(topics)
        msgtypes = {name: self._ensure_type(name) for name in names if name in self.topics}
        store = self.typestore
        for topic, t, raw in self.raw_messages(names):
            try:
                msg = store.deserialize_cdr(raw, msgtypes[topic])
            except Exception as exc:
                raise BagCorruptError(
                    self.path, f'cannot deserialize message on {topic!r} at {t} ns: {exc}'
                ) from exc
            yield topic, t, msg

    # -------------------------------------------------------------- bulk
    def layout(self, topic: str) -> _cdr.Layout:
        msgtype = self._ensure_type(self._topic(topic).name)
        if msgtype not in self._layouts:
            self._layouts[msgtype] = _cdr.layout_of(self.typestore, msgtype)
        return self._layouts[msgtype]

    def fields(self, topic: str) -> list[str]:
        """Leaf field paths of a topic's type (usable in :meth:`read_arrays`)."""
        return [it.path for it in self.layout(topic).items]

    def read_arrays(
        self, topic: str, fields: Sequence[str]
    ) -> dict[str, npt.NDArray[Any]]:
        """Return one numpy array per requested field, messages in log-time order.

        Field names: a leaf path (``vector.x``, ``header.frame_id``) or a unique suffix
        of one (``x`` for Vector3Stamped, ``linear.x`` for TwistStamped); fixed arrays
        give 2-D arrays. Special names: ``stamp_ns`` (``header.stamp`` — or the first
        builtin_interfaces/Time field, e.g. Clock ``clock`` — as int64 ns),
        ``log_time_ns``, ``publish_time_ns``, and ``<time path>_ns`` for any Time field.

        Flat types (primitives, fixed arrays, strings) are decoded with vectorised numpy
        gathers; others fall back to deserializing every message with rosbags.
        """
        info = self._topic(topic)
        layout = self.layout(topic)
        leaf_paths = [it.path for it in layout.items]
        plan: dict[str, tuple[str, tuple[str, ...]]] = {}
        for name in fields:
            plan[name] = self._resolve(info, layout, leaf_paths, name)
        wanted = {p for kind, paths in plan.values() if kind in ('leaf', 'time') for p in paths}

        parts: dict[str, list[npt.NDArray[Any]]] = {name: [] for name in fields}
        for f, cid in self._chan[topic]:
            times = f.times[cid]
            decoded: Mapping[str, npt.NDArray[Any]] | None = None
            if wanted:
                start, length = f.data_span(cid)
                decoded = _cdr.decode(f.blob, start, length, layout, wanted)
                if decoded is None:
                    decoded = self._slow_decode(info, f, cid, start, length, wanted)
            for name, (kind, paths) in plan.items():
                if kind == 'log':
                    parts[name].append(times.copy())
                elif kind == 'pub':
                    parts[name].append(f.publish_times(cid))
                elif kind == 'time':
                    assert decoded is not None
                    sec = decoded[paths[0]].astype(np.int64)
                    nsec = decoded[paths[1]].astype(np.int64)
                    parts[name].append(sec * 1_000_000_000 + nsec)
                else:
                    assert decoded is not None
                    parts[name].append(decoded[paths[0]])
        out: dict[str, npt.NDArray[Any]] = {}
        multi = len(self._chan[topic]) > 1
        order: npt.NDArray[np.intp] | None = None
        if multi:
            order = np.argsort(
                np.concatenate([f.times[c] for f, c in self._chan[topic]]), kind='stable'
            )
        for name, arrs in parts.items():
            arr = np.concatenate(arrs) if multi else arrs[0]
            out[name] = arr[order] if order is not None else arr
        return out

    def _resolve(
        self, info: TopicInfo, layout: _cdr.Layout, leaf_paths: list[str], name: str
    ) -> tuple[str, tuple[str, ...]]:
        if name == 'log_time_ns':
            return 'log', ()
        if name == 'publish_time_ns':
            return 'pub', ()
        if name == 'stamp_ns' or name.endswith('_ns'):
            base = name[:-3]
            if name == 'stamp_ns':
                cands = [p for p in layout.time_paths if p == 'header.stamp'] or list(
                    layout.time_paths[:1]
                )
            else:
                cands = [p for p in layout.time_paths if p == base or p.endswith('.' + base)]
            if len(cands) >= 1 and (len(cands) == 1 or name == 'stamp_ns'):
                tp = cands[0]
                sec = f'{tp}.sec'
                nsec = f'{tp}.nanosec'
                if sec in leaf_paths and nsec in leaf_paths:
                    return 'time', (sec, nsec)
            if name == 'stamp_ns':
                raise BagContentError(
                    self.path, f'topic {info.name!r} ({info.msgtype}) has no time stamp field'
                )
        if name in leaf_paths:
            return 'leaf', (name,)
        matches = [p for p in leaf_paths if p.endswith('.' + name)]
        if len(matches) == 1:
            return 'leaf', (matches[0],)
        if not matches:
            raise BagContentError(
                self.path,
                f'field {name!r} not in {info.msgtype} (topic {info.name!r}); fields: '
                + ', '.join(leaf_paths),
            )
        raise BagContentError(
            self.path,
            f'field {name!r} is ambiguous in {info.msgtype} (topic {info.name!r}): '
            + ', '.join(matches),
        )

    def _slow_decode(
        self,
        info: TopicInfo,
        f: _McapFile,
        cid: int,
        start: npt.NDArray[np.int64],
        length: npt.NDArray[np.int64],
        wanted: set[str],
    ) -> dict[str, npt.NDArray[Any]]:
        store = self.typestore
        blob = f.buffer
        cols: dict[str, list[Any]] = {p: [] for p in wanted}
        for s, ln in zip(start.tolist(), length.tolist(), strict=True):
            try:
                msg = store.deserialize_cdr(bytes(blob[s:s + ln]), info.msgtype)
            except Exception as exc:
                raise BagCorruptError(
                    f.path, f'cannot deserialize message on {info.name!r}: {exc}'
                ) from exc
            for p in wanted:
                val: Any = msg
                for part in p.split('.'):
                    val = getattr(val, part)
                cols[p].append(val)
        out: dict[str, npt.NDArray[Any]] = {}
        for p, vals in cols.items():
            try:
                out[p] = np.asarray(vals)
            except ValueError:
                out[p] = np.asarray(vals, dtype=object)
        return out


def _yaml_topics(meta: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for entry in (meta or {}).get('topics_with_message_count') or []:
        if isinstance(entry, Mapping):
            tm = entry.get('topic_metadata')
            if isinstance(tm, Mapping) and 'name' in tm:
                out[str(tm['name'])] = dict(tm)
    return out


def _load_yaml_metadata(path: Path) -> dict[str, Any]:
    import yaml

    try:
        doc = safe_load_yaml(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise BagCorruptError(path, f'unreadable metadata.yaml: {exc}') from exc
    info = doc.get('rosbag2_bagfile_information') if isinstance(doc, Mapping) else None
    if not isinstance(info, Mapping):
        raise BagCorruptError(path, 'metadata.yaml lacks rosbag2_bagfile_information')
    return dict(info)


def open_bag(path: Path | str, *, validate_crcs: bool = True) -> Bag:
    """Open a rosbag2 directory (``metadata.yaml`` + MCAP files) or a single ``.mcap``.

    A directory without metadata.yaml (recorder killed before closing) is read from its
    ``*.mcap`` files. Truncated MCAP files are read up to their last complete record
    (``Bag.truncated`` is then True, ``Bag.truncated_at``/``Bag.files`` say where).

    Raises:
        BagNotFoundError: The path (or a file metadata.yaml lists) does not exist, or the
            directory holds no MCAP file.
        BagCorruptError: A file is not MCAP (bad magic, broken header) or metadata.yaml
            is unreadable.

    """
    p = Path(path)
    if p.name == 'metadata.yaml' and p.is_file():
        p = p.parent
    if not p.exists():
        raise BagNotFoundError(p, 'bag path does not exist')
    yaml_meta: dict[str, Any] | None = None
    if p.is_dir():
        meta_path = p / 'metadata.yaml'
        if meta_path.is_file():
            yaml_meta = _load_yaml_metadata(meta_path)
            storage = yaml_meta.get('storage_identifier', 'mcap')
            if storage != 'mcap':
                raise BagContentError(
                    meta_path, f'storage {storage!r} is not supported (only mcap)'
                )
            rel = yaml_meta.get('relative_file_paths') or []
            mcaps = [p / str(r) for r in rel]
            for f in mcaps:
                if not f.is_file():
                    raise BagNotFoundError(f, 'file listed in metadata.yaml does not exist')
        else:
            mcaps = sorted(p.glob('*.mcap'), key=_split_index)
        if not mcaps:
            raise BagNotFoundError(p, 'bag directory holds no .mcap file')
    else:
        mcaps = [p]
    files = [_McapFile(fp, validate_crcs=validate_crcs) for fp in mcaps]
    if yaml_meta is None:
        for mf in files:  # last 'rosbag2' record wins, like rosbag2_storage_mcap
            for name, rec in mf.metadata:
                if name == ROSBAG2_METADATA_NAME and rec.get('serialized_metadata'):
                    import yaml

                    try:
                        doc = safe_load_yaml(rec['serialized_metadata'])
                    except yaml.YAMLError:
                        continue
                    if isinstance(doc, Mapping):
                        yaml_meta = dict(doc)
    return Bag(p, files, yaml_meta)


def _split_index(path: Path) -> tuple[int, str]:
    stem = path.stem
    tail = stem.rsplit('_', 1)[-1]
    return (int(tail) if tail.isdigit() else 0, path.name)
