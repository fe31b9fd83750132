"""Recording where each message is born (``run.py --recording parts``).

Every publisher of a fleet process whose topic the run records is a
:class:`RecordedPublisher`: it publishes, and writes the very bytes it
published into its process's own part, a rosbag2 bag (fleet_bag.BagWriter)
under ``<run>/parts/``. After the run fleet_bringup merges the parts into the
run's one bag (fleet_bag.merge_bags), so every reader sees one bag as with
the subscriber-based recorder. No recording traffic crosses the network, a
message is recorded when it is published (a slow link or a busy recorder
can no longer lose one), and the recorder's CPU is spread over the
processes that publish.

A part has no chunks: every message is handed to the operating system
before it is published, so a process killed mid-run (SIGKILL) has recorded
every message that left it (at most the messages of one callback more, which
it recorded and did not send). Within one callback of the per-tick path (a
node's tick, a controller's deadline, a delivery: :func:`hold_records`) the
records go to the OS together, in one write call, at the end of the callback
or before the first of them leaves the process, whichever is first (a write
call cost a vessel's process about 15 us, and its tick records about ten
messages); elsewhere each record is its own write call. The file is fsynced
every FLUSH_S, in a thread of the writer's own (the loop never waits for the disk), which bounds what
a crash of the machine itself could lose. The
merge reads the parts once and writes the run's chunked, indexed bag.
node_main opens the part
when the environment names it (PART_ENV) and closes it at exit; a process
started again (a respawn) writes a new part beside the old one.
"""

from __future__ import annotations

import os
import struct
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from fleet_bag import BagWriter, QosSpec
from fleet_bag.qos import Qos

from .stamps import type_name

#: The directory of this process's part (set per process by the supervisor).
PART_ENV = "FLEET_RECORD_PART"
#: "1" turns on the quiet_unmatched gate of RecordedPublisher (off by default: see its docstring).
QUIET_UNMATCHED_ENV = "FLEET_QUIET_UNMATCHED"
#: fsync period of a part [s]: what a crash of the machine (not of the process) could lose.
FLUSH_S = 0.5

_STAMP = struct.Struct("<iI")
_REL = {ReliabilityPolicy.RELIABLE: "reliable", ReliabilityPolicy.BEST_EFFORT: "best_effort"}
_DUR = {DurabilityPolicy.TRANSIENT_LOCAL: "transient_local", DurabilityPolicy.VOLATILE: "volatile"}
_HIST = {HistoryPolicy.KEEP_LAST: "keep_last", HistoryPolicy.KEEP_ALL: "keep_all"}


def qos_spec(profile: QoSProfile) -> Qos:
    """A QoS profile as the bag's offered_qos_profiles entry."""
    return QosSpec(
        reliability=_REL.get(profile.reliability, "reliable"),
        durability=_DUR.get(profile.durability, "volatile"),
        history=_HIST.get(profile.history, "keep_last"),
        depth=int(profile.depth),
    )


class Part:
    """This process's recording: one bag, the topics its publishers add, written as they publish."""

    def __init__(self, path: Path) -> None:
        self.path = path
        # fsynced in the writer's own thread: a disk busy with another process's writes once took 1.1-1.2 s for
        # it, in the tick of the loop that published (fleet_bag.writer, background_sync)
        self.writer = BagWriter(path, flush_interval_s=FLUSH_S, chunked=False, background_sync=True)
        self.writer.open()
        self._write = self.writer.write
        self._due = self.writer.flush_if_due
        self.topics: set[str] = set()
        #: hold() depth: while held, the records of this callback wait for release() (one write call)
        self.held = 0

    def add(self, topic: str, msgtype: str, qos: Qos) -> None:
        if topic not in self.topics:
            self.writer.add_topic(topic, msgtype, qos)
            self.topics.add(topic)

    def write(self, topic: str, data: bytes) -> None:
        """Record one published message; its log time is its stamp (the header's, or a Clock's clock)."""
        sec, nsec = _STAMP.unpack_from(data, 4)
        self._write(topic, sec * 1_000_000_000 + nsec, data)
        self._due()

    def hold(self) -> None:
        """The records written from now on go to the OS together at the matching :meth:`release`, or before
        a message leaves the process (:class:`RecordedPublisher`): one write call per callback (a vessel's
        tick records about ten messages) instead of one per message."""
        self.held += 1
        self.writer.hold()

    def release(self) -> None:
        self.held -= 1
        self.writer.release()

    def close(self) -> None:
        self.writer.close()


_part: Part | None = None


def free_part_path(base: Path) -> Path:
    """``base``, or ``base.1``, ``base.2``, ... for a process started again."""
    path, n = base, 0
    while path.exists():
        n += 1
        path = base.with_name(f"{base.name}.{n}")
    return path


def open_part(env: Mapping[str, str] = os.environ) -> Part | None:
    """Open this process's part if the environment names one (before any RecordedPublisher is made)."""
    global _part
    where = env.get(PART_ENV)
    if not where or _part is not None:
        return _part
    _part = Part(free_part_path(Path(where)))
    return _part


