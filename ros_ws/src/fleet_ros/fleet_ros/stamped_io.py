"""Publishers and subscriptions of the fleet's stamped values, on serialized CDR.

A publisher here writes the stamp and the values into the bytes of its
message type (:mod:`fleet_ros.wire`) and publishes those; a subscription
takes the bytes (``raw=True``) and reads them back: no message object is
built on either side, which halves rclpy's cost per message. Which field
gets which value is :mod:`fleet_core.layouts`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile

from fleet_core.communication import EventGate, EventRule
from fleet_core._validate import Vec3

from .stamps import WORLD_FRAME, MessageError
from .delay import subscribe
from .wire import StampedWire, layout_wire, named_wire
from .recording import hold_records, recorded_publisher, release_records

class StampedOut:
    """Publishes (stamp, values) on one topic through a :class:`StampedWire`."""

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: QoSProfile, period_ns: int,
                 frame: str = WORLD_FRAME, *, wire: StampedWire | None = None) -> None:
        self.wire = wire or layout_wire(msg_type, frame)
        # quiet until a reader matches (recording.RecordedPublisher): most per-tick outputs have none
        self.publisher = recorded_publisher(node, self.wire.msg_type, topic, qos, quiet_unmatched=True)
        self._publish = self.publisher.publish
        self._encode = self.wire.encode
        self.period_ns = period_ns
        #: the bytes of the last message published (fleet_ros.prestart re-sends them)
        self.last: Any = None
        #: in-process readers of what is published (fleet_runtime.chain: a vessel's nodes on board), called
        #: with (stamp, values) after each publish_at: what a subscription would have decoded, without the hop
        self.taps: list[Callable[[int, Sequence[float]], None]] = []

    def publish(self, k: int, value: Sequence[float]) -> None:
        """Publish ``value`` stamped t_k (lockstep: stamps are whole periods)."""
        self._publish(self._encode(k * self.period_ns, value))

    def publish_at(self, ns: int, value: Sequence[float]) -> None:
        """Publish ``value`` stamped ``ns`` nanoseconds (free-running mode: fleet time)."""
        self.last = data = self._encode(ns, value)
        self._publish(data)
        for tap in self.taps:
            tap(ns, value)


class GatedOut:
    """A :class:`StampedOut` behind an :class:`~fleet_core.communication.EventGate` (free-running): each tick's
    value is offered, and published only when the rule sends it; the tick of fleet time t is t // T."""

    def __init__(self, out: StampedOut, rule: EventRule, period: float) -> None:
        self.out = out
        self.gate = EventGate(rule, period)

    def offer(self, ns: int, value: Vec3) -> None:
        """The sender has ``value`` at fleet time ``ns``: publish it, stamped ``ns``, if its rule sends it."""
        gate = self.gate
        gate.offer(ns // self.out.period_ns, value)
        if gate.sent:
            self.out.publish_at(ns, value)


class Unpublished:
    """Stands in for the StampedOut of a derived value that the run does not publish (``publish_derived``
    false): the node computes it anyway (the control law needs it) and hands it here, where it ends."""

    def publish(self, k: int, value: Sequence[float]) -> None:
        pass

    def publish_at(self, ns: int, value: Sequence[float]) -> None:
        pass


class NamedOut(StampedOut):
    """Publishes (stamp, named values) of a named quantity of fleet_core.layouts (a JointState:
    ``name`` from the layout table, ``position`` = the values, float64 so they cross exactly)."""

    def __init__(self, node: Node, leaf: str, qos: QoSProfile, period_ns: int) -> None:
        wire = named_wire(leaf)
        super().__init__(node, wire.msg_type, leaf, qos, period_ns, wire=wire)


def subscribe_stamped(node: Node, msg_type: Any, topic: str, qos: QoSProfile,
                      callback: Callable[[int, tuple[float, ...]], None],
                      on_error: Callable[[str], None], *, frame: str = WORLD_FRAME,
                      wire: StampedWire | None = None, delayed: bool = False) -> Any:
    """Subscribe to ``topic``; ``callback(stamp_ns, values)`` per valid message, ``on_error(reason)`` otherwise
    (a malformed or non-finite message; the reason starts "message on <topic>: ").
    ``frame``: the frame_id the publisher writes (its messages then take the wire's fast path).
    ``delayed``: through the emulated receive delay of fleet_ros.delay, when one is configured (the
    controllers' inputs: what a controller receives from the network)."""
    wire = wire or layout_wire(msg_type, frame)
    decode = wire.decode
    what = f"message on {topic}"  # once, not per message

    def on_message(data: bytes) -> None:
        try:
            ns, values = decode(data, what)
        except MessageError as exc:
            on_error(str(exc))
            return
        part = hold_records()  # what the delivery makes the node publish (a tick), in one write call
        try:
            callback(ns, values)
        finally:
            release_records(part)

    if delayed:
        return subscribe(node, wire.msg_type, topic, on_message, qos, raw=True)
    return node.create_subscription(wire.msg_type, topic, on_message, qos, raw=True)
