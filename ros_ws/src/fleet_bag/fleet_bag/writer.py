"""rosbag2 (Jazzy layout, MCAP storage) writer for already-serialized CDR messages.

Output, as ``ros2 bag record -s mcap`` on Jazzy writes it::

    <path>/metadata.yaml          rosbag2 metadata, version 9 (written on close)
    <path>/<path.name>_0.mcap     MCAP, profile ``ros2``

The MCAP file is written by ``mcap.writer.Writer`` (chunked, uncompressed, every index,
CRCs on). What this module adds is the rosbag2 layer of rosbag2_storage_mcap (Jazzy):
schema encoding ``ros2msg`` holding the concatenated dependency definitions (from
rosbags' Jazzy type store), channel message encoding ``cdr``, channel metadata
``offered_qos_profiles`` (YAML string) and ``topic_type_hash`` (RIHS01), a per-channel
message sequence number (1, 2, ... as rosbag2 counts), one ``rosbag2`` Metadata record
with key ``serialized_metadata`` (on close) and metadata.yaml (PyYAML).

Unchunked (``chunked=False``, a process's part: fleet_ros.recording) every message is its
own record, handed to the operating system as it is written. There the Message record is
packed here, in one ``struct.pack``, exactly as ``mcap.records.Message.write`` lays it out
(opcode, length, channel, sequence, log and publish time, data), and written straight to
the file: the library builds each record through a dataclass and a dozen Python calls,
which made recording by parts the largest share of a free-running vessel's CPU (about 20
of its 45 us per published message, measured in a vessel process); the summary's
statistics are handed to the library before it finishes the file, so the file is the
library's own byte for byte (tests/test_fleet_bag.py compares them).

With ``background_sync=True`` the fsync of a flush runs in a thread of the writer's own (:class:`_Syncer`):
the caller hands the bytes to the operating system and goes on, and the disk's latency never reaches its
thread. A process that writes from its control loop (a part of fleet_ros.recording, a recorder sharing a
container with the loop) needs it: beside another process's heavy writes an fsync of a small file took
1.1-1.2 s here (ext4, data=ordered: it waits for the journal's commit of other files' data), and in a
plant's tick it stalled the free-running loop past what the control law tolerates (docs/free_running.md).

Crash tolerance: the run metadata and attachments are written as soon as the bag opens;
the mcap writer emits each chunk (``chunk_size`` bytes) as it fills, and the writer's
file is a buffered file that :meth:`BagWriter.flush` (called on the recorder's timer,
or :meth:`BagWriter.flush_if_due`) empties and fsyncs after closing the open chunk. If
the process is killed, everything up to the last complete chunk is readable
(``fleet_bag.reader`` reads such files and flags them ``truncated``).
"""

from __future__ import annotations

import os
import struct
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from .errors import BagContentError, BagWriteError
from .qos import Qos, QosSpec, qos_v9, qos_yaml_string
from .typesupport import message_definition

__all__ = ['BagWriter', 'QosSpec', 'ROSBAG2_METADATA_NAME', 'RUN_METADATA_NAME', 'qos_yaml_string']

#: Name of the MCAP Metadata record holding the run metadata (key/value strings).
RUN_METADATA_NAME = 'fleet_bag'
ROSBAG2_METADATA_NAME = 'rosbag2'
_VERSION = '0.2.0'
#: An MCAP Message record's opcode, length (the fields after it: channel 2, sequence 4, log and publish
#: time 8 + 8, then the data) and fields, as mcap.records.Message.write writes them.
_MESSAGE = struct.Struct('<BQHIQQ')
_OP_MESSAGE = 0x05
_MESSAGE_FIELDS = 22
_MEDIA_TYPES = {
    '.yaml': 'application/yaml',
    '.yml': 'application/yaml',
    '.json': 'application/json',
    '.txt': 'text/plain',
    '.csv': 'text/csv',
}


class _Topic:
    __slots__ = ('channel_id', 'msgtype', 'name', 'offered_qos', 'type_hash')

    def __init__(self, channel_id: int, name: str, msgtype: str, offered_qos: tuple[Qos, ...],
                 type_hash: str) -> None:
        self.channel_id = channel_id
        self.name = name
        self.msgtype = msgtype
        self.offered_qos = offered_qos
        self.type_hash = type_hash