def close_part() -> None:
    """Finish this process's part (summary, metadata.yaml); a no-op without one."""
    global _part
    part, _part = _part, None
    if part is not None:
        part.close()


def current_part() -> Part | None:
    return _part


def hold_records() -> Part | None:
    """Hold this process's records for one callback (:meth:`Part.hold`); give the result to
    :func:`release_records` in a ``finally``. A no-op without a part."""
    part = _part
    if part is not None:
        part.hold()
    return part


def release_records(part: Part | None) -> None:
    if part is not None:
        part.release()


class RecordedPublisher:
    """A publisher that also records what it publishes in the process's part (when there is one).

    ``publish`` takes a message or its serialized bytes; without a part and
    without the gate below it is the plain rclpy publisher's. Anything else
    (``get_subscription_count``, ``wait_for_all_acked``, ...) is the rclpy
    publisher's.

    ``quiet_unmatched`` (the fleet's per-tick outputs, fleet_ros.stamped_io):
    until the writer matches its first reader it writes nothing to DDS, since
    nobody would receive it; it records as always and keeps the last ``depth``
    messages it did not send. At the first match (the DDS matched event) it
    writes those, oldest first, and from then on it publishes every message: so
    the writer's DDS history holds what it would have held without the gate, and
    a transient-local reader (the fleet's readers, the ros2 CLI and rosbag2 all
    are) gets it, also one that matches after the first reader. That first
    reader may be volatile: the live view (fleet_runtime.live_view) subscribes
    when a client connects, often before the fleet's own readers have matched,
    and a transient-local reader that matches after it must still get them (a
    lockstep quantizer waits for its vessel's step-0 eta, sent before any
    reader matched). A volatile reader that matches first receives those (at
    most ``depth``) older messages too. Why: recorded by parts, most
    of a vessel's outputs (e1, e2, thetahat, v, input_stamps, the q and alpha of
    a vessel without out-neighbours, every topic the on-board chain hands over
    by direct calls) have no reader, and each write cost the vessel's process
    about 15 us of CPU. Only for transient-local keep-last writers (a volatile
    writer's reader that matched a moment before the event would lose
    messages). Off unless ``FLEET_QUIET_UNMATCHED=1``.
    """

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: QoSProfile, *,
                 quiet_unmatched: bool = False) -> None:
        quiet = (quiet_unmatched and os.environ.get(QUIET_UNMATCHED_ENV, "0") == "1"
                 and qos.durability == DurabilityPolicy.TRANSIENT_LOCAL and qos.history == HistoryPolicy.KEEP_LAST)
        events = PublisherEventCallbacks(matched=self._on_matched) if quiet else None
        self.publisher = node.create_publisher(msg_type, topic, qos, event_callbacks=events)
        self.topic = self.publisher.topic_name
        self._part = _part
        #: quiet_unmatched: no reader matched yet; the messages not sent (the last ``depth``)
        self.unmatched = quiet
        self.unsent: deque[bytes] = deque(maxlen=max(int(qos.depth), 1))
        self._send: Callable[[bytes], None] = self.publisher.handle.publish_raw
        #: ``publish(msg)``: without a part the rclpy publisher's own (the plain path, no indirection)
        self.publish: Callable[[Any], None] = self.publisher.publish
        if self._part is not None:
            self._part.add(self.topic, type_name(msg_type), qos_spec(qos))
        if self._part is not None or quiet:
            self.publish = self._recorded(self._part)

    def _recorded(self, part: Part | None) -> Callable[[Any], None]:
        write = part.write if part is not None else None
        publish, send, topic, unsent = self.publisher.publish, self._send, self.topic, self.unsent

        def recorded_publish(msg: Any) -> None:
            if type(msg) is not bytes:  # a message object: rclpy serializes it (the hot paths send bytes)
                if write is None and not self.unmatched:
                    publish(msg)
                    return
                msg = serialize_message(msg)
            # recorded first: a process killed in between has recorded a message nobody received, never the
            # reverse, so its part holds every message that left it
            if write is not None:
                write(topic, msg)
            if self.unmatched:
                unsent.append(msg)
                return
            if part is not None and part.held:
                part.writer.write_held()
            send(msg)

        return recorded_publish

    def _on_matched(self, info: Any) -> None:
        """The writer's matched event: at its first reader, write what it kept (whatever that reader's
        durability: a transient-local reader may match after a volatile one, and gets it from the history)."""
        if not self.unmatched or info.current_count <= 0:
            return
        self.unmatched = False
        for data in self.unsent:
            self._send(data)
        self.unsent.clear()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.publisher, name)


def recorded_publisher(node: Node, msg_type: Any, topic: str, qos: QoSProfile, *,
                       quiet_unmatched: bool = False) -> RecordedPublisher:
    """``node.create_publisher``, recorded where the message is born (see the module docstring);
    ``quiet_unmatched``: see :class:`RecordedPublisher`."""
    return RecordedPublisher(node, msg_type, topic, qos, quiet_unmatched=quiet_unmatched)
