"""quantizer_node: q(eta) and q(vbar) of one follower (Remark 2, eq. 44).

It sits on the follower's raw state topics ``eta`` and ``vbar`` and, as soon
as both samples stamped t_k are in, publishes ``q_eta`` and then ``q_vbar``
stamped t_k: sampling and quantizing t_(k+1) is the last act of step k, and
the lockstep starts step k + 1 only once every ``q_vbar`` at t_(k+1) is out.
It owns the quantizer memory (the hysteresis level of each of the six
components), which advances exactly one sample per step.

Free-running mode (``timing.mode: free``): it quantizes every state sample
the plant publishes, as it arrives (not on a timer of its own: the memory
then advances exactly once per plant sample, as in (44), the replay in the
offline check is exact, and no sampling delay is added), and publishes
``q_eta`` / ``q_vbar`` stamped with the sample's fleet time only when the
communication policy's rule for the kind lets the value out
(``communication.q_eta.*``, ``communication.q_vbar.*``;
fleet_core.communication: an event, a heartbeat, never sooner than the
minimum inter-event time; the tick of a sample is its stamp // T). Under
the ``paper`` policy that is every change of the quantized value and a 1 s
heartbeat, latched depth 1; under ``reliability: best_effort``, best effort
(fleet_ros.qos.EVENT_BEST_EFFORT_QOS).
"""

from __future__ import annotations

from geometry_msgs.msg import TwistStamped, Vector3Stamped
from rclpy.node import Node

from fleet_core.communication import ON_BOARD_RULE
from fleet_core.params import QUANTIZER_PARAMS, communication_from_parameters, quantizer_from_parameters
from fleet_core.errors import QuantizerError
from fleet_core.quantizers import StateQuantizer
from fleet_ros.stamps import lockstep_step
from fleet_ros.free_ticker import FleetTime, is_free, timing_params
from fleet_ros.stamped_io import GatedOut, StampedOut, subscribe_stamped
from fleet_ros.node_main import main_for
from fleet_ros.prestart import PrestartRepeat
from fleet_ros.rejoin import Rejoin
from fleet_ros.node_params import COMMON_PARAMS, ParamSpec, build_config, communication_params, declare
from fleet_ros.qos import INPUT_QOS, LATCHED_QOS, STEP_QOS, event_qos

PARAMS = COMMON_PARAMS + (
    *ParamSpec.of(QUANTIZER_PARAMS),  # kind, one array per quantizer field (fleet_core.quantizers), initial_memory
    ParamSpec("initial_sample", 0, "first sample index k to quantize (a respawned quantizer resumes after its "
                                   "last published sample); earlier states are ignored", 0, 2**62),
    ParamSpec("respawned", False, "free mode: started again after a kill (--respawn): quantizes only samples "
              "after the fleet clock has matched every edge of it again, from initial_memory, and reports it "
              "(fleet_ros.rejoin)"),
    *communication_params(),
    *timing_params(clocked=False),
)


