"""lockstep: the sim-time step master of a run.

It publishes ``/lockstep/tick`` (reliable) and ``/clock`` (best effort, for
use_sim_time) with t_k, and starts step k + 1 only when step k is complete,
which it reads from one message per follower: the quantizer's ``q_vbar``
stamped t_(k+1). That is the last act of step k of the whole vessel: the
controller publishes ``tau`` after all its other outputs, the plant
integrates under tau and publishes the state at t_(k+1), the quantizer
samples and quantizes it. When recording, the recorder must also hold every
message up to step k - recorder_window (the recorder's lag is bounded, so no
history buffer can overflow).

``rate`` paces the run to a real-time factor (1.0: real time; 0: as fast as
the graph goes) and may be changed while running with ``ros2 param set``.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from geometry_msgs.msg import TwistStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock

from fleet_core.timing import STARTUP_TIMEOUT_PARAM
from fleet_ros.stamps import lockstep_step
from fleet_ros.stamped_io import subscribe_stamped
from fleet_ros.wire import clock_wire
from fleet_ros.node_main import main_for
from fleet_ros.node_params import COMMON_PARAMS, ParamSpec, declare
from fleet_ros.qos import CLOCK_QOS, INPUT_QOS, STEP_QOS
from fleet_ros.topics import CLOCK_TOPIC, RECORDER_PROGRESS_TOPIC, TICK_TOPIC
from fleet_ros.recording import recorded_publisher

PARAMS = COMMON_PARAMS + (
    ParamSpec("steps", 1, "number of control steps K of the run", 1, 2**62),
    ParamSpec("followers", [""], "follower namespaces (each has vessel_sim and controller)"),
    ParamSpec("rate", 0.0, "real-time factor to pace to (1.0 = real time, 0 = as fast as possible)",
              0.0, 1e6, read_only=False),
    ParamSpec("record", True, "wait for the recorder (bounded lag) before each step"),
    ParamSpec("recorder_window", 50, "steps the recorder may lag behind", 1, 10**6),
    ParamSpec("clock_every", 0, "publish /clock every this many steps (0: every step when paced, else every 10)",
              0, 10**6, read_only=False),
    ParamSpec("step_timeout", 30.0, "seconds a step may take (pacing waits excluded) before the run is declared stuck",
              0.1, 1e6, read_only=False),
    *ParamSpec.of((STARTUP_TIMEOUT_PARAM,)),  # startup_timeout (fleet_core.timing.STARTUP_TIMEOUT)
)


class LockstepNode(Node):
    """Step master; see the module docstring."""

    def __init__(self, *, node_name: str = "lockstep", namespace: str | None = None) -> None:
        super().__init__(node_name, namespace=namespace)
        values = declare(self, PARAMS)
        self.add_on_set_parameters_callback(self._on_set)
        self.period = float(values["control_period"])
        self.period_ns = round(self.period * 1e9)
        self.steps = int(values["steps"])
        self.followers = [f for f in values["followers"] if f]
        self.record = bool(values["record"])
        self.window = int(values["recorder_window"])
        self.rate = float(values["rate"])
        self.step_timeout = float(values["step_timeout"])
        self.startup_timeout = float(values["startup_timeout"])
        self.clock_every = int(values["clock_every"])
        n = len(self.followers)
        # last sample index quantized by each follower's quantizer (q_vbar at t_j)
        self.sampled = [-1] * n
        self.recorded = -1
        self.next_tick = 0
        self.finished = False
        self.exit_status = 0
        self.failure: str | None = None
        # the supervisor may hold the run before a step (a scheduled fault cuts between steps)
        self.hold_at: int | None = None
        self.started_wall: float | None = None
        self.created_wall = time.monotonic()
        self.last_progress_wall = self.created_wall
        self.clock_wire = clock_wire()
        self.pub_tick = recorded_publisher(self, Clock, TICK_TOPIC, STEP_QOS)
        self.pub_clock = recorded_publisher(self, Clock, CLOCK_TOPIC, CLOCK_QOS)
        self.subs = []
        for i, ns in enumerate(self.followers):
            self.subs.append(subscribe_stamped(self, TwistStamped, f"/{ns}/q_vbar", INPUT_QOS,
                                               self._sampled_by(i), self._ignored))
        if self.record:
            self.subs.append(subscribe_stamped(self, Clock, RECORDER_PROGRESS_TOPIC, INPUT_QOS, self._on_recorded,
                                               self._ignored, wire=clock_wire()))
        # pacing needs a fine timer; otherwise it only watches for a stuck run
        self.timer = self.create_timer(0.005 if self.rate > 0 else 0.1, self._on_timer)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "rate":
                self.rate = float(p.value)
                self.timer.timer_period_ns = int((0.005 if self.rate > 0 else 0.1) * 1e9)
                if self.started_wall is not None:
                    # re-anchor pacing at the current step so a new rate applies from now on
                    self.started_wall = time.monotonic() - (self.next_tick * self.period / self.rate if self.rate else 0)
            elif p.name == "step_timeout":
                self.step_timeout = float(p.value)
            elif p.name == "clock_every":
                self.clock_every = int(p.value)
        return SetParametersResult(successful=True)

    def _ignored(self, reason: str) -> None:
        self.get_logger().error(f"ignored {reason}")

    def _sampled_by(self, i: int) -> Callable[[int, tuple[float, ...]], None]:
        """The callback of follower i's q(vbar): each sample marks its step done for that follower."""
        return lambda stamp_ns, _values: self._mark(self.sampled, i, stamp_ns)

    def _mark(self, table: list[int], i: int, stamp_ns: int) -> None:
        k = lockstep_step(stamp_ns, self.period_ns, f"q_vbar of {self.followers[i]}", self.get_logger().error)
        if k is None:
            return
        if k > table[i]:
            table[i] = k
        self.try_advance()

    def _on_recorded(self, stamp_ns: int, _values: tuple[float, ...]) -> None:
        self._mark_recorded(stamp_ns)
        self.try_advance()

    def _mark_recorded(self, stamp_ns: int) -> None:
        k = lockstep_step(stamp_ns, self.period_ns, "recorder progress", self.get_logger().error)
        if k is not None:
            self.recorded = max(self.recorded, k)

    def _on_timer(self) -> None:
        self.try_advance()
        if self.finished:
            return
        now = time.monotonic()
        if self.next_tick == 0:
            if now - self.created_wall > self.startup_timeout:
                self._fail(f"the run did not start within {self.startup_timeout:g} s: waiting for {self.waiting_for()}")
        elif now - self.last_progress_wall > self.step_timeout:
            self._fail(f"no step progress for {self.step_timeout:g} s: waiting for {self.waiting_for()}")

    def _fail(self, reason: str) -> None:
        self.failure = reason
        self.get_logger().error(reason)
        self.exit_status = 1
        self.finished = True

    def step_complete(self, k: int) -> bool:
        """Has every node finished step k (k = -1: the initial samples are out)?"""
        return min(self.sampled, default=k + 1) >= k + 1

    def waiting_for(self) -> str:
        """Human-readable list of what step next_tick - 1 still waits for."""
        k = self.next_tick - 1
        missing = [
            f"/{ns}/controller, /{ns}/vessel_sim or /{ns}/quantizer (q_vbar at step {k + 1} not out)"
            for ns, s in zip(self.followers, self.sampled) if s < k + 1
        ]
        if self.record and self.recorded < k - self.window:
            missing.append(f"/recorder (holds step {self.recorded}, needs {k - self.window})")
        return ", ".join(missing) or "nothing (pacing)"

    def try_advance(self) -> None:
        while not self.finished:
            k = self.next_tick
            if not self.step_complete(k - 1):
                return
            if self.record and self.recorded < k - 1 - self.window:
                return
            if self.hold_at is not None and k >= self.hold_at:
                self.last_progress_wall = time.monotonic()  # held on purpose, not stuck
                return
            if k >= self.steps:
                if self.record and self.recorded < self.steps - 1:
                    return
                self.finished = True
                self.get_logger().info(f"finished {self.steps} steps (t = {self.steps * self.period:g} s)")
                return
            now = time.monotonic()
            if self.started_wall is None:
                self.started_wall = now
            if self.rate > 0 and now < self.started_wall + k * self.period / self.rate:
                self.last_progress_wall = now  # waiting for the pace is not being stuck
                return  # the 5 ms timer, or the next message, retries
            msg = self.clock_wire.encode(k * self.period_ns, ())
            # /clock serves use_sim_time clocks and tools, not the handshake: in a
            # fast unpaced run every 10th step keeps sim time fresh at a fraction
            # of the cost (each node's TimeSource takes every /clock message)
            every = self.clock_every or (1 if self.rate > 0 else 10)
            if k % every == 0:
                self.pub_clock.publish(msg)
            self.pub_tick.publish(msg)
            self.next_tick = k + 1
            self.last_progress_wall = now

    @property
    def completed_steps(self) -> int:
        """Steps fully done so far."""
        done = self.next_tick
        while done > 0 and not self.step_complete(done - 1):
            done -= 1
        return done


main = main_for(LockstepNode)


if __name__ == "__main__":
    main()
