"""Scan one MCAP file with mcap's stream reader into per-channel message positions.

The records come from ``mcap.stream_reader.StreamReader`` (``emit_chunks=True``), read
front to back without relying on the summary section, so a killed recorder's file reads
the same way as a finished one. What the library lacks is this thin layer:

* tolerance of a cut or damaged tail: an end-of-file inside a record, a malformed record
  or a chunk failing its CRC ends the scan there, flagged ``truncated`` with the byte
  offset where the valid data ends (the library raises instead);
* chunk-index offsets: the records of every chunk are kept in one contiguous buffer, and
  each message's position in it comes from the chunk's message indexes (offsets into
  the uncompressed chunk) plus the chunk's base; a chunk whose indexes are missing or cut
  short, or which defines a channel inside itself (as libmcap and mcap-python write
  them), is walked record by record instead;
* message indexes read as one numpy array per record: mcap-python parses every index
  entry with two Python calls (2.3 million for the paper example's bag, about 2 s, which
  alone would spend half of ``check``'s 5 s budget), so ``_Reader`` reads that record
  type itself, and attachments, whose CRC the library does not check; every other
  record is the library's;
* the buffer as a numpy array, for the bulk CDR decode in ``_cdr``.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import BagCorruptError, BagNotFoundError

MAGIC = b'\x89MCAP0\r\n'
OP_MESSAGE = 0x05
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
_REC = struct.Struct('<BQ')
#: opcode, record length, channel id, sequence, log time, publish time (31 bytes).
MSG_HEADER = struct.Struct('<BQHIQQ')
MSG_FIXED = 2 + 4 + 8 + 8
_I64 = np.int64


@dataclass
class Channel:
    id: int
    topic: str
    schema_id: int
    encoding: str
    metadata: dict[str, str]
    times: list[npt.NDArray[np.uint64]] = field(default_factory=list)
    offsets: list[npt.NDArray[np.int64]] = field(default_factory=list)


@dataclass
class _Chunk:
    base: int  # position of the chunk's records in the buffer
    data: bytes
    indexes: list[tuple[int, npt.NDArray[np.uint64]]] = field(default_factory=list)


class _RawIndex:
    """A Message Index record as (channel id, n x 2 array of log time, offset in the chunk)."""

    __slots__ = ('channel_id', 'entries')

    def __init__(self, raw: bytes) -> None:
        self.channel_id, alen = struct.unpack_from('<HI', raw, 0)
        if alen % 16 or 6 + alen > len(raw):
            raise ValueError('malformed message index')
        self.entries = np.frombuffer(raw, dtype='<u8', count=alen // 8, offset=6).reshape(-1, 2)


def _attachment(raw: bytes, validate_crc: bool) -> Any:
    """An Attachment record, its CRC checked (mcap-python reads the CRC and drops it)."""
    from mcap.records import Attachment

    log_time, create_time = struct.unpack_from('<QQ', raw, 0)
    view = memoryview(raw)
    name, p = _str(view, 16)
    media_type, p = _str(view, p)
    (dlen,) = struct.unpack_from('<Q', raw, p)
    data = raw[p + 8:p + 8 + dlen]
    (crc,) = struct.unpack_from('<I', raw, p + 8 + dlen)
    if validate_crc and crc and zlib.crc32(view[:p + 8 + dlen]) != crc:
        raise ValueError(f'attachment {name!r} fails its CRC check')
    return Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data)


def _reader(stream: io.BytesIO, size: int, validate_crcs: bool) -> Any:
    from mcap.exceptions import EndOfFile
    from mcap.opcode import Opcode
    from mcap.stream_reader import StreamReader

    class _Reader(StreamReader):
        def _read_record(self, opcode: int, length: int) -> Any:
            if opcode in (Opcode.MESSAGE_INDEX, Opcode.ATTACHMENT):
                raw = self._stream.read(length)
                if len(raw) < length:
                    raise EndOfFile()
                return _RawIndex(raw) if opcode == Opcode.MESSAGE_INDEX else _attachment(raw, validate_crcs)
            return super()._read_record(opcode, length)

    # CRCs are checked in McapScan, chunk by chunk, so that a bad one ends the scan there
    return _Reader(stream, emit_chunks=True, validate_crcs=False, record_size_limit=size)


class McapScan:
    """One scanned MCAP file: schemas, channels, metadata, attachments, message positions."""

    def __init__(self, path: Path, *, validate_crcs: bool) -> None:
        self.path = path
        try:
            data = path.read_bytes()
        except FileNotFoundError as exc:
            raise BagNotFoundError(path, 'MCAP file does not exist') from exc
        except OSError as exc:
            raise BagCorruptError(path, f'cannot read file: {exc}') from exc
        if not data:
            raise BagCorruptError(path, 'file is empty, not an MCAP file')
        if data[:len(MAGIC)] != MAGIC:
            raise BagCorruptError(path, 'not an MCAP file (bad magic bytes)')
        self.size = len(data)
        self.validate_crcs = validate_crcs
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.attachments: dict[str, bytes] = {}
        self.profile = ''
        self.library = ''
        self.nchunks = 0
        self.truncated = False
        self.reason = ''
        self.valid_bytes = len(data)
        self._parts: list[bytes] = []
        self._used = 0
        self._scan(data)
        whole = b''.join(self._parts)
        self._parts = []
        #: the records of every chunk, back to back; message positions index into it.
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
        for cid, offs in self.offsets.items():
            if len(offs) and not np.all(self.blob[offs] == OP_MESSAGE):
                raise BagCorruptError(path, f'message index of channel {cid} points at non-message records')

    # -------------------------------------------------------------- scanning
    def _stop(self, pos: int, reason: str) -> None:
        self.truncated = True
        self.valid_bytes = pos
        self.reason = reason

    def _scan(self, data: bytes) -> None:
        from mcap import records as r
        from mcap.exceptions import McapError

        stream = io.BytesIO(data)
        records = iter(_reader(stream, len(data), self.validate_crcs).records)
        pos = len(MAGIC)  # end of the last complete record
        chunk: _Chunk | None = None
        first = True
        footer = False
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except (McapError, struct.error, UnicodeDecodeError, ValueError) as exc:
                if first:
                    raise BagCorruptError(self.path, f'MCAP header record missing or broken: {exc}') from exc
                self._stop(pos, _why(exc, pos))
                break
            if first:
                if not isinstance(rec, r.Header):
                    raise BagCorruptError(self.path, 'MCAP header record missing or broken')
                first = False
            start, pos = pos, stream.tell()
            if chunk is not None and not isinstance(rec, _RawIndex):
                self._add_chunk(chunk, complete=True)
                chunk = None
            if isinstance(rec, _RawIndex):
                if chunk is not None:
                    chunk.indexes.append((rec.channel_id, rec.entries))
            elif isinstance(rec, r.Chunk):
                chunk = self._chunk(rec, start)
                if chunk is None:
                    break
            elif isinstance(rec, r.Header):
                self.profile, self.library = rec.profile, rec.library
            elif isinstance(rec, r.Schema):
                self.schemas.setdefault(rec.id, (rec.name, rec.encoding, bytes(rec.data)))
            elif isinstance(rec, r.Channel):
                self._channel(rec.id, rec.topic, rec.schema_id, rec.message_encoding, dict(rec.metadata))
            elif isinstance(rec, r.Message):  # outside any chunk: kept as a chunk of one record
                body = struct.pack('<HIQQ', rec.channel_id, rec.sequence, rec.log_time, rec.publish_time) + rec.data
                raw = _REC.pack(OP_MESSAGE, len(body)) + body
                self._walk(_Chunk(self._append(raw), raw))
            elif isinstance(rec, r.Metadata):
                self.metadata.append((rec.name, dict(rec.metadata)))
            elif isinstance(rec, r.Attachment):
                self.attachments[rec.name] = bytes(rec.data)
            elif isinstance(rec, r.Footer):
                footer = True
        if chunk is not None:  # the scan stopped inside its message indexes: walk it
            self._add_chunk(chunk, complete=False)
        if not self.truncated and not footer:
            self._stop(pos, 'file ends before its footer')

    def _append(self, part: bytes) -> int:
        base = self._used
        self._parts.append(part)
        self._used += len(part)
        return base

    def _chunk(self, rec: object, pos: int) -> _Chunk | None:
        compression = rec.compression  # type: ignore[attr-defined]
        raw: bytes = rec.data  # type: ignore[attr-defined]
        usize = rec.uncompressed_size  # type: ignore[attr-defined]
        if compression:
            try:
                raw = _decompress(compression, raw, usize)
            except Exception as exc:  # noqa: BLE001 - any codec failure means damage
                self._stop(pos, f'chunk at byte {pos} does not decompress ({compression}): {exc}')
                return None
        if len(raw) != usize:
            self._stop(pos, f'chunk at byte {pos} has inconsistent sizes')
            return None
        crc = rec.uncompressed_crc  # type: ignore[attr-defined]
        if self.validate_crcs and crc and zlib.crc32(raw) != crc:
            self._stop(pos, f'chunk at byte {pos} fails its CRC check')
            return None
        self.nchunks += 1
        return _Chunk(self._append(raw), raw)

    def _add_chunk(self, chunk: _Chunk, *, complete: bool) -> None:
        """Register the messages of a chunk, from its indexes or by walking it."""
        if complete and chunk.indexes:
            arrs = chunk.indexes
            if all(cid in self.channels for cid, _ in arrs) and _only_messages(chunk.data, arrs):
                for cid, arr in arrs:
                    self.channels[cid].times.append(arr[:, 0])
                    self.channels[cid].offsets.append(arr[:, 1].astype(_I64) + chunk.base)
                return
        # indexes cut short, or the chunk holds other records (schemas and channels are
        # written inside chunks): walk it record by record
        self._walk(chunk)

    def _walk(self, chunk: _Chunk) -> None:
        view = memoryview(chunk.data)
        size = len(view)
        pos = 0
        found: dict[int, tuple[list[int], list[int]]] = {}
        while pos + 9 <= size:
            op, length = _REC.unpack_from(view, pos)
            end = pos + 9 + length
            if end > size:
                break
            if op == OP_MESSAGE and length >= MSG_FIXED:
                _, _, cid, _, log_time, _ = MSG_HEADER.unpack_from(view, pos)
                lst = found.setdefault(cid, ([], []))
                lst[0].append(log_time)
                lst[1].append(pos + chunk.base)
            elif op == OP_SCHEMA:
                self._schema_at(view, pos + 9)
            elif op == OP_CHANNEL:
                self._channel_at(view, pos + 9)
            pos = end
        for cid, (times, offs) in found.items():
            ch = self.channels.get(cid)
            if ch is not None:
                ch.times.append(np.array(times, dtype=np.uint64))
                ch.offsets.append(np.array(offs, dtype=_I64))

    def _channel(self, cid: int, topic: str, sid: int, enc: str, meta: dict[str, str]) -> None:
        if cid not in self.channels:
            self.channels[cid] = Channel(cid, topic, sid, enc, meta)

    def _schema_at(self, data: memoryview, body: int) -> None:
        (sid,) = struct.unpack_from('<H', data, body)
        name, p = _str(data, body + 2)
        enc, p = _str(data, p)
        (dlen,) = struct.unpack_from('<I', data, p)
        self.schemas.setdefault(sid, (name, enc, bytes(data[p + 4:p + 4 + dlen])))

    def _channel_at(self, data: memoryview, body: int) -> None:
        cid, sid = struct.unpack_from('<HH', data, body)
        topic, p = _str(data, body + 4)
        enc, p = _str(data, p)
        (ln,) = struct.unpack_from('<I', data, p)
        p, end = p + 4, p + 4 + ln
        meta: dict[str, str] = {}
        while p < end:
            k, p = _str(data, p)
            meta[k], p = _str(data, p)
        self._channel(cid, topic, sid, enc, meta)

    # -------------------------------------------------------------- access
    def data_span(self, cid: int) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """(start, length) of each message's serialized data for channel ``cid``."""
        offs = self.offsets[cid]
        if not len(offs):
            return offs, offs
        idx = offs[:, None] + np.arange(1, 9, dtype=_I64)
        rec_len = np.ascontiguousarray(self.blob[idx]).view('<u8').reshape(-1).astype(_I64)
        return offs + MSG_HEADER.size, rec_len - MSG_FIXED

    def publish_times(self, cid: int) -> npt.NDArray[np.int64]:
        offs = self.offsets[cid]
        idx = offs[:, None] + np.arange(23, 31, dtype=_I64)
        return np.ascontiguousarray(self.blob[idx]).view('<u8').reshape(-1).astype(_I64)

    def sequences(self, cid: int) -> npt.NDArray[np.int64]:
        """The MCAP sequence number of each message of channel ``cid``."""
        offs = self.offsets[cid]
        idx = offs[:, None] + np.arange(11, 15, dtype=_I64)
        return np.ascontiguousarray(self.blob[idx]).view('<u4').reshape(-1).astype(_I64)


