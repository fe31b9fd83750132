"""vessel_sim: the plant of one follower (eq. 1) as a ROS 2 node.

Lockstep mode: it holds the true state (eta, v) at t_k. On ``tau`` stamped
t_k it integrates [t_k, t_k + T] under that tau (zero-order hold) and
publishes ``eta``, ``vbar`` and ``v`` stamped t_(k+1); the initial state t_0
is published at start. It has no clock of its own: the lockstep sets its pace.

Free-running mode (``timing.mode: free``): it keeps the newest ``tau`` it has
received and, on each tick of its own timer, integrates from its previous
tick to now under that tau, over the time that really elapsed (a late tick
integrates a longer interval: the sea does not wait), then publishes the
state stamped with the fleet time of the tick. The initial state is
published stamped 0 before the start. A tau older than ``tau_timeout`` (by
its stamp, at the start of the interval integrated) is no longer held: the
plant applies zero until a newer one arrives (docs/plant_contract.md, "When
tau stops coming"), logged when it starts and ends.

Model error: its M, coriolis and damping parameters are the plant's true
model (a scenario's ``plant_model:``, else the controller's); with
``thrusters.*`` set, tau passes a saturation and a first-order lag before it
acts (fleet_core.thrusters), in both modes.
"""

from __future__ import annotations

from collections.abc import Callable

from geometry_msgs.msg import TwistStamped, Vector3Stamped, WrenchStamped
from rclpy.node import Node

from fleet_core.integrators import integrate_period
from fleet_core.integrators import INTEGRATOR_PARAMS
from fleet_core.params import MODEL_PARAMS, PLANT_PARAMS, PlantConfig, plant_from_parameters
from fleet_core.signals import signal_kind_decls
from fleet_core.simulator import sample_time
from fleet_core.errors import DivergenceError
from fleet_core.vessel import earth_velocity_kernel, require_finite_state
from fleet_core.timing import ns_to_seconds
from fleet_ros.stamps import lockstep_step
from fleet_ros.free_ticker import FreeTicker, clock_of, horizon_of, is_free, timing_params
from fleet_ros.stamped_io import StampedOut, Unpublished, subscribe_stamped
from fleet_ros.node_main import main_for
from fleet_ros.node_params import COMMON_PARAMS, PUBLISH_DERIVED, ParamSpec, build_config, declare
from fleet_ros.qos import FREE_QOS, INPUT_QOS, STEP_QOS
from fleet_ros.visualization import VISUALIZATION_PARAMS, PoseView

