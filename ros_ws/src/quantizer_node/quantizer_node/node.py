"""quantizer_node: q(eta) and q(vbar) of one follower (Remark 2, eq. 44).

It sits on the follower's raw state topics ``eta`` and ``vbar`` and, as soon
as both samples stamped t_k are in, publishes ``q_eta`` and then ``q_vbar``
stamped t_k: sampling and quantizing t_(k+1) is the last act of step k, and
the lockstep starts step k + 1 only once every ``q_vbar`` at t_(k+1) is out.
It owns the quantizer memory (the hysteresis level of each of the six
components), which advances exactly one sample per step.
"""

from __future__ import annotations

from geometry_msgs.msg import TwistStamped, Vector3Stamped
from rclpy.node import Node

from fleet_core.params import quantizer_from_parameters
from fleet_core.errors import QuantizerError
from fleet_core.quantizers import QUANTIZER_KINDS, StateQuantizer
from fleet_ros.convert import MessageError, from_twist, from_vector3, step_of
from fleet_ros.outputs import StampedOut
from fleet_ros.node_support import COMMON_PARAMS, ParamSpec, build_config, declare, main_for
from fleet_ros.qos import INPUT_QOS, STEP_QOS

PARAMS = COMMON_PARAMS + (
    ParamSpec("kind", "hysteresis", f"quantizer kind: {', '.join(QUANTIZER_KINDS)} (all six components)"),
    ParamSpec("step", [0.0] * 6, "uniform: step Delta per component (eta.x, eta.y, eta.psi, vbar.x, vbar.y, vbar.r)"),
    ParamSpec("u_min", [0.0] * 6, "logarithmic: smallest level u_min per component"),
    ParamSpec("chi0", [0.02] * 6, "hysteresis: dead-zone size chi0 = u_1 per component"),
    ParamSpec("delta", [0.05] * 6, "logarithmic / hysteresis: delta in (0, 1) per component"),
    ParamSpec("initial_memory", [0] * 6, "hysteresis level codes to start from (0: output 0); restores a saved memory"),
    ParamSpec("initial_sample", 0, "first sample index k to quantize (a respawned quantizer resumes after its "
                                   "last published sample); earlier states are ignored", 0, 2**62),
)


class QuantizerNode(Node):
    """Quantizer of one follower; see the module docstring."""

    def __init__(self, *, node_name: str = "quantizer", namespace: str | None = None) -> None:
        super().__init__(node_name, namespace=namespace)
        values = declare(self, PARAMS)
        self.quantizer: StateQuantizer = build_config(self, quantizer_from_parameters, values)
        self.period_ns = round(float(values["control_period"]) * 1e9)
        self.first_sample = int(values["initial_sample"])
        self.k = self.first_sample
        self.finished = False  # set when the quantizer cannot go on; the process exits with exit_status
        self.exit_status = 0
        self.eta: dict[int, tuple[float, float, float]] = {}
        self.vbar: dict[int, tuple[float, float, float]] = {}
        self.out_q_eta = StampedOut(self, Vector3Stamped, "q_eta", STEP_QOS, self.period_ns)
        self.out_q_vbar = StampedOut(self, TwistStamped, "q_vbar", STEP_QOS, self.period_ns)
        self.sub_eta = self.create_subscription(Vector3Stamped, "eta", self.on_eta, INPUT_QOS)
        self.sub_vbar = self.create_subscription(TwistStamped, "vbar", self.on_vbar, INPUT_QOS)

    def _step(self, stamp: object, what: str) -> int | None:
        try:
            k = step_of(stamp, self.period_ns)  # type: ignore[arg-type]
        except MessageError as exc:
            self.get_logger().error(f"ignored {what}: {exc}")
            return None
        if k < self.first_sample:
            return None  # history replayed to a resumed quantizer
        if k < self.k:
            self.get_logger().error(f"ignored {what} for step {k}: step {self.k} is under way")
            return None
        return k

    def on_eta(self, msg: Vector3Stamped) -> None:
        k = self._step(msg.header.stamp, "eta")
        if k is not None:
            try:
                self.eta[k] = from_vector3(msg)
            except MessageError as exc:
                self.get_logger().error(f"ignored eta: {exc}")
            self.advance()

    def on_vbar(self, msg: TwistStamped) -> None:
        k = self._step(msg.header.stamp, "vbar")
        if k is not None:
            try:
                self.vbar[k] = from_twist(msg)
            except MessageError as exc:
                self.get_logger().error(f"ignored vbar: {exc}")
            self.advance()

    def advance(self) -> None:
        k = self.k
        while k in self.eta and k in self.vbar and not self.finished:
            try:
                q_eta, q_vbar = self.quantizer(self.eta.pop(k), self.vbar.pop(k))
            except QuantizerError as exc:  # levels ran out: the loop diverged
                self.get_logger().fatal(f"{self.get_fully_qualified_name()}: sample {k}: {exc}")
                self.exit_status = 1
                self.finished = True
                return
            self.out_q_eta.publish(k, q_eta)
            self.out_q_vbar.publish(k, q_vbar)  # last: the lockstep reads it as "sample k is out"
            k += 1
        self.k = k

    def close(self) -> None:
        self.get_logger().info(f"quantizer memory after step {self.k - 1}: {self.quantizer.memory()}")


main = main_for(QuantizerNode)


if __name__ == "__main__":
    main()