def _only_messages(data: bytes, arrs: list[tuple[int, npt.NDArray[np.uint64]]]) -> bool:
    """True if the indexed messages tile the chunk exactly (no other record, none missed)."""
    buf = np.frombuffer(data, dtype=np.uint8)
    offs = np.sort(np.concatenate([a[:, 1] for _, a in arrs]).astype(_I64))
    if not len(offs) or offs[0] != 0 or int(offs[-1]) + MSG_HEADER.size > len(buf):
        return False
    lens = np.ascontiguousarray(buf[offs[:, None] + np.arange(1, 9, dtype=_I64)]).view('<u8').reshape(-1)
    ends = offs + 9 + lens.astype(_I64)
    return bool(ends[-1] == len(buf) and np.array_equal(ends[:-1], offs[1:]))


def _why(exc: BaseException, pos: int) -> str:
    from mcap.exceptions import EndOfFile

    if isinstance(exc, EndOfFile):
        return f'file ends inside a record starting at byte {pos} (no footer)'
    return f'malformed record at byte {pos}: {exc}'


def _str(data: memoryview, pos: int) -> tuple[str, int]:
    (ln,) = struct.unpack_from('<I', data, pos)
    end = pos + 4 + ln
    if end > len(data):
        raise ValueError('string runs past its record')
    return bytes(data[pos + 4:end]).decode('utf-8'), end


def _decompress(compression: str, data: bytes, usize: int) -> bytes:
    if compression == 'zstd':
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
    if compression == 'lz4':
        import lz4.frame  # type: ignore[import-untyped]

        out: bytes = lz4.frame.decompress(data)
        return out
    raise ValueError(f'unsupported compression {compression!r}')
