"""leader_node: publishes p0(t_k) and p0_dot(t_k) at the start of each step.

Lockstep mode: on ``/lockstep/tick`` for step k it publishes ``p0`` and
``p0_dot`` stamped t_k, exact values of the configured trajectory
(INTERPRETATION section 6).

Free-running mode (``timing.mode: free``): on each tick of its own timer it
publishes p0(t), p0_dot(t) at the tick's fleet time t, stamped t, when the
communication policy's rules let them out (``communication.p0.*``,
``communication.p0_dot.*``, fleet_core.communication; the tick of t is
t // T; under ``paper`` every tick); p0(0) is published before the start
(under ``reliability: best_effort`` repeated every PRESTART_REPEAT_S until
the start, since nothing latches it). In lockstep it publishes every step and
the controllers apply the rules as receivers. While the parameter ``silent`` is true it
publishes nothing (a leader that goes quiet, for fault studies:
``ros2 param set /leader/leader silent true``).
"""

from __future__ import annotations

from geometry_msgs.msg import TwistStamped, Vector3Stamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from fleet_core.leader import TRAJECTORY_PARAMS
from fleet_core.params import communication_from_parameters, leader_from_parameters
from fleet_core.simulator import sample_time
from fleet_core.timing import ns_to_seconds
from fleet_ros.stamps import lockstep_step
from fleet_ros.free_ticker import FreeTicker, clock_of, horizon_of, is_free, timing_params
from fleet_ros.stamped_io import GatedOut, StampedOut, subscribe_stamped
from fleet_ros.wire import clock_wire
from fleet_ros.node_main import main_for
from fleet_ros.node_params import COMMON_PARAMS, ParamSpec, build_config, communication_params, declare
from fleet_ros.prestart import PrestartRepeat
from fleet_ros.qos import FREE_QOS, INPUT_QOS, STEP_QOS, event_qos
from fleet_ros.visualization import VISUALIZATION_PARAMS, PoseView
from fleet_ros.topics import TICK_TOPIC

PARAMS = COMMON_PARAMS + (
    *ParamSpec.of(TRAJECTORY_PARAMS),  # trajectory.kind and every kind's own (fleet_core.leader.TRAJECTORY_KINDS)
    *VISUALIZATION_PARAMS,
    ParamSpec("silent", False, "free mode: publish nothing while true (fault injection: a leader that goes quiet)",
              read_only=False),
    *communication_params(),
    *timing_params(),
)


class LeaderNode(Node):
    """The leader: p0 and p0_dot on each tick."""

    def __init__(self, *, node_name: str = "leader", namespace: str | None = None) -> None:
        super().__init__(node_name, namespace=namespace)
        values = declare(self, PARAMS)
        self.trajectory = build_config(self, leader_from_parameters, values)
        self.period = float(values["control_period"])
        self.period_ns = round(self.period * 1e9)
        self.free = bool(build_config(self, is_free, values))
        self.policy = build_config(self, communication_from_parameters, values)
        qos = event_qos(self.policy.reliability, FREE_QOS)[0] if self.free else STEP_QOS
        self.out_p0 = StampedOut(self, Vector3Stamped, "p0", qos, self.period_ns)
        self.out_p0_dot = StampedOut(self, TwistStamped, "p0_dot", qos, self.period_ns)
        self.view = PoseView(self, values)
        self.next_k = 0
        if self.free:
            self.gated = (GatedOut(self.out_p0, self.policy.p0, self.period),
                          GatedOut(self.out_p0_dot, self.policy.p0_dot, self.period))
            self.ticker = FreeTicker(self, clock_of(values), self.on_free_tick, horizon_ns=horizon_of(values))
            self.publish_at(0)
            self.prestart = PrestartRepeat(self, self.ticker.fleet, self.policy.reliability,
                                           [self.out_p0, self.out_p0_dot])
        else:
            self.sub_tick = subscribe_stamped(self, Clock, TICK_TOPIC, INPUT_QOS, self.on_tick,
                                              lambda reason: self.get_logger().error(f"ignored {reason}"),
                                              wire=clock_wire())

    def on_free_tick(self, t_ns: int) -> None:
        if not self.get_parameter("silent").value:
            self.publish_at(t_ns)

    def on_tick(self, stamp_ns: int, _values: tuple[float, ...]) -> None:
        k = lockstep_step(stamp_ns, self.period_ns, "tick", self.get_logger().error, current=self.next_k, exact=True)
        if k is None:
            return
        self.next_k += 1
        self.publish_at(k * self.period_ns, sample_time(k, self.period))

    def publish_at(self, ns: int, t: float | None = None) -> None:
        """p0 and p0_dot at time t [s] (default: ns as seconds), stamped ns."""
        if t is None:
            t = ns_to_seconds(ns)
        k = self.next_k - 1 if not self.free else self.ticker.ticks
        p0 = self.trajectory.p0(t)
        p0_dot = self.trajectory.p0_dot(t)
        if self.free:
            self.gated[0].offer(ns, p0)
            self.gated[1].offer(ns, p0_dot)
        else:
            self.out_p0.publish_at(ns, p0)
            self.out_p0_dot.publish_at(ns, p0_dot)
        self.view.publish(k, ns, p0)


main = main_for(LeaderNode)


if __name__ == "__main__":
    main()
