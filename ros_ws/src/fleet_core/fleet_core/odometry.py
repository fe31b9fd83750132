"""An outside plant's state sample (nav_msgs/Odometry) as the fleet's eta, v and vbar.

The plant contract (docs/plant_contract.md) has an outside plant publish its
state as REP-103/105 odometry: position and orientation in the world frame,
twist in the body frame ``{ns}/base_link``. The fleet's controllers read the
pose eta = (x, y, psi) with psi unwrapped (continuous, not folded into
(-pi, pi]) and the Earth-frame velocity vbar = J(psi) v of eq. (2). This
module is that conversion, once, as pure functions on floats:

* :func:`yaw_of_quaternion`: psi of a unit (or any non-zero) quaternion, in
  (-pi, pi]: the rotation about z of the ZYX (yaw-pitch-roll) reading; a
  surface vessel's roll and pitch do not enter eta;
* :func:`unwrap_yaw`: the representative of a wrapped yaw that is nearest the
  previous unwrapped sample (continuous unwrapping: a heading that turns
  through pi keeps growing instead of jumping by 2 pi);
* :func:`state_of_odometry`: (eta, v, vbar) of one sample, vbar by the same
  kernel the built-in plant uses (:func:`fleet_core.vessel.earth_velocity_kernel`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ._validate import Vec3
from .errors import PlantError
from .vessel import earth_velocity_kernel

TWO_PI = 2.0 * math.pi
#: What an outside plant's header.stamp is (the adapter's ``stamps``): the system clock, fleet time, or
#: nothing to use (the sample is stamped on arrival).
STAMP_SOURCES = ("system", "fleet", "receipt")


def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> float:
    """psi [rad] in (-pi, pi] of the quaternion (x, y, z, w) (ZYX Euler angles: the yaw).

    ``atan2(2 (w z + x y), w^2 + x^2 - y^2 - z^2)``: both arguments are
    quadratic in the quaternion, so a quaternion that is not exactly of unit
    length gives the same yaw.

    Raises:
        PlantError: a non-finite or zero quaternion.
    """
    if not all(math.isfinite(c) for c in (x, y, z, w)):
        raise PlantError(f"orientation: quaternion (x, y, z, w) = ({x}, {y}, {z}, {w}) is not finite")
    if x * x + y * y + z * z + w * w == 0.0:
        raise PlantError("orientation: the zero quaternion is no rotation")
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def unwrap_yaw(previous: float | None, yaw: float) -> float:
    """The angle ``yaw + 2 pi n`` nearest ``previous`` (``yaw`` itself for the first sample, ``previous`` None).

    Correct as long as the heading turns less than pi between two samples
    (at 100 Hz: below 314 rad/s).
    """
    if previous is None:
        return yaw
    return previous + math.remainder(yaw - previous, TWO_PI)


def state_of_odometry(position: Sequence[float], orientation: Sequence[float], body_twist: Sequence[float],
                      previous_psi: float | None) -> tuple[Vec3, Vec3, Vec3]:
    """(eta, v, vbar) of one odometry sample.

    Args:
        position: (x [m], y [m], z) in the world frame; z is not used.
        orientation: quaternion (x, y, z, w) of the body in the world frame.
        body_twist: (surge [m/s], sway [m/s], yaw rate [rad/s]) in the body frame
            (twist.linear.x, twist.linear.y, twist.angular.z).
        previous_psi: the unwrapped psi of the previous sample (None for the first).

    Returns:
        eta = (x, y, psi unwrapped), v = body_twist, vbar = J(psi) v.

    Raises:
        PlantError: a non-finite position or twist, a bad quaternion, or a wrong length.
    """
    if len(position) < 2 or len(orientation) != 4 or len(body_twist) != 3:
        raise PlantError(f"expected position (x, y[, z]), orientation (x, y, z, w) and twist (u, v, r), got "
                         f"{len(position)}, {len(orientation)} and {len(body_twist)} numbers")
    x, y = float(position[0]), float(position[1])
    v = (float(body_twist[0]), float(body_twist[1]), float(body_twist[2]))
    if not all(math.isfinite(c) for c in (x, y, *v)):
        raise PlantError(f"position ({x}, {y}) or twist {v} is not finite")
    qx, qy, qz, qw = (float(c) for c in orientation)
    psi = unwrap_yaw(previous_psi, yaw_of_quaternion(qx, qy, qz, qw))
    return (x, y, psi), v, earth_velocity_kernel(psi, v)

