"""rosbag2 (Jazzy layout, MCAP storage) writer for already-serialized CDR messages.

Output, as ``ros2 bag record -s mcap`` on Jazzy writes it::

    <path>/metadata.yaml          rosbag2 metadata, version 9 (written on close)
    <path>/<path.name>_0.mcap     MCAP, profile ``ros2``

MCAP details follow rosbag2_storage_mcap (Jazzy): schema encoding ``ros2msg`` holding the
concatenated dependency definitions, channel message encoding ``cdr``, channel metadata
``offered_qos_profiles`` (YAML string) and ``topic_type_hash`` (RIHS01), a ``rosbag2``
Metadata record with key ``serialized_metadata`` (written on open and again on close),
log time = receive time, no compression.

Crash tolerance: schemas, channels, run metadata and attachments are written as
top-level records as soon as they are known; messages go into chunks of ``chunk_size``
bytes, each written to the file descriptor with one unbuffered ``os.write`` as soon as
it is full or ``flush_interval_s`` has passed. If the process is killed, everything up
to the last complete chunk is readable (``fleet_bag.reader`` reads such files and
flags them ``truncated``); at most the open chunk (< chunk_size bytes, or
flush_interval_s of data) is lost, plus metadata.yaml and the summary section.
"""

from __future__ import annotations

import os
import struct
import time
import zlib
from array import array
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from . import _mcap as m
from . import _yaml
from .errors import BagContentError, BagWriteError
from .qos import QosSpec
from .typesupport import message_definition

__all__ = ['BagWriter', 'QosSpec', 'RUN_METADATA_NAME']

#: Name of the MCAP Metadata record holding the run metadata (key/value strings).
RUN_METADATA_NAME = 'fleet_bag'
ROSBAG2_METADATA_NAME = 'rosbag2'
_VERSION = '0.1.0'
_INT64_MAX = 2**63 - 1
_MEDIA_TYPES = {
    '.yaml': 'application/yaml',
    '.yml': 'application/yaml',
    '.json': 'application/json',
    '.txt': 'text/plain',
    '.csv': 'text/csv',
}
_CHUNK_HEAD = struct.Struct('<QQQI')
_CHUNK_INDEX_HEAD = struct.Struct('<QQQQ')


class _Topic:
    __slots__ = ('channel_id', 'count', 'msgtype', 'name', 'offered_qos', 'type_hash')

    def __init__(
        self,
        channel_id: int,
        name: str,
        msgtype: str,
        offered_qos: tuple[QosSpec, ...],
        type_hash: str,
    ) -> None:
        self.channel_id = channel_id
        self.name = name
        self.msgtype = msgtype
        self.offered_qos = offered_qos
        self.type_hash = type_hash
        self.count = 0


def _media_type(name: str) -> str:
    return _MEDIA_TYPES.get(Path(name).suffix.lower(), 'application/octet-stream')


def qos_yaml_string(profiles: Sequence[QosSpec]) -> str:
    """``offered_qos_profiles`` as rosbag2 stores it in MCAP channel metadata."""
    return _yaml.dump([q.to_dict() for q in profiles])