class QuantizerNode(Node):
    """Quantizer of one follower; see the module docstring."""

    def __init__(self, *, node_name: str = "quantizer", namespace: str | None = None,
                 cli_args: list[str] | None = None) -> None:
        # cli_args: node-local ROS arguments (a spare becoming this node after a kill passes its resume
        # parameters so: fleet_ros.spare)
        super().__init__(node_name, namespace=namespace, cli_args=cli_args)
        values = declare(self, PARAMS)
        self.quantizer: StateQuantizer = build_config(self, quantizer_from_parameters, values)
        self.period_ns = round(float(values["control_period"]) * 1e9)
        self.first_sample = int(values["initial_sample"])
        self.k = self.first_sample
        self.finished = False  # set when the quantizer cannot go on; the process exits with exit_status
        self.exit_status = 0
        self.eta: dict[int, tuple[float, float, float]] = {}
        self.vbar: dict[int, tuple[float, float, float]] = {}
        self.free = bool(build_config(self, is_free, values))
        self.policy = build_config(self, communication_from_parameters, values)
        qos = event_qos(self.policy.reliability, LATCHED_QOS)[0] if self.free else STEP_QOS
        self.out_q_eta = StampedOut(self, Vector3Stamped, "q_eta", qos, self.period_ns)
        self.out_q_vbar = StampedOut(self, TwistStamped, "q_vbar", qos, self.period_ns)
        if self.free:
            self.last_ns = -1  # stamp of the newest sample quantized
            # what goes out of each kind (lockstep sends every step: each receiver applies the rule itself)
            period = float(values["control_period"])
            self.gated = [GatedOut(self.out_q_eta, self.policy.q_eta, period),
                          GatedOut(self.out_q_vbar, self.policy.q_vbar, period)]
            # own_q current: the own controller's q on board, every change (the rules above govern the links)
            if self.policy.own_q == "current":
                self.gated += [
                    GatedOut(StampedOut(self, Vector3Stamped, "q_eta_local", LATCHED_QOS, self.period_ns),
                             ON_BOARD_RULE, period),
                    GatedOut(StampedOut(self, TwistStamped, "q_vbar_local", LATCHED_QOS, self.period_ns),
                             ON_BOARD_RULE, period)]
            self.fleet = FleetTime(self)
            self.rejoin = Rejoin(self, self.fleet) if values["respawned"] else None
            self.prestart = PrestartRepeat(self, self.fleet, self.policy.reliability, [self.out_q_eta, self.out_q_vbar])
        on_eta, on_vbar = (self.on_eta_free, self.on_vbar_free) if self.free else (self.on_eta, self.on_vbar)
        self.sub_eta = subscribe_stamped(self, Vector3Stamped, "eta", INPUT_QOS, on_eta,
                                         lambda reason: self.get_logger().error(f"ignored {reason}"))
        self.sub_vbar = subscribe_stamped(self, TwistStamped, "vbar", INPUT_QOS, on_vbar,
                                          lambda reason: self.get_logger().error(f"ignored {reason}"))

    def _step(self, stamp_ns: int, what: str) -> int | None:
        return lockstep_step(stamp_ns, self.period_ns, what, self.get_logger().error, current=self.k,
                             first=self.first_sample)

    def on_eta(self, stamp_ns: int, eta: tuple[float, ...]) -> None:
        k = self._step(stamp_ns, "eta")
        if k is not None:
            self.eta[k] = eta  # type: ignore[assignment]
            self.advance()

    def on_vbar(self, stamp_ns: int, vbar: tuple[float, ...]) -> None:
        k = self._step(stamp_ns, "vbar")
        if k is not None:
            self.vbar[k] = vbar  # type: ignore[assignment]
            self.advance()

    def quantize(self, eta: tuple[float, float, float], vbar: tuple[float, float, float],
                 what: str) -> tuple[tuple[float, float, float], tuple[float, float, float]] | None:
        """q(eta), q(vbar) of one sample (the memory advances); None when the levels ran out (logged, node ends)."""
        try:
            return self.quantizer(eta, vbar)
        except QuantizerError as exc:  # levels ran out: the loop diverged
            self.get_logger().fatal(f"{self.get_fully_qualified_name()}: {what}: {exc}")
            self.exit_status = 1
            self.finished = True
            return None

    def advance(self) -> None:
        k = self.k
        while k in self.eta and k in self.vbar and not self.finished:
            q = self.quantize(self.eta.pop(k), self.vbar.pop(k), f"sample {k}")
            if q is None:
                return
            q_eta, q_vbar = q
            self.out_q_eta.publish(k, q_eta)
            self.out_q_vbar.publish(k, q_vbar)  # last: the lockstep reads it as "sample k is out"
            k += 1
        self.k = k

    # --- free-running mode -------------------------------------------------------

    def _sample(self, table: dict[int, tuple[float, float, float]], stamp: int, value: tuple[float, ...],
                what: str) -> None:
        if self.rejoin is not None and (self.rejoin.cleared_ns is None or stamp <= self.rejoin.cleared_ns):
            return  # respawned: only samples after every edge of it is matched again (older ones: history)
        if stamp <= self.last_ns:
            self.get_logger().error(f"ignored {what} stamped {stamp} ns: sample {self.last_ns} ns is quantized already")
            return
        table[stamp] = value  # type: ignore[assignment]
        self.quantize_ready()

    def on_eta_free(self, stamp_ns: int, eta: tuple[float, ...]) -> None:
        self._sample(self.eta, stamp_ns, eta, "eta")

    def on_vbar_free(self, stamp_ns: int, vbar: tuple[float, ...]) -> None:
        self._sample(self.vbar, stamp_ns, vbar, "vbar")

    def sample(self, stamp_ns: int, eta: tuple[float, ...], vbar: tuple[float, ...]) -> None:
        """A plant sample handed over on board (fleet_runtime.chain), as if both topics had delivered it."""
        self.eta[stamp_ns] = eta  # type: ignore[assignment]
        self._sample(self.vbar, stamp_ns, vbar, "sample")

    def quantize_ready(self) -> None:
        """Quantize every sample whose eta and vbar are both in, oldest first."""
        ready = sorted(set(self.eta) & set(self.vbar))
        if ready and self.rejoin is not None and self.last_ns < 0:  # the first sample of a respawned quantizer
            self.rejoin.resumed(ready[0], {"memory": " ".join(str(m) for m in self.quantizer.memory())})
        for stamp in ready:
            q = self.quantize(self.eta.pop(stamp), self.vbar.pop(stamp), f"sample at {stamp} ns")
            if q is None:
                return
            q_eta, q_vbar = q
            # a sample older than this one whose partner never came is dropped
            for table in (self.eta, self.vbar):
                for old in [s for s in table if s < stamp]:
                    del table[old]
            self.last_ns = stamp
            for gated, value in zip(self.gated, (q_eta, q_vbar, q_eta, q_vbar)):
                gated.offer(stamp, value)

    def close(self) -> None:
        last = f"the sample at {self.last_ns} ns" if self.free else f"step {self.k - 1}"
        self.get_logger().info(f"quantizer memory after {last}: {self.quantizer.memory()}")


main = main_for(QuantizerNode)


if __name__ == "__main__":
    main()