PARAMS = COMMON_PARAMS + (
    *ParamSpec.of(MODEL_PARAMS),  # M, coriolis, damping.* (fleet_core.params)
    *ParamSpec.of(INTEGRATOR_PARAMS),  # fleet_core.integrators
    *ParamSpec.of(signal_kind_decls("disturbance", "m/s^2 or rad/s^2")),  # fleet_core.signals.DISTURBANCE_KINDS
    *ParamSpec.of(PLANT_PARAMS),  # theta, initial.*, thrusters.* (fleet_core.params)
    ParamSpec("tau_timeout", 0.5, "free mode: a tau older than this [s] (by its stamp) is no longer held: zero "
              "is applied until a newer one arrives", 1e-3, 3600.0),
    *VISUALIZATION_PARAMS,
    PUBLISH_DERIVED,
    *timing_params(),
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
        self.k = 0  # the state held is at t_k (lockstep) / the number of ticks so far (free)
        self.free = bool(build_config(self, is_free, values))
        self.t_ns = 0  # free mode: fleet time of the state held
        self.tau_held = (0.0, 0.0, 0.0)  # free mode: the newest tau received (zero before the first)
        self.tau_stamp = -1
        self.tau_timeout_ns = round(float(values["tau_timeout"]) * 1e9)
        self.tau_lost = False  # free mode: the last tau timed out (zero applied)
        self.applied = (0.0, 0.0, 0.0)  # thrusters (model error): the tau they apply, from rest
        self.finished = False  # set on divergence: the process then exits with exit_status
        self.exit_status = 0
        self.fqn = self.get_fully_qualified_name()  # once: an rclpy call, asked every tick otherwise
        ns = self.get_namespace().strip("/")
        self.body_frame = f"{ns}/base_link" if ns else "base_link"
        pns = self.period_ns
        qos = FREE_QOS if self.free else STEP_QOS
        self.out_eta = StampedOut(self, Vector3Stamped, "eta", qos, pns)
        self.out_vbar = StampedOut(self, TwistStamped, "vbar", qos, pns)
        # v is derived (v = J(psi)^T vbar): published only with publish_derived
        self.out_v: StampedOut | Unpublished = (StampedOut(self, TwistStamped, "v", qos, pns, self.body_frame)
                                                if values["publish_derived"] else Unpublished())
        self.view = PoseView(self, values, odom_child_frame=self.body_frame)
        # the controller writes tau in this vessel's body frame
        self.sub_tau = subscribe_stamped(self, WrenchStamped, "tau", INPUT_QOS,
                                         self.on_tau_free if self.free else self.on_tau,
                                         lambda reason: self.get_logger().error(f"ignored {reason}"),
                                         frame=self.body_frame)
        #: on board (fleet_runtime.chain): called with (stamp, eta, vbar) after each state published
        self.sample_sink: Callable[[int, tuple[float, ...], tuple[float, ...]], None] | None = None
        if self.free:
            self.ticker = FreeTicker(self, clock_of(values), self.on_tick, horizon_ns=horizon_of(values))
        self.publish_state()

    def on_tau(self, stamp_ns: int, tau: tuple[float, ...]) -> None:
        k = lockstep_step(stamp_ns, self.period_ns, "tau", self.get_logger().error, current=self.k, exact=True)
        if k is None:
            return
        t = sample_time(k, self.period)
        self.integrate(tau, t, self.period)
        try:
            require_finite_state(self.state, self.fqn, k, t)  # type: ignore[arg-type]
        except DivergenceError as exc:
            self.get_logger().fatal(str(exc))
            self.exit_status = 1
            self.finished = True
            return
        self.k += 1
        self.publish_state()

    # --- free-running mode -------------------------------------------------------

    def on_tau_free(self, stamp_ns: int, tau: tuple[float, ...]) -> None:
        if stamp_ns >= self.tau_stamp:  # the newest wins; a reordered older one is dropped
            self.tau_held, self.tau_stamp = tau, stamp_ns  # type: ignore[assignment]

    def on_tick(self, t_ns: int) -> None:
        """Integrate [previous tick, now] under the tau held, publish the state at now."""
        if self.finished or t_ns <= self.t_ns:
            return
        t0 = ns_to_seconds(self.t_ns)
        # a late tick integrates the whole interval, in pieces no longer than the period, so
        # the integration error does not grow with the lateness (RK4 over 0.3 s would)
        pieces = -(-(t_ns - self.t_ns) // self.period_ns)
        h = ns_to_seconds(t_ns - self.t_ns) / pieces
        tau = self.tau_at(self.t_ns)
        for j in range(pieces):
            self.integrate(tau, t0 + j * h, h)
        try:
            require_finite_state(self.state, self.fqn, self.k, t0)  # type: ignore[arg-type]
        except DivergenceError as exc:
            self.get_logger().fatal(str(exc))
            self.exit_status = 1
            self.finished = True
            return
        self.t_ns = t_ns
        self.k += 1
        self.publish_state()

    def tau_at(self, t_ns: int) -> tuple[float, ...]:
        """The tau applied from fleet time t: the newest held, or zero when none came or it is older than
        tau_timeout."""
        lost = self.tau_stamp >= 0 and t_ns - self.tau_stamp > self.tau_timeout_ns
        if lost != self.tau_lost:
            self.tau_lost = lost
            self.get_logger().warning(
                f"no tau for {(t_ns - self.tau_stamp) / 1e9:.3f} s at fleet time {t_ns / 1e9:.3f} s (tau_timeout "
                f"{self.tau_timeout_ns / 1e9:g} s): applying zero" if lost else
                f"tau heard again at fleet time {t_ns / 1e9:.3f} s")
        return (0.0, 0.0, 0.0) if lost or self.tau_stamp < 0 else self.tau_held

    # --- both modes ----------------------------------------------------------------

    def integrate(self, tau: tuple[float, ...], t0: float, h: float) -> None:
        """The state at t0 + h under tau held (through the thrusters, when the plant has them)."""
        c = self.config
        if c.thrusters is None:
            self.state = integrate_period(c.plant, self.state, tau, t0, h, c.integrator)  # type: ignore[arg-type]
        else:
            self.state, self.applied = c.thrusters.integrate(c.plant, self.state, self.applied,  # type: ignore[arg-type]
                                                             tau, t0, h, c.integrator)  # type: ignore[arg-type]

    def publish_state(self) -> None:
        s = self.state
        eta = (s[0], s[1], s[2])
        v = (s[3], s[4], s[5])
        ns = self.t_ns if self.free else self.k * self.period_ns
        vbar = earth_velocity_kernel(s[2], v)
        self.out_v.publish_at(ns, v)
        self.out_eta.publish_at(ns, eta)
        self.out_vbar.publish_at(ns, vbar)
        self.view.publish(self.k, ns, eta, v)
        if self.sample_sink is not None:
            self.sample_sink(ns, eta, vbar)


main = main_for(VesselSimNode)


if __name__ == "__main__":
    main()
