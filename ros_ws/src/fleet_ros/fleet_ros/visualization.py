"""The pose, path and odometry a node publishes for RViz / Foxglove every ``visualization_period`` steps.

The leader and each vessel_sim publish ``pose`` (geometry_msgs/PoseStamped in
``world``: x, y and the yaw quaternion) and ``path`` (nav_msgs/Path, the trail
of the last ``path_length`` poses); a vessel_sim also publishes ``odom``
(nav_msgs/Odometry, twist in its body frame). A derived view, on VIS_QOS and
built as message objects; the exact values stay on the per-step topics
(:mod:`fleet_ros.wire`). With ``visualization_period`` 0 (the default) none of
these topics exists.
"""

from __future__ import annotations

import math
from typing import Any

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node

from .node_params import ParamSpec
from .qos import VIS_QOS
from .stamps import WORLD_FRAME, stamp_of
from .recording import recorded_publisher

Vec3 = tuple[float, float, float]

#: Poses a path keeps by default: the trail a vessel_sim publishes and each path of the live view's scene.
PATH_LENGTH = 2000

#: The parameters of a node that publishes a pose view (rows of its PARAMS table).
VISUALIZATION_PARAMS = (
    ParamSpec("visualization_period", 0, "publish pose and path every this many steps (0: off, no such topics)",
              0, 1000000),
    ParamSpec("path_length", PATH_LENGTH, "poses kept in the path trail", 1, 1000000, read_only=False),
)


def yaw_quaternion(psi: float) -> tuple[float, float]:
    """(z, w) of the unit quaternion of a rotation by psi about z (for PoseStamped)."""
    return math.sin(0.5 * psi), math.cos(0.5 * psi)


def odometry_msg(stamp_ns: int, eta: Vec3, v: Vec3, child_frame: str) -> Any:
    """nav_msgs/Odometry of a vessel stamped ``stamp_ns`` (t_k, or fleet time): pose in ``world`` (x, y, yaw quaternion), twist in the
    body frame ``child_frame`` (surge, sway, yaw rate), as REP 105 has it. A derived view for
    RViz / Foxglove / PlotJuggler; the exact state stays on eta and v. No covariance (zeros).
    """
    msg = Odometry()
    msg.header.stamp = stamp_of(stamp_ns, 1)
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = child_frame
    msg.pose.pose.position.x, msg.pose.pose.position.y = eta[0], eta[1]
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = yaw_quaternion(eta[2])
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = v[0], v[1]
    msg.twist.twist.angular.z = v[2]
    return msg


class PoseView:
    """``pose`` and ``path`` (and, given ``odom_child_frame``, ``odom``) of one node, every
    ``visualization_period`` steps (``values``: the node's declared parameters, VISUALIZATION_PARAMS among them)."""

    def __init__(self, node: Node, values: dict[str, Any], *, odom_child_frame: str | None = None) -> None:
        self.node = node
        self.period = int(values["visualization_period"])
        self.odom_child_frame = odom_child_frame
        if self.period:
            self.pub_pose = recorded_publisher(node, PoseStamped, "pose", VIS_QOS)
            self.pub_path = recorded_publisher(node, Path, "path", VIS_QOS)
            if odom_child_frame is not None:
                self.pub_odom = recorded_publisher(node, Odometry, "odom", VIS_QOS)
        self.path = Path()
        self.path.header.frame_id = WORLD_FRAME

    def publish(self, k: int, ns: int, eta: Vec3, v: Vec3 | None = None) -> None:
        """At step (or tick) ``k``, if it is one of every ``visualization_period``: the pose ``eta``
        stamped ``ns``, appended to the path (odom too, with the body velocity ``v``)."""
        vis = self.period
        if not vis or k % vis:
            return
        if self.odom_child_frame is not None:
            assert v is not None, "odom needs the body velocity"
            self.pub_odom.publish(odometry_msg(ns, eta, v, self.odom_child_frame))
        pose = PoseStamped()
        pose.header.stamp.sec, pose.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        pose.header.frame_id = WORLD_FRAME
        pose.pose.position.x, pose.pose.position.y = eta[0], eta[1]
        pose.pose.orientation.z, pose.pose.orientation.w = yaw_quaternion(eta[2])
        self.pub_pose.publish(pose)
        self.path.header.stamp = pose.header.stamp
        self.path.poses.append(pose)
        keep = int(self.node.get_parameter("path_length").value)
        if len(self.path.poses) > keep:
            del self.path.poses[: len(self.path.poses) - keep]
        self.pub_path.publish(self.path)
