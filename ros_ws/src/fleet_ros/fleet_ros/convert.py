"""Stamps <-> step indices, and the messages the nodes still build as objects.

Every value crosses a topic as a float64 field, so the conversion is exact:
this is what makes the distributed run bit-identical to the in-process one.
The per-step values travel as serialized CDR (:mod:`fleet_ros.wire`); which
field holds which value is :mod:`fleet_core.layouts` (the one table).
Stamps are integer nanoseconds ``k * period_ns`` (sim time t_k).
"""

from __future__ import annotations

import math
from typing import Any

from builtin_interfaces.msg import Time

from fleet_core.errors import FleetError

Vec3 = tuple[float, float, float]

WORLD_FRAME = "world"


class MessageError(FleetError, ValueError):
    """A received message is malformed (non-finite values, bad stamp)."""


def stamp_of(k: int, period_ns: int) -> Time:
    ns = k * period_ns
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def step_of_ns(ns: int, period_ns: int) -> int:
    """Step index of a stamp [ns]; raises MessageError if it is not a multiple of T."""
    k, rem = divmod(ns, period_ns)
    if rem:
        raise MessageError(f"stamp {ns // 1_000_000_000}.{ns % 1_000_000_000:09d} is not a multiple of the control period")
    return k


def type_name(msg_type: Any) -> str:
    """``pkg/msg/Name`` of a generated message class (e.g. geometry_msgs/msg/Vector3Stamped)."""
    return f"{msg_type.__module__.split('.', 1)[0]}/msg/{msg_type.__name__}"


def yaw_quaternion(psi: float) -> tuple[float, float]:
    """(z, w) of the unit quaternion of a rotation by psi about z (for PoseStamped)."""
    return math.sin(0.5 * psi), math.cos(0.5 * psi)


def odometry_msg(stamp_ns: int, eta: Vec3, v: Vec3, child_frame: str) -> Any:
    """nav_msgs/Odometry of a vessel stamped ``stamp_ns`` (t_k, or fleet time): pose in ``world`` (x, y, yaw quaternion), twist in the
    body frame ``child_frame`` (surge, sway, yaw rate), as REP 105 has it. A derived view for
    RViz / Foxglove / PlotJuggler; the exact state stays on eta and v. No covariance (zeros).
    """
    from nav_msgs.msg import Odometry

    msg = Odometry()
    msg.header.stamp = stamp_of(stamp_ns, 1)
    msg.header.frame_id = WORLD_FRAME
    msg.child_frame_id = child_frame
    msg.pose.pose.position.x, msg.pose.pose.position.y = eta[0], eta[1]
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = yaw_quaternion(eta[2])
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = v[0], v[1]
    msg.twist.twist.angular.z = v[2]
    return msg

