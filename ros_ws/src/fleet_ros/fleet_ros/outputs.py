"""Publishers of the fleet's stamped 3-vectors, each reusing one message object.

Building a stamped message from scratch costs more in rclpy than publishing
it; a publisher here keeps one message, writes the stamp and the three
values into it and publishes (rclpy serializes on publish, so reuse is safe).
The field layouts are the ones of :mod:`fleet_ros.convert` and the topic table.
"""

from __future__ import annotations

from typing import Any

from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped, WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile

from .convert import WORLD_FRAME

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
        if msg_type is Vector3Stamped:
            v = self.msg.vector
            self._slots = (v, "x", v, "y", v, "z")
        elif msg_type is TwistStamped:
            t = self.msg.twist
            self._slots = (t.linear, "x", t.linear, "y", t.angular, "z")
        elif msg_type is AccelStamped:
            a = self.msg.accel
            self._slots = (a.linear, "x", a.linear, "y", a.angular, "z")
        elif msg_type is WrenchStamped:
            w = self.msg.wrench
            self._slots = (w.force, "x", w.force, "y", w.torque, "z")
        else:  # pragma: no cover - programming error
            raise TypeError(f"unsupported message type {msg_type}")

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