class BagWriter:
    """Write a rosbag2 directory with one MCAP file.

    Use as a context manager; the bag is finalized (summary, footer, metadata.yaml) on
    exit, also when the block raises, since everything written so far is valid data.

    Args:
        path: Bag directory to create; must not exist (as with ``ros2 bag record``).
        metadata: Run metadata (scenario name, software version, graph, ...). Stored as an
            MCAP Metadata record named ``fleet_bag`` and as metadata.yaml ``custom_data``.
        attachments: Named blobs (e.g. scenario YAML), stored as MCAP Attachments.
        chunk_size: Chunk size in bytes (uncompressed); the crash-loss bound.
        flush_interval_s: Also close the open chunk when it is older than this (None: never).
        fsync: fsync the MCAP file and metadata.yaml on close.
        ros_distro: ``ros_distro`` written to metadata.yaml.

    """

    def __init__(
        self,
        path: Path | str,
        *,
        metadata: Mapping[str, str] | None = None,
        attachments: Mapping[str, bytes] | None = None,
        chunk_size: int = 128 * 1024,
        flush_interval_s: float | None = 1.0,
        fsync: bool = True,
        ros_distro: str = 'jazzy',
    ) -> None:
        self.path = Path(path)
        self.mcap_path = self.path / f'{self.path.name}_0.mcap'
        self.metadata_path = self.path / 'metadata.yaml'
        for key, value in (metadata or {}).items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise BagWriteError(self.path, f'metadata must map str to str, got {key!r}')
        self._metadata = dict(metadata or {})
        self._attachments = {k: bytes(v) for k, v in (attachments or {}).items()}
        if chunk_size < 1024:
            raise BagWriteError(self.path, f'chunk_size {chunk_size} is too small')
        self._chunk_limit = chunk_size
        self._flush_interval = flush_interval_s if flush_interval_s else float('inf')
        self._fsync = fsync
        self._ros_distro = ros_distro

        self._fd = -1
        self._offset = 0
        self._closed = False
        self._topics: dict[str, _Topic] = {}
        self._by_name: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._schema_records: list[bytes] = []
        self._channel_records: list[bytes] = []
        self._chunk_index_records: list[bytes] = []
        self._attachment_index_records: list[bytes] = []
        self._metadata_index_records: list[bytes] = []
        self._counts: list[int] = [0]
        self._msg_count = 0
        self._start = _INT64_MAX
        self._end = 0
        self._chunk = bytearray()
        self._chunk_msgs: dict[int, array[int]] = {}
        self._chunk_start = _INT64_MAX
        self._chunk_end = 0
        self._chunk_opened = time.monotonic()
        self._nchunks = 0

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def open(self) -> None:
        """Create the bag directory and MCAP file, write header, metadata, attachments."""
        if self._fd >= 0 or self._closed:
            raise BagWriteError(self.path, 'writer was already opened')
        try:
            self.path.mkdir(parents=True, exist_ok=False)
        except FileExistsError as exc:
            raise BagWriteError(self.path, 'bag directory exists already, not overwriting') from exc
        except OSError as exc:
            raise BagWriteError(self.path, f'cannot create bag directory: {exc}') from exc
        try:
            self._fd = os.open(self.mcap_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except OSError as exc:
            raise BagWriteError(self.mcap_path, f'cannot create MCAP file: {exc}') from exc
        self._write(
            m.MAGIC + m.record(m.OP_HEADER, m.s('ros2') + m.s(f'fleet_bag {_VERSION}'))
        )
        # Jazzy's SequentialWriter calls update_metadata() on open and again on close.
        self._write_metadata_record(
            ROSBAG2_METADATA_NAME, {'serialized_metadata': _yaml.dump(self._bag_metadata())}
        )
        if self._metadata:
            self._write_metadata_record(RUN_METADATA_NAME, self._metadata)
        for name, data in self._attachments.items():
            self._write_attachment(name, data, _media_type(name))
        self._chunk_opened = time.monotonic()

    def close(self) -> None:
        """Finalize the MCAP file (summary + footer) and write metadata.yaml. Idempotent."""
        if self._closed or self._fd < 0:
            self._closed = True
            return
        self._closed = True
        self._by_name = {}
        try:
            self._finish_chunk()
            self._write_metadata_record(
                ROSBAG2_METADATA_NAME, {'serialized_metadata': _yaml.dump(self._bag_metadata())}
            )
            self._write(m.record(m.OP_DATA_END, m.U32.pack(0)))
            self._write_summary()
            if self._fsync:
                os.fsync(self._fd)
        except OSError as exc:
            raise BagWriteError(self.mcap_path, f'cannot finalize MCAP file: {exc}') from exc
        finally:
            os.close(self._fd)
            self._fd = -1
        text = _yaml.dump({'rosbag2_bagfile_information': self._bag_metadata()}) + '\n'
        tmp = self.metadata_path.with_suffix('.yaml.tmp')
        try:
            with tmp.open('w', encoding='utf-8') as fh:
                fh.write(text)
                fh.flush()
                if self._fsync:
                    os.fsync(fh.fileno())
            tmp.replace(self.metadata_path)
        except OSError as exc:
            raise BagWriteError(self.metadata_path, f'cannot write metadata.yaml: {exc}') from exc

    # ------------------------------------------------------------------ API
    def add_topic(
        self,
        name: str,
        msgtype: str,
        offered_qos: QosSpec | Sequence[QosSpec] = QosSpec(),
        *,
        msgdef: str | None = None,
        type_hash: str | None = None,
    ) -> int:
        """Register a topic; returns its MCAP channel id.

        Args:
            name: Topic name, e.g. ``/vessel_1/cmd_vel``.
            msgtype: ROS 2 type, e.g. ``geometry_msgs/msg/TwistStamped``.
            offered_qos: Offered QoS profile(s) of the publisher(s).
            msgdef: ros2msg definition text; generated from rosbags' Jazzy store if None.
            type_hash: RIHS01 hash; generated with the definition if None.

        """
        self._check_open()
        if name in self._topics:
            raise BagWriteError(self.path, f'topic {name!r} was already added')
        if msgdef is None or type_hash is None:
            try:
                gen_def, gen_hash = message_definition(msgtype)
            except KeyError as exc:
                raise BagContentError(
                    self.path,
                    f'message type {msgtype!r} of topic {name!r} is unknown to the Jazzy '
                    'type store; pass msgdef= and type_hash=',
                ) from exc
            msgdef = gen_def if msgdef is None else msgdef
            type_hash = gen_hash if type_hash is None else type_hash
        profiles = (offered_qos,) if isinstance(offered_qos, QosSpec) else tuple(offered_qos)
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            schema_id = len(self._schemas) + 1
            self._schemas[msgtype] = schema_id
            rec = m.record(
                m.OP_SCHEMA,
                m.U16.pack(schema_id) + m.s(msgtype) + m.s('ros2msg') + m.b32(msgdef.encode()),
            )
            self._schema_records.append(rec)
            self._write(rec)
        channel_id = len(self._topics) + 1
        rec = m.record(
            m.OP_CHANNEL,
            m.U16.pack(channel_id)
            + m.U16.pack(schema_id)
            + m.s(name)
            + m.s('cdr')
            + m.smap({'offered_qos_profiles': qos_yaml_string(profiles), 'topic_type_hash': type_hash}),
        )
        self._channel_records.append(rec)
        self._write(rec)
        self._topics[name] = _Topic(channel_id, name, msgtype, profiles, type_hash)
        self._by_name[name] = channel_id
        self._counts.append(0)
        self._chunk_msgs[channel_id] = array('Q')
        return channel_id

    def write(
        self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None
    ) -> None:
        """Append one serialized (CDR) message; ``publish_time_ns`` defaults to log time."""
        try:
            cid = self._by_name[topic]
        except KeyError:
            self._check_open()
            raise BagContentError(self.path, f'topic {topic!r} was not added') from None
        buf = self._chunk
        offset = len(buf)
        try:
            buf += m.MSG_HEADER.pack(
                5,
                22 + len(data),
                cid,
                0,
                log_time_ns,
                log_time_ns if publish_time_ns is None else publish_time_ns,
            )
        except struct.error as exc:
            raise BagWriteError(
                self.path, f'invalid timestamp {log_time_ns!r} for topic {topic!r}'
            ) from exc
        buf += data
        idx = self._chunk_msgs[cid]
        idx.append(log_time_ns)
        idx.append(offset)
        self._counts[cid] += 1
        if log_time_ns < self._chunk_start:
            self._chunk_start = log_time_ns
        if log_time_ns > self._chunk_end:
            self._chunk_end = log_time_ns
        if offset >= self._chunk_limit or (
            time.monotonic() - self._chunk_opened > self._flush_interval
        ):
            self._finish_chunk()

    def add_attachment(self, name: str, data: bytes, media_type: str | None = None) -> None:
        """Add an attachment now (the open chunk is written first)."""
        self._check_open()
        self._finish_chunk()
        self._write_attachment(name, bytes(data), media_type or _media_type(name))

    def set_metadata(self, metadata: Mapping[str, str]) -> None:
        """Add/overwrite run metadata keys (a further ``fleet_bag`` Metadata record)."""
        self._check_open()
        self._finish_chunk()
        self._metadata.update(metadata)
        self._write_metadata_record(RUN_METADATA_NAME, dict(metadata))

    def flush(self) -> None:
        """Write the open chunk now (it is then readable even if the process dies)."""
        self._check_open()
        self._finish_chunk()

    @property
    def message_count(self) -> int:
        return sum(self._counts)

    # ------------------------------------------------------------------ internals
    def _check_open(self) -> None:
        if self._fd < 0 or self._closed:
            raise BagWriteError(self.path, 'writer is not open')

    def _write(self, data: bytes | bytearray | memoryview) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._fd, view)
            except OSError as exc:
                raise BagWriteError(self.mcap_path, f'write failed: {exc}') from exc
            view = view[n:]
            self._offset += n

    def _write_metadata_record(self, name: str, data: Mapping[str, str]) -> None:
        offset = self._offset
        rec = m.record(m.OP_METADATA, m.s(name) + m.smap(data))
        self._write(rec)
        self._metadata_index_records.append(
            m.record(m.OP_METADATA_INDEX, m.U64.pack(offset) + m.U64.pack(len(rec)) + m.s(name))
        )

    def _write_attachment(self, name: str, data: bytes, media_type: str) -> None:
        now = time.time_ns()
        body = (
            m.U64.pack(now) + m.U64.pack(now) + m.s(name) + m.s(media_type)
            + m.U64.pack(len(data)) + data
        )
        body += m.U32.pack(zlib.crc32(body))
        offset = self._offset
        rec = m.record(m.OP_ATTACHMENT, body)
        self._write(rec)
        self._attachment_index_records.append(
            m.record(
                m.OP_ATTACHMENT_INDEX,
                m.U64.pack(offset) + m.U64.pack(len(rec)) + m.U64.pack(now) + m.U64.pack(now)
                + m.U64.pack(len(data)) + m.s(name) + m.s(media_type),
            )
        )

    def _finish_chunk(self) -> None:
        self._chunk_opened = time.monotonic()
        buf = self._chunk
        if not buf:
            return
        start, end = self._chunk_start, self._chunk_end
        size = len(buf)
        head = _CHUNK_HEAD.pack(start, end, size, zlib.crc32(buf)) + m.s('') + m.U64.pack(size)
        chunk_rec_len = 9 + len(head) + size
        chunk_offset = self._offset
        parts: list[bytes | bytearray] = [m.REC_HEADER.pack(m.OP_CHUNK, len(head) + size), head, buf]
        pos = chunk_offset + chunk_rec_len
        index_offsets: list[bytes] = []
        for cid, idx in self._chunk_msgs.items():
            if not idx:
                continue
            raw = idx.tobytes()
            rec = m.record(m.OP_MESSAGE_INDEX, m.U16.pack(cid) + m.U32.pack(len(raw)) + raw)
            parts.append(rec)
            index_offsets.append(m.U16.pack(cid) + m.U64.pack(pos))
            pos += len(rec)
            self._chunk_msgs[cid] = array('Q')
        self._write(b''.join(parts))
        offsets_map = b''.join(index_offsets)
        self._chunk_index_records.append(
            m.record(
                m.OP_CHUNK_INDEX,
                _CHUNK_INDEX_HEAD.pack(start, end, chunk_offset, chunk_rec_len)
                + m.U32.pack(len(offsets_map)) + offsets_map
                + m.U64.pack(pos - chunk_offset - chunk_rec_len)
                + m.s('') + m.U64.pack(size) + m.U64.pack(size),
            )
        )
        self._nchunks += 1
        self._start = min(self._start, start)
        self._end = max(self._end, end)
        self._chunk = bytearray()
        self._chunk_start = _INT64_MAX
        self._chunk_end = 0

    def _write_summary(self) -> None:
        summary_start = self._offset
        groups: list[tuple[int, list[bytes]]] = []
        nmsgs = sum(self._counts)
        counts = b''.join(
            m.U16.pack(t.channel_id) + m.U64.pack(self._counts[t.channel_id])
            for t in self._topics.values()
        )
        stats = m.record(
            m.OP_STATISTICS,
            m.U64.pack(nmsgs)
            + m.U16.pack(len(self._schemas))
            + m.U32.pack(len(self._topics))
            + m.U32.pack(len(self._attachment_index_records))
            + m.U32.pack(len(self._metadata_index_records))
            + m.U32.pack(self._nchunks)
            + m.U64.pack(self._start if nmsgs else 0)
            + m.U64.pack(self._end if nmsgs else 0)
            + m.U32.pack(len(counts)) + counts,
        )
        groups = [
            (m.OP_SCHEMA, self._schema_records),
            (m.OP_CHANNEL, self._channel_records),
            (m.OP_STATISTICS, [stats]),
            (m.OP_CHUNK_INDEX, self._chunk_index_records),
            (m.OP_ATTACHMENT_INDEX, self._attachment_index_records),
            (m.OP_METADATA_INDEX, self._metadata_index_records),
        ]
        body = bytearray()
        offsets = bytearray()
        for opcode, records in groups:
            if not records:
                continue
            group_start = summary_start + len(body)
            for rec in records:
                body += rec
            offsets += m.record(
                m.OP_SUMMARY_OFFSET,
                bytes([opcode]) + m.U64.pack(group_start)
                + m.U64.pack(summary_start + len(body) - group_start),
            )
        summary_offset_start = summary_start + len(body)
        body += offsets
        footer_head = m.REC_HEADER.pack(m.OP_FOOTER, 20) + m.U64.pack(summary_start) + m.U64.pack(
            summary_offset_start
        )
        crc = zlib.crc32(footer_head, zlib.crc32(body))
        self._write(bytes(body) + footer_head + m.U32.pack(crc) + m.MAGIC)

    def _bag_metadata(self) -> dict[str, Any]:
        """The rosbag2 BagMetadata mapping, keys in Jazzy's (yaml.hpp) order."""
        nmsgs = sum(self._counts)
        start = self._start if nmsgs and self._start != _INT64_MAX else _INT64_MAX
        if nmsgs and self._chunk:  # messages still in the open chunk
            start = min(start, self._chunk_start)
        end = max(self._end, self._chunk_end)
        duration = end - start if nmsgs else 0
        fname = self.mcap_path.name
        return {
            'version': 9,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': nmsgs,
            'topics_with_message_count': [
                {
                    'topic_metadata': {
                        'name': t.name,
                        'type': t.msgtype,
                        'serialization_format': 'cdr',
                        'offered_qos_profiles': [q.to_dict() for q in t.offered_qos],
                        'type_description_hash': t.type_hash,
                    },
                    'message_count': self._counts[t.channel_id],
                }
                for t in self._topics.values()
            ],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [fname],
            'files': [
                {
                    'path': fname,
                    'starting_time': {'nanoseconds_since_epoch': start},
                    'duration': {'nanoseconds': duration},
                    'message_count': nmsgs,
                }
            ],
            'custom_data': dict(self._metadata) or None,
            'ros_distro': self._ros_distro,
        }
