"""The node in the supervisor that keeps the last published values a respawn resumes from (--respawn).

A killed controller or quantizer (fleet_bringup.fault_driver) is started
again resumed from its last published values:

* controller: ``initial.step`` = k, ``initial.thetahat`` = thetahat_(k-1) +
  T thetahat_dot_(k-1) from its ``thetahat`` message of step k - 1 (position[0],
  position[1]): exactly the value the dead process would have used;
* quantizer: ``initial_sample`` = k + 1 and ``initial_memory`` = the level
  codes of its last output q(eta), q(vbar) at t_k
  (StateQuantizer.memory_for): the hysteresis memory is its output level.

Free-running (no step to cut at) the newest values are taken, and the
respawned node also gets ``respawned`` true: it acts only once the fleet
clock has matched all its edges again (fleet_ros.rejoin) and then reports on
``/fleet/restarts`` the fleet time it acts from and the state it resumed
from. This node records the kill there (``event`` killed, ``fleet_time``), so
the check can show the window in which the node was down.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped, Vector3Stamped
from rclpy.node import Node
from sensor_msgs.msg import JointState

from fleet_core.params import quantizer_from_parameters, quantizer_parameters
from fleet_core.quantizers import StateQuantizer
from fleet_ros.qos import FREE_QOS, INPUT_QOS
from fleet_ros.recording import recorded_publisher
from fleet_ros.rejoin import KILLED, restart_status
from fleet_ros.topics import CONTROLLER_NODE, QUANTIZER_NODE, RESTARTS_TOPIC

from .rundir import RunPlan

Triple = tuple[float, float, float]


class ResumeTracker(Node):
    """Subscribes to the outputs of the nodes ``fqns`` will kill; :meth:`resume_parameters` reads them back."""

    def __init__(self, plan: RunPlan, fqns: Sequence[str]) -> None:
        super().__init__("fault_resume", namespace="/")
        self.plan = plan
        self.values: dict[str, dict[int, Triple]] = {}
        names = [f.name for f in plan.scenario.followers]
        self.quantizers: dict[str, StateQuantizer] = {}
        self.subs: list[Any] = []
        self.pub_restarts = recorded_publisher(self, DiagnosticArray, RESTARTS_TOPIC, FREE_QOS)
        for fqn in fqns:
            ns, _, node = fqn.strip("/").rpartition("/")
            if node == CONTROLLER_NODE:
                # the layout table's JointState: position = (thetahat, thetahat_dot, kappa)
                self._watch(JointState, f"/{ns}/thetahat",
                            lambda m: (m.position[0], m.position[1], m.position[2]))
            elif node == QUANTIZER_NODE:
                self._watch(Vector3Stamped, f"/{ns}/q_eta", lambda m: (m.vector.x, m.vector.y, m.vector.z))
                self._watch(TwistStamped, f"/{ns}/q_vbar",
                            lambda m: (m.twist.linear.x, m.twist.linear.y, m.twist.angular.z))
                self.quantizers[fqn] = quantizer_from_parameters(
                    quantizer_parameters(plan.scenario, names.index(ns)))

    def killed(self, fqn: str, fleet_ns: int) -> None:
        """Record on /fleet/restarts that ``fqn`` was killed at fleet time ``fleet_ns`` (free-running)."""
        msg = DiagnosticArray(status=[restart_status(fqn, KILLED, {"fleet_time": str(fleet_ns)})])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(max(fleet_ns, 0), 1_000_000_000)
        self.pub_restarts.publish(msg)

    def _watch(self, msg_type: Any, topic: str, get: Callable[[Any], Triple]) -> None:
        store = self.values.setdefault(topic, {})

        def on_msg(m: Any) -> None:
            stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            store[stamp] = get(m)
            if len(store) > 8:  # the last few are all a resume needs
                del store[min(store)]

        self.subs.append(self.create_subscription(msg_type, topic, on_msg, INPUT_QOS))

    def _at(self, topic: str, step: int | None) -> Triple | None:
        store = self.values[topic]
        if step is None:  # free-running: the newest
            return store[max(store)] if store else None
        return store.get(step * self.plan.scenario.period_ns)

    def resume_parameters(self, fqn: str, step: int | None) -> dict[str, Any] | None:
        """Parameters that resume ``fqn`` at lockstep step ``step`` (None: free-running, from the newest)."""
        ns, _, node = fqn.strip("/").rpartition("/")
        T = self.plan.scenario.control_period
        if node == CONTROLLER_NODE:
            th = self._at(f"/{ns}/thetahat", None if step is None else step - 1)
            if th is None:
                return None
            # thetahat_(k-1) + T thetahat_dot_(k-1): the value the controller would use next
            out: dict[str, Any] = {"initial.thetahat": th[0] + T * th[1]}
            if step is not None:
                out["initial.step"] = step
            else:
                out["respawned"] = True
            return out
        q_eta = self._at(f"/{ns}/q_eta", step)
        q_vbar = self._at(f"/{ns}/q_vbar", step)
        if q_eta is None or q_vbar is None:
            return None
        memory = self.quantizers[fqn].memory_for(q_eta, q_vbar)
        out = {"initial_memory": memory}
        if step is not None:
            out["initial_sample"] = step + 1
        else:
            out["respawned"] = True
        return out
