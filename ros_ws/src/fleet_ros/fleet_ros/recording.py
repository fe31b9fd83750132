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

A part has no chunks: every message is handed to the operating system as
it is written (one write call, about 3 us), before it is published, so a
process killed mid-run (SIGKILL) has recorded every message that left it (at
most one more, which it recorded and did not send); the file is fsynced
every FLUSH_S, which bounds what a crash of the machine itself could lose. The
merge reads the parts once and writes the run's chunked, indexed bag.
node_main opens the part
when the environment names it (PART_ENV) and closes it at exit; a process
started again (a respawn) writes a new part beside the old one.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message

from fleet_bag import BagWriter, QosSpec
from fleet_bag.qos import Qos

from .stamps import type_name

#: The directory of this process's part (set per process by the supervisor).
PART_ENV = "FLEET_RECORD_PART"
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
        self.writer = BagWriter(path, flush_interval_s=FLUSH_S, chunked=False)
        self.writer.open()
        self._write = self.writer.write
        self._due = self.writer.flush_if_due
        self.topics: set[str] = set()

    def add(self, topic: str, msgtype: str, qos: Qos) -> None:
        if topic not in self.topics:
            self.writer.add_topic(topic, msgtype, qos)
            self.topics.add(topic)

    def write(self, topic: str, data: bytes) -> None:
        """Record one published message; its log time is its stamp (the header's, or a Clock's clock)."""
        sec, nsec = _STAMP.unpack_from(data, 4)
        self._write(topic, sec * 1_000_000_000 + nsec, data)
        self._due()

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


class RecordedPublisher:
    """A publisher that also records what it publishes in the process's part (when there is one).

    ``publish`` takes a message or its serialized bytes; without a part it is
    the plain rclpy publisher's. Anything else (``get_subscription_count``,
    ``wait_for_all_acked``, ...) is the rclpy publisher's.
    """

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: QoSProfile) -> None:
        self.publisher = node.create_publisher(msg_type, topic, qos)
        self.topic = self.publisher.topic_name
        self._part = _part
        #: ``publish(msg)``: without a part the rclpy publisher's own (the plain path, no indirection)
        self.publish: Callable[[Any], None] = self.publisher.publish
        if self._part is not None:
            self._part.add(self.topic, type_name(msg_type), qos_spec(qos))
            self.publish = self._recorded(self._part)

    def _recorded(self, part: Part) -> Callable[[Any], None]:
        write, publish, topic = part.write, self.publisher.publish, self.topic

        def recorded_publish(msg: Any) -> None:
            data = msg if isinstance(msg, bytes) else serialize_message(msg)
            # recorded first: a process killed in between has recorded a message nobody received, never the
            # reverse, so its part holds every message that left it
            write(topic, data)
            publish(data)

        return recorded_publish

    def __getattr__(self, name: str) -> Any:
        return getattr(self.publisher, name)


def recorded_publisher(node: Node, msg_type: Any, topic: str, qos: QoSProfile) -> RecordedPublisher:
    """``node.create_publisher``, recorded where the message is born (see the module docstring)."""
    return RecordedPublisher(node, msg_type, topic, qos)
