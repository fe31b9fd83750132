"""plant_adapter: an outside plant's nav_msgs/Odometry as the fleet's eta, vbar and v (docs/plant_contract.md).

A follower whose plant is an outside program (a Gazebo / VRX bridge, a real
boat's navigation, a simulator of one's own; the scenario's ``plant:``
field) runs this node in the follower's namespace instead of vessel_sim. It
subscribes the plant's state, ``odom_topic`` (default ``plant/odom``:
position and orientation in ``world``, twist in ``{ns}/base_link``, REP-103 /
105), converts each sample once (:func:`fleet_core.odometry.state_of_odometry`:
yaw from the quaternion, unwrapped against the previous sample, vbar = J(psi) v)
and publishes ``eta``, ``vbar`` and ``v`` exactly as the built-in plant does
in the free-running mode, so the quantizer and the controller are unchanged.

Stamps (``stamps``): ``system`` (default) -- the plant stamps its samples
with the system clock (ROS time without use_sim_time), the adapter turns them
into fleet time by subtracting the instant of ``/fleet/start``; ``fleet`` --
the plant stamps fleet time itself; ``receipt`` -- the stamps are ignored and
each sample is stamped with the fleet time of its arrival (a plant on its own
simulated clock). Before the start the first sample is published stamped 0
(the built-in plant's initial state); after it, every sample newer than the
last published and not past the run's end, in fleet time. Samples in other
frames, non-finite ones, older ones or ones past the end are dropped and
counted (logged once a second). Only the free-running mode: an outside plant has no part in the
lockstep's step handshake.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from geometry_msgs.msg import TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from fleet_core.errors import PlantError
from fleet_core.odometry import STAMP_SOURCES, state_of_odometry
from fleet_core.scenario_sections import ADAPTER_PARAMS
from fleet_ros.free_ticker import FleetTime, horizon_of, is_free, timing_params
from fleet_ros.node_main import main_for
from fleet_ros.node_params import COMMON_PARAMS, PUBLISH_DERIVED, ConfigError, ParamSpec, declare
from fleet_ros.qos import FREE_QOS
from fleet_ros.stamped_io import StampedOut, Unpublished
from fleet_ros.stamps import time_ns_of

PARAMS = COMMON_PARAMS + (
    *ParamSpec.of(ADAPTER_PARAMS),  # odom_topic, stamps, frame_id, child_frame_id (fleet_core.scenario_sections)
    PUBLISH_DERIVED,
    *timing_params(clocked=False),
)

#: Best effort, volatile: it matches any publisher (a reliable or best-effort, volatile or latched
#: Odometry stream); only the newest samples matter, so a small history.
ODOM_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
                      history=HistoryPolicy.KEEP_LAST, depth=10)


class PlantAdapterNode(Node):
    """The adapter of one follower's outside plant; see the module docstring."""

    def __init__(self, *, node_name: str = "plant_adapter", namespace: str | None = None) -> None:
        super().__init__(node_name, namespace=namespace)
        values = declare(self, PARAMS)
        fqn = self.get_fully_qualified_name()
        try:
            free = is_free(values)
        except ValueError as exc:
            raise ConfigError(f"{fqn}: {exc}") from exc
        if not free:
            raise ConfigError(f"{fqn}: timing.mode: an outside plant runs only in the free-running mode "
                              "(it has no part in the lockstep's step handshake)")
        self.stamps = str(values["stamps"])
        if self.stamps not in STAMP_SOURCES:
            raise ConfigError(f"{fqn}: stamps: expected one of {', '.join(STAMP_SOURCES)}, got {self.stamps!r}")
        ns = self.get_namespace().strip("/")
        self.frame = str(values["frame_id"])
        self.child_frame = str(values["child_frame_id"]) or (f"{ns}/base_link" if ns else "base_link")
        self.horizon_ns = horizon_of(values)
        self.period_ns = round(float(values["control_period"]) * 1e9)
        self.psi: float | None = None  # the unwrapped psi of the previous sample
        self.last_ns = -1  # fleet time of the last sample published
        self.published = 0
        self.dropped: dict[str, int] = {}
        self.out_eta = StampedOut(self, Vector3Stamped, "eta", FREE_QOS, self.period_ns)
        self.out_vbar = StampedOut(self, TwistStamped, "vbar", FREE_QOS, self.period_ns)
        # v in the fleet's name of the body frame, as vessel_sim writes it (the plant may name it otherwise)
        body = f"{ns}/base_link" if ns else "base_link"
        self.out_v: StampedOut | Unpublished = (StampedOut(self, TwistStamped, "v", FREE_QOS, self.period_ns, body)
                                                if values["publish_derived"] else Unpublished())
        self.free = True  # always free-running (refused above otherwise): its container may chain it
        #: on board (fleet_runtime.chain): each published sample handed to the quantizer by a direct call
        self.sample_sink: Callable[[int, tuple[float, ...], tuple[float, ...]], None] | None = None
        self.fleet = FleetTime(self)
        self.sub_odom = self.create_subscription(Odometry, str(values["odom_topic"]), self.on_odom, ODOM_QOS)
        self.report = self.create_timer(1.0, self.report_drops)
        self.finished = False
        self.exit_status = 0

    def _drop(self, why: str) -> None:
        self.dropped[why] = self.dropped.get(why, 0) + 1

    def fleet_stamp(self, msg: Any) -> int | None:
        """The sample's fleet time [ns]; None before the start (the first sample is then the one at 0)."""
        if not self.fleet.started:
            return 0 if self.last_ns < 0 else None
        if self.stamps == "receipt":
            return self.fleet.now()
        stamp = time_ns_of(msg.header.stamp)
        return stamp if self.stamps == "fleet" else self.fleet.of_system(stamp)

    def on_odom(self, msg: Any) -> None:
        if msg.header.frame_id != self.frame or msg.child_frame_id != self.child_frame:
            self._drop(f"frames {msg.header.frame_id!r} / {msg.child_frame_id!r}, expected {self.frame!r} / "
                       f"{self.child_frame!r}")
            return
        t_ns = self.fleet_stamp(msg)
        if t_ns is None:  # before the start, after the first sample: expected, not counted
            return
        if t_ns <= self.last_ns:
            self._drop("before fleet time 0" if t_ns <= 0 else "not newer than the last sample")
            return
        if t_ns > min(self.horizon_ns, self.fleet.stop_ns):
            self._drop("after the end of the run")
            return
        p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
        try:
            eta, v, vbar = state_of_odometry((p.x, p.y, p.z), (q.x, q.y, q.z, q.w),
                                             (tw.linear.x, tw.linear.y, tw.angular.z), self.psi)
        except PlantError as exc:
            self._drop(str(exc))
            return
        self.psi = eta[2]
        self.last_ns = t_ns
        self.out_v.publish_at(t_ns, v)
        self.out_eta.publish_at(t_ns, eta)
        self.out_vbar.publish_at(t_ns, vbar)
        self.published += 1
        if self.sample_sink is not None:
            self.sample_sink(t_ns, eta, vbar)

    def report_drops(self) -> None:
        if self.dropped:
            self.get_logger().warning("dropped odometry samples: " + "; ".join(
                f"{n} x {why}" for why, n in sorted(self.dropped.items())))
            self.dropped.clear()

    def close(self) -> None:
        self.get_logger().info(f"published {self.published} samples of the outside plant")


main = main_for(PlantAdapterNode)


if __name__ == "__main__":
    main()
