"""Publishers of the fleet's stamped 3-vectors, each reusing one message object.

Building a stamped message from scratch costs more in rclpy than publishing
it; a publisher here keeps one message, writes the stamp and the three
values into it and publishes (rclpy serializes on publish, so reuse is safe).
Which field gets which value is :mod:`fleet_core.layouts`.
"""

from __future__ import annotations

from operator import attrgetter
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile

from fleet_core.layouts import FOLLOWER_QUANTITIES, LAYOUTS

from .convert import WORLD_FRAME, type_name

Vec3 = tuple[float, float, float]


class StampedOut:
    """Publishes (stamp t_k, 3-vector) on one topic of one message type."""

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: QoSProfile, period_ns: int,
                 frame: str = WORLD_FRAME) -> None:
        self.publisher = node.create_publisher(msg_type, topic, qos)
        self.msg = msg_type()
        self.msg.header.frame_id = frame
        self._stamp = self.msg.header.stamp
        self.period_ns = period_ns
        layout = LAYOUTS.get(type_name(msg_type))
        if layout is None:  # pragma: no cover - programming error
            raise TypeError(f"unsupported message type {msg_type}")
        slots: list[Any] = []
        for path in layout.fields:  # e.g. twist.linear.x -> (msg.twist.linear, "x")
            parent, _, leaf = path.rpartition(".")
            slots += [attrgetter(parent)(self.msg), leaf]
        self._slots = tuple(slots)

    def publish(self, k: int, value: Vec3) -> None:
        """Publish ``value`` stamped t_k (lockstep: stamps are whole periods)."""
        self.publish_at(k * self.period_ns, value)

    def publish_at(self, ns: int, value: Vec3) -> None:
        """Publish ``value`` stamped ``ns`` nanoseconds (free-running mode: fleet time)."""
        stamp = self._stamp
        stamp.sec = ns // 1_000_000_000
        stamp.nanosec = ns % 1_000_000_000
        a, an, b, bn, c, cn = self._slots
        setattr(a, an, value[0])
        setattr(b, bn, value[1])
        setattr(c, cn, value[2])
        self.publisher.publish(self.msg)


class NamedOut:
    """Publishes (stamp t_k, named values) of a named quantity of fleet_core.layouts (a JointState).

    ``name`` is set once from the layout table; each publish writes the stamp and
    ``position`` (float64[], so the values cross exactly).
    """

    def __init__(self, node: Node, leaf: str, qos: QoSProfile, period_ns: int) -> None:
        from sensor_msgs.msg import JointState

        quantity = FOLLOWER_QUANTITIES[leaf]
        if not quantity.named:  # pragma: no cover - programming error
            raise TypeError(f"{leaf} is not a named quantity")
        self.publisher = node.create_publisher(JointState, leaf, qos)
        self.msg = JointState()
        self.msg.name = list(quantity.values)
        self._stamp = self.msg.header.stamp
        self.period_ns = period_ns

    def publish(self, k: int, value: tuple[float, ...]) -> None:
        """Publish ``value`` (in the order of the names) stamped t_k."""
        self.publish_at(k * self.period_ns, value)

    def publish_at(self, ns: int, value: tuple[float, ...]) -> None:
        """Publish ``value`` stamped ``ns`` nanoseconds (free-running mode: fleet time)."""
        self._stamp.sec = ns // 1_000_000_000
        self._stamp.nanosec = ns % 1_000_000_000
        self.msg.position = list(value)
        self.publisher.publish(self.msg)