class _Syncer:
    """fsyncs one file descriptor in a thread of its own, once per :meth:`request` (requests made while it
    syncs are served by one more fsync): the requesting thread never waits for the disk."""

    def __init__(self, fd: int, name: str) -> None:
        self._fd = fd
        self._wake = threading.Event()
        self._stopping = False
        #: the first failure of a background fsync (raised by the writer's next flush or its close)
        self.error: OSError | None = None
        #: fsyncs done (for the tests)
        self.done = 0
        self._thread = threading.Thread(target=self._run, name=f'fsync {name}', daemon=True)
        self._thread.start()

    def request(self) -> None:
        self._wake.set()

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            if self._stopping:
                return
            try:
                os.fsync(self._fd)
            except OSError as exc:
                self.error = exc
                return
            self.done += 1

    def stop(self, timeout_s: float) -> bool:
        """End the thread (after the fsync under way, if any, at most ``timeout_s``); True if it ended."""
        self._stopping = True
        self._wake.set()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


#: how long close() waits for a background fsync under way before it syncs the file itself
_SYNCER_STOP_S = 30.0


def _media_type(name: str) -> str:
    return _MEDIA_TYPES.get(Path(name).suffix.lower(), 'application/octet-stream')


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
        flush_interval_s: :meth:`flush_if_due` flushes when the last flush is older (None: never).
        fsync: fsync the MCAP file on every flush and close, and metadata.yaml on close.
        ros_distro: ``ros_distro`` written to metadata.yaml.
        chunked: False: no chunks; every message goes to the operating system as it is written,
            so a killed process loses none (a part of fleet_ros.recording: read once, by the merge).
        background_sync: the fsync of :meth:`flush` in a thread of the writer's own (module
            docstring); a failure is raised by the next flush or close. close() syncs in the caller.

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
        chunked: bool = True,
        background_sync: bool = False,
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
        self._chunk_size = chunk_size
        self._flush_interval = flush_interval_s if flush_interval_s else float('inf')
        self._fsync = fsync
        #: False: every message is its own record, handed to the OS as it is written (a killed process
        #: loses none; for short-lived files such as a process's part, merged into a chunked bag later)
        self._chunked = chunked
        self._background_sync = background_sync and fsync
        self._syncer: _Syncer | None = None
        #: unchunked: Message records packed here and written straight to the file (module docstring);
        #: False sends them through the library's add_message (the tests compare the two files)
        self._direct = not chunked
        self._ros_distro = ros_distro
        self._file: IO[bytes] | None = None
        self._mcap: Any = None
        self._closed = False
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        #: channel id -> messages written so far (also the last sequence number)
        self._counts: list[int] = [0]
        self._by_name: dict[str, int] = {}
        self._start: int | None = None
        self._end = 0
        self._flushed = time.monotonic()
        #: unchunked: hold() depth; while held, records wait in the file buffer for release() (one write call)
        self._held = 0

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
        from mcap.writer import CompressionType, Writer

        if self._file is not None or self._closed:
            raise BagWriteError(self.path, 'writer was already opened')
        try:
            self.path.mkdir(parents=True, exist_ok=False)
        except FileExistsError as exc:
            raise BagWriteError(self.path, 'bag directory exists already, not overwriting') from exc
        except OSError as exc:
            raise BagWriteError(self.path, f'cannot create bag directory: {exc}') from exc
        try:
            self._file = self.mcap_path.open('xb')  # a BufferedWriter, emptied by flush()
        except OSError as exc:
            raise BagWriteError(self.mcap_path, f'cannot create MCAP file: {exc}') from exc
        self._mcap = Writer(self._file, chunk_size=self._chunk_size, compression=CompressionType.NONE,
                            use_chunking=self._chunked)
        with self._io('cannot write MCAP header'):
            self._mcap.start(profile='ros2', library=f'fleet_bag {_VERSION}')
            if self._metadata:
                self._mcap.add_metadata(RUN_METADATA_NAME, dict(self._metadata))
            for name, data in self._attachments.items():
                self._add_attachment(name, data, _media_type(name))
            self._flush_file()
        if self._background_sync:
            self._syncer = _Syncer(self._file.fileno(), self.path.name)

    def close(self) -> None:
        """Finalize the MCAP file (summary + footer) and write metadata.yaml. Idempotent."""
        if self._closed or self._file is None:
            self._closed = True
            return
        self._closed = True
        self._by_name = {}
        import yaml

        # from here on the file is synced here, in the caller; a background fsync that failed is raised once
        # the file is finished (what it holds is still valid data)
        syncer, self._syncer = self._syncer, None
        if syncer is not None:
            syncer.stop(_SYNCER_STOP_S)
        try:
            with self._io('cannot finalize MCAP file'):
                if self._direct:
                    self._hand_over_statistics()
                self._mcap.add_metadata(ROSBAG2_METADATA_NAME, {
                    'serialized_metadata': yaml.safe_dump(self._bag_metadata(), sort_keys=False)})
                self._mcap.finish()
                self._flush_file()
        finally:
            self._file.close()
        text = yaml.safe_dump({'rosbag2_bagfile_information': self._bag_metadata()}, sort_keys=False)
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
        if syncer is not None and syncer.error is not None:
            raise BagWriteError(self.mcap_path, f'fsync failed: {syncer.error}')

    # ------------------------------------------------------------------ API
    def add_topic(
        self,
        name: str,
        msgtype: str,
        offered_qos: Qos | Sequence[Qos] = QosSpec(),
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
        profiles = (offered_qos,) if isinstance(offered_qos, Qos) else tuple(offered_qos)
        with self._io('cannot write channel'):
            schema_id = self._schemas.get(msgtype)
            if schema_id is None:
                schema_id = self._mcap.register_schema(msgtype, 'ros2msg', msgdef.encode())
                self._schemas[msgtype] = schema_id
            channel_id = self._mcap.register_channel(
                name, 'cdr', schema_id,
                {'offered_qos_profiles': qos_yaml_string(profiles), 'topic_type_hash': type_hash},
            )
            if self._direct:
                # unchunked, the library keeps the schema and channel records in its record builder until
                # its next write; the messages written straight to the file must come after them (mcap-python
                # has no public call for it, hence the name-mangled access)
                self._mcap._Writer__flush()
        self._topics[name] = _Topic(channel_id, name, msgtype, profiles, type_hash)
        self._by_name[name] = channel_id
        self._counts.append(0)
        return int(channel_id)

    def write(
        self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None
    ) -> None:
        """Append one serialized (CDR) message; ``publish_time_ns`` defaults to log time."""
        try:
            cid = self._by_name[topic]
        except KeyError:
            self._check_open()
            raise BagContentError(self.path, f'topic {topic!r} was not added') from None
        if not 0 <= log_time_ns < 2**63 or (publish_time_ns is not None and not 0 <= publish_time_ns < 2**63):
            raise BagWriteError(self.path, f'invalid timestamp {log_time_ns!r} for topic {topic!r}')
        seq = self._counts[cid] + 1
        self._counts[cid] = seq
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        try:  # (a try block, not self._io(): this is the recorder's per-message path)
            if self._direct:  # one record, to the OS at once: it survives the process
                file = self._file
                file.write(_MESSAGE.pack(_OP_MESSAGE, _MESSAGE_FIELDS + len(data), cid, seq,  # type: ignore[union-attr]
                                         log_time_ns, publish) + data)
                if not self._held:
                    file.flush()  # type: ignore[union-attr]
            else:
                self._mcap.add_message(cid, log_time_ns, data, publish, seq)
                if not self._chunked:
                    self._file.flush()  # type: ignore[union-attr]  # to the OS: it survives the process
        except OSError as exc:
            raise BagWriteError(self.mcap_path, f'write failed: {exc}') from exc
        if self._start is None or log_time_ns < self._start:
            self._start = log_time_ns
        if log_time_ns > self._end:
            self._end = log_time_ns

    def hold(self) -> None:
        """Unchunked: keep the records written from now on in the file buffer until the matching
        :meth:`release` (or :meth:`write_held`) hands them to the OS in one write call instead of one per
        record (a process writing several records in one callback; nestable)."""
        self._held += 1

    def release(self) -> None:
        """End one :meth:`hold`; the last one writes the held records to the OS."""
        self._held -= 1
        if not self._held:
            self.write_held()

    def write_held(self) -> None:
        """Hand the records held so far to the OS now (before a message they record leaves the process)."""
        if self._file is not None and not self._closed:
            try:
                self._file.flush()
            except OSError as exc:
                raise BagWriteError(self.mcap_path, f'write failed: {exc}') from exc

    def add_attachment(self, name: str, data: bytes, media_type: str | None = None) -> None:
        """Add an attachment now."""
        self._check_open()
        with self._io('cannot write attachment'):
            self._add_attachment(name, bytes(data), media_type or _media_type(name))

    def set_metadata(self, metadata: Mapping[str, str]) -> None:
        """Add/overwrite run metadata keys (a further ``fleet_bag`` Metadata record)."""
        self._check_open()
        self._metadata.update(metadata)
        with self._io('cannot write metadata'):
            self._mcap.add_metadata(RUN_METADATA_NAME, dict(metadata))

    def flush(self) -> None:
        """Close the open chunk, write the file buffer and fsync: it is then readable even if
        the process dies."""
        self._check_open()
        with self._io('flush failed'):
            # mcap-python has no public call that closes a chunk early (libmcap's C++ writer
            # has closeLastChunk); its chunk finaliser is name-mangled, hence this access.
            if self._chunked:
                self._mcap._Writer__finalize_chunk()
            self._flush_file()

    def flush_if_due(self) -> bool:
        """:meth:`flush` if the last one is older than ``flush_interval_s``; True if it flushed."""
        if self._closed or time.monotonic() - self._flushed < self._flush_interval:
            return False
        self.flush()
        return True

    @property
    def message_count(self) -> int:
        return sum(self._counts)

    # ------------------------------------------------------------------ internals
    def _check_open(self) -> None:
        if self._file is None or self._closed:
            raise BagWriteError(self.path, 'writer is not open')

    def _io(self, what: str) -> _IoErrors:
        return _IoErrors(self.mcap_path, what)

    def _flush_file(self) -> None:
        assert self._file is not None
        self._file.flush()
        if self._syncer is not None:
            if self._syncer.error is not None:
                raise OSError(self._syncer.error.errno, f'fsync failed: {self._syncer.error.strerror}')
            self._syncer.request()
        elif self._fsync:
            os.fsync(self._file.fileno())
        self._flushed = time.monotonic()

    def _hand_over_statistics(self) -> None:
        """The counts and times of the messages written straight to the file, into the library's Statistics
        record (what its add_message would have counted), before it writes the summary."""
        stats = self._mcap._Writer__statistics
        stats.message_count = sum(self._counts)
        for cid, n in enumerate(self._counts):
            if n:
                stats.channel_message_counts[cid] = n
        if self._start is not None:
            stats.message_start_time, stats.message_end_time = self._start, self._end

    def _add_attachment(self, name: str, data: bytes, media_type: str) -> None:
        now = time.time_ns()
        self._mcap.add_attachment(create_time=now, log_time=now, name=name, media_type=media_type, data=data)

    def _bag_metadata(self) -> dict[str, Any]:
        """The rosbag2 BagMetadata mapping, keys in Jazzy's (yaml.hpp) order."""
        nmsgs = sum(self._counts)
        start = self._start if self._start is not None else 2**63 - 1
        duration = self._end - start if nmsgs else 0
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
                        'offered_qos_profiles': qos_v9(t.offered_qos),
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


class _IoErrors:
    """Turn OSError from the file under the mcap writer into BagWriteError naming the file."""

    def __init__(self, path: Path, what: str) -> None:
        self.path = path
        self.what = what

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if isinstance(exc, OSError):
            raise BagWriteError(self.path, f'{self.what}: {exc}') from exc
