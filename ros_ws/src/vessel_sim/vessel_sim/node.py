"""vessel_sim: the plant of one follower (eq. 1) as a ROS 2 node.

It holds the true state (eta, v) at t_k. On ``tau`` stamped t_k it integrates
[t_k, t_k + T] under that tau (zero-order hold) and publishes ``eta``,
``vbar`` and ``v`` stamped t_(k+1); the initial state t_0 is published at
start. It has no clock of its own: the lockstep sets its pace.
"""

from __future__ import annotations

from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node

from fleet_core.integrators import integrate_period
from fleet_core.params import PlantConfig, plant_from_parameters
from fleet_core.simulator import sample_time
from fleet_core.errors import DivergenceError
from fleet_core.vessel import earth_velocity_kernel, require_finite_state
from fleet_ros.convert import MessageError, from_wrench, odometry_msg, stamp_of, step_of, yaw_quaternion
from fleet_ros.outputs import StampedOut
from fleet_ros.node_support import COMMON_PARAMS, ParamSpec, build_config, declare, main_for, sinusoid_params
from fleet_ros.qos import INPUT_QOS, STEP_QOS, VIS_QOS

PARAMS = COMMON_PARAMS + (
    ParamSpec("M", [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
              "inertia matrix M row-major (Table 1) [kg, kg m, kg m^2]; symmetric positive definite"),
    ParamSpec("coriolis", [1.0, 0.0, 1.0], "(l1, l2, l3) of C(v): c1 = l1 v2 + l2 r, c2 = l3 v1"),
    ParamSpec("damping.d11", [0.0, 0.0], "(a0, a1): Gamma_11 = a0 + a1 v1 (Table 2)"),
    ParamSpec("damping.d", [0.0, 0.0, 0.0], "(b0, b1, b2): Gamma_22..33 = b0 + b1 v2 + b2 r (Table 2)"),
    ParamSpec("theta", 0.0, "true damping scale theta, D(v) = theta Gamma(v) (unknown to the controller)", -1e12, 1e12),
    ParamSpec("initial.eta", [0.0, 0.0, 0.0], "eta(0) = (x [m], y [m], psi [rad])"),
    ParamSpec("initial.v", [0.0, 0.0, 0.0], "v(0) body velocity (surge [m/s], sway [m/s], yaw rate [rad/s])"),
    ParamSpec("integrator.method", "rk4", "rk4 (fixed step, default) or dop853 (scipy reference)"),
    ParamSpec("integrator.substeps", 1, "RK4 substeps per control period", 1, 100000),
    ParamSpec("integrator.rtol", 1e-10, "DOP853 relative tolerance", 1e-14, 1e-2),
    ParamSpec("disturbance.kind", "none", "none or sinusoid: xi(t) as a sum of sinusoids per component"),
    *sinusoid_params("disturbance", "m/s^2 or rad/s^2"),
    ParamSpec("visualization_period", 0, "publish pose and path every this many steps (0: off, no such topics)",
              0, 1000000),
    ParamSpec("path_length", 2000, "poses kept in the path trail", 1, 1000000, read_only=False),
)


class VesselSimNode(Node):
    """Plant of one follower; see the module docstring."""

    def __init__(self, *, node_name: str = "vessel_sim", namespace: str | None = None) -> None:
        super().__init__(node_name, namespace=namespace)
        values = declare(self, PARAMS)
        self.config: PlantConfig = build_config(self, plant_from_parameters, values)
        self.period = self.config.control_period
        self.period_ns = round(self.period * 1e9)
        self.state = tuple(self.config.eta0) + tuple(self.config.v0)
        self.k = 0  # the state held is at t_k
        self.finished = False  # set on divergence: the process then exits with exit_status
        self.exit_status = 0
        ns = self.get_namespace().strip("/")
        self.body_frame = f"{ns}/base_link" if ns else "base_link"
        pns = self.period_ns
        self.out_eta = StampedOut(self, Vector3Stamped, "eta", STEP_QOS, pns)
        self.out_vbar = StampedOut(self, TwistStamped, "vbar", STEP_QOS, pns)
        self.out_v = StampedOut(self, TwistStamped, "v", STEP_QOS, pns, self.body_frame)
        self.visualization_period = int(values["visualization_period"])
        if self.visualization_period:
            self.pub_pose = self.create_publisher(PoseStamped, "pose", VIS_QOS)
            self.pub_path = self.create_publisher(Path, "path", VIS_QOS)
            self.pub_odom = self.create_publisher(Odometry, "odom", VIS_QOS)
        self.path = Path()
        self.path.header.frame_id = "world"
        self.sub_tau = self.create_subscription(WrenchStamped, "tau", self.on_tau, INPUT_QOS)
        self.publish_state()

    def on_tau(self, msg: WrenchStamped) -> None:
        try:
            k = step_of(msg.header.stamp, self.period_ns)
            tau = from_wrench(msg)
        except MessageError as exc:
            self.get_logger().error(f"ignored tau: {exc}")
            return
        if k != self.k:
            self.get_logger().error(f"ignored tau for step {k}: holding the state of step {self.k}")
            return
        c = self.config
        t = sample_time(k, self.period)
        self.state = integrate_period(c.plant, self.state, tau, t, self.period, c.integrator)  # type: ignore[arg-type]
        try:
            require_finite_state(self.state, self.get_fully_qualified_name(), k, t)  # type: ignore[arg-type]
        except DivergenceError as exc:
            self.get_logger().fatal(str(exc))
            self.exit_status = 1
            self.finished = True
            return
        self.k += 1
        self.publish_state()

    def publish_state(self) -> None:
        s = self.state
        eta = (s[0], s[1], s[2])
        v = (s[3], s[4], s[5])
        k = self.k
        self.out_v.publish(k, v)
        self.out_eta.publish(k, eta)
        self.out_vbar.publish(k, earth_velocity_kernel(s[2], v))
        vis = self.visualization_period
        if vis and k % vis == 0:
            self.publish_visualization(eta, v)

    def publish_visualization(self, eta: tuple[float, float, float], v: tuple[float, float, float]) -> None:
        self.pub_odom.publish(odometry_msg(self.k, self.period_ns, eta, v, self.body_frame))
        pose = PoseStamped()
        pose.header.stamp = stamp_of(self.k, self.period_ns)
        pose.header.frame_id = "world"
        pose.pose.position.x, pose.pose.position.y = eta[0], eta[1]
        pose.pose.orientation.z, pose.pose.orientation.w = yaw_quaternion(eta[2])
        self.pub_pose.publish(pose)
        self.path.header.stamp = pose.header.stamp
        self.path.poses.append(pose)
        keep = int(self.get_parameter("path_length").value)
        if len(self.path.poses) > keep:
            del self.path.poses[: len(self.path.poses) - keep]
        self.pub_path.publish(self.path)


main = main_for(VesselSimNode)


if __name__ == "__main__":
    main()
