"""fleet_clock: the start and the end of a free-running run.

There is no step barrier in the free-running mode; this node only fixes the
one instant every node counts fleet time from. It waits until every
controller reports on ``/diagnostics`` that it holds its first inputs (own
and in-neighbours' q, the leader's p0 when b_i > 0: so every plant, quantizer
and the leader are up and have exchanged their first samples) and, when
recording, the recorder reports that it holds the first message of each of
its start topics. Then it publishes ``/fleet/start`` = the system time of
fleet time 0, ``start_lead`` seconds ahead so every node has it before it is
due. At fleet time ``duration`` (or on :meth:`request_stop`, e.g. Ctrl-C) it
publishes ``/fleet/stop`` (no node ticks after it) and, ``drain`` seconds
later, when the last messages are delivered, it is finished.
"""

from __future__ import annotations

import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from fleet_core.timing import NS, START_LEAD_PARAM, seconds_to_ns
from fleet_ros.node_main import main_for
from fleet_ros.node_params import COMMON_PARAMS, ParamSpec, declare
from fleet_ros.qos import DIAGNOSTICS_QOS, LATCHED_QOS
from fleet_ros.topics import DIAGNOSTICS_TOPIC, START_TOPIC, STOP_TOPIC
from fleet_ros.recording import recorded_publisher
from fleet_ros.time_source import host_clock
from fleet_ros.time_sync import BURST_ANSWERS, estimate_topic

from .time_sync_responder import TimeSyncResponder

PARAMS = COMMON_PARAMS + (
    ParamSpec("duration", 1.0, "fleet time [s] at which the run ends", 1e-6, 1e9),
    ParamSpec("controllers", [""], "fully qualified names of the controllers that must be ready"),
    ParamSpec("recorder", "", "fully qualified name of the recorder that must be ready ('' when not recording)"),
    ParamSpec("timed", [""], "fully qualified names of the nodes that must hear /fleet/start and /fleet/stop "
              "(every node counting fleet time, and the recorder): both go out once both writers matched each "
              "one's subscription"),
    *ParamSpec.of((START_LEAD_PARAM,)),  # start_lead (fleet_core.timing.START_LEAD)
    ParamSpec("drain", 0.5, "seconds after /fleet/stop before the run is over (last deliveries)", 0.0, 60.0),
    ParamSpec("clock_sync_hosts", [""], "hosts whose clock offset to this one must be estimated before the start "
              "(every host of the run but this one; fleet_ros.time_sync): this node answers their time-sync requests"),
    ParamSpec("clock_bound", 0.0, "seconds: the start waits until every clock_sync_hosts estimate's uncertainty "
              "(half its best round trip) is within this (0: a quarter of control_period)", 0.0, 60.0),
    ParamSpec("startup_timeout", 60.0, "seconds for every node to come up and report ready", 0.1, 1e6),
)


def _time(ns: int) -> Time:
    return Time(sec=ns // NS, nanosec=ns % NS)


class FleetClockNode(Node):
    """Start and stop of a free-running run; see the module docstring."""

    def __init__(self, *, node_name: str = "fleet_clock", namespace: str | None = None) -> None:
        super().__init__(node_name, namespace=namespace)
        values = declare(self, PARAMS)
        self.duration_ns = seconds_to_ns(float(values["duration"]))
        self.lead_ns = seconds_to_ns(float(values["start_lead"]))
        self.drain_ns = seconds_to_ns(float(values["drain"]))
        self.startup_timeout = float(values["startup_timeout"])
        waiting = [c for c in values["controllers"] if c]
        if values["recorder"]:
            waiting.append(str(values["recorder"]))
        #: latest status message of every node it waits for ("" until one arrived)
        self.status: dict[str, str] = {name: "" for name in waiting}
        self.ready: set[str] = set()
        self.timed = [n for n in values["timed"] if n]
        #: timed nodes whose start or stop subscription is not matched yet (checked until none is)
        self.unmatched: list[str] = list(self.timed)
        #: stale inputs reported by each controller while running
        self.stale: dict[str, str] = {}
        self.epoch_ns: int | None = None
        self.stop_ns: int | None = None
        self.finished = False
        self.exit_status = 0
        self.failure: str | None = None
        self.created_wall = time.monotonic()
        self.clock = host_clock()  # the shore's: the fleet's reference
        self.started_wall: float | None = None
        self.sync_hosts = [h for h in values["clock_sync_hosts"] if h]
        self.clock_bound_ns = seconds_to_ns(float(values["clock_bound"]) or float(values["control_period"]) / 4)
        #: every sync host's latest estimate (ESTIMATE_KEYS values), as its client published it
        self.clock_estimates: dict[str, dict[str, str]] = {}
        self.responder = TimeSyncResponder(self, self.sync_hosts) if self.sync_hosts else None
        self.sub_estimates = [self.create_subscription(DiagnosticArray, estimate_topic(h), self._on_estimate,
                                                       LATCHED_QOS) for h in self.sync_hosts]
        self.pub_start = recorded_publisher(self, Clock, START_TOPIC, LATCHED_QOS)
        self.pub_stop = recorded_publisher(self, Clock, STOP_TOPIC, LATCHED_QOS)
        self.sub_diag = self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics,
                                                 DIAGNOSTICS_QOS)
        self.timer = self.create_timer(0.02, self._on_timer)

    # --- fleet time ------------------------------------------------------------

    @property
    def started(self) -> bool:
        return self.epoch_ns is not None

    def fleet_now(self) -> int:
        """Fleet time [ns] now (negative before fleet time 0)."""
        now = self.clock.shore_ns()
        return now - (self.epoch_ns if self.epoch_ns is not None else now)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            name = status.name
            values = {kv.key: kv.value for kv in status.values}
            if name in self.status:
                self.status[name] = status.message
                if values.get("ready") == "true":
                    self.ready.add(name)
            if self.started and name in self.status:
                if status.message.startswith("stale"):
                    self.stale[name] = status.message
                else:
                    self.stale.pop(name, None)

    def _on_estimate(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name in self.sync_hosts:
                self.clock_estimates[status.name] = {kv.key: kv.value for kv in status.values}

    def clocks_unsynced(self) -> list[str]:
        """Each sync host whose offset is not estimated within the bound yet, and why."""
        out = []
        for h in self.sync_hosts:
            values = self.clock_estimates.get(h)
            if values is None:
                answered = self.responder.answered[h] if self.responder is not None else 0
                out.append(f"host {h}: no clock offset estimate ({answered} time-sync requests answered)")
            elif int(values.get("answers", "0")) < BURST_ANSWERS:
                out.append(f"host {h}: measuring its clock offset ({values.get('answers')} of {BURST_ANSWERS} "
                           "exchanges)")
            elif float(values.get("uncertainty_ns", "inf")) > self.clock_bound_ns:
                out.append(f"host {h}: clock offset {float(values['offset_ns']) / 1e6:+.3f} ms known only to "
                           f"+-{float(values['uncertainty_ns']) / 1e6:.3f} ms (bound "
                           f"{self.clock_bound_ns / 1e6:g} ms) after {values.get('samples', '?')} exchanges")
        return out

    def waiting_for(self) -> str:
        """Who is not ready yet, and what each says it waits for."""
        out = []
        for name, message in self.status.items():
            if name not in self.ready:
                out.append(f"{name} ({message or 'no status yet: not up, or not discovered'})")
        out += [f"{name} (its /fleet/start or /fleet/stop subscription is not matched)" for name in self.unmatched
                if name not in self.status or name in self.ready]
        out += self.clocks_unsynced()
        return ", ".join(out) or "nothing"

    def _match_timed(self) -> bool:
        """Have the start and stop writers matched every timed node's subscription? (updates ``unmatched``)"""
        if not self.unmatched:
            return True
        if (self.pub_start.get_subscription_count() < len(self.timed)
                or self.pub_stop.get_subscription_count() < len(self.timed)):
            return False
        having = None
        for topic in (START_TOPIC, STOP_TOPIC):
            names = {f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                     for i in self.get_subscriptions_info_by_topic(topic)}
            having = names if having is None else having & names
        self.unmatched = [n for n in self.timed if n not in (having or set())]
        return not self.unmatched

    def _on_timer(self) -> None:
        if self.finished:
            return
        if not self.started:
            if len(self.ready) == len(self.status) and self._match_timed() and not self.clocks_unsynced():
                self.epoch_ns = self.clock.shore_ns() + self.lead_ns
                self.started_wall = time.monotonic() + self.lead_ns / NS
                self.pub_start.publish(Clock(clock=_time(self.epoch_ns)))
                self.get_logger().info(f"every node ready: fleet time 0 at system time {self.epoch_ns} ns")
                for sub in self.sub_estimates:  # what the hosts measure from now on stays on their side of the link
                    self.destroy_subscription(sub)
                self.sub_estimates = []
                for h, v in self.clock_estimates.items():
                    self.get_logger().info(f"host {h}: clock offset {float(v['offset_ns']) / 1e6:+.3f} ms +- "
                                           f"{float(v['uncertainty_ns']) / 1e6:.3f} ms, drift "
                                           f"{float(v['drift_ppm']):+.1f} ppm")
            elif time.monotonic() - self.created_wall > self.startup_timeout:
                self._fail(f"the run did not start within {self.startup_timeout:g} s: waiting for {self.waiting_for()}")
            return
        now = self.fleet_now()
        if self.stop_ns is None and now >= self.duration_ns:
            self._publish_stop(self.duration_ns)
        if self.stop_ns is not None and now >= self.stop_ns + self.drain_ns:
            self.finished = True
            self.get_logger().info(f"finished at fleet time {self.stop_ns / NS:g} s")

    def _publish_stop(self, stop_ns: int) -> None:
        self.stop_ns = stop_ns
        self.pub_stop.publish(Clock(clock=_time(stop_ns)))

    def request_stop(self) -> None:
        """End the run now (Ctrl-C): no node ticks after the current fleet time."""
        if not self.started:
            self.finished = True
            return
        if self.stop_ns is None:
            self._publish_stop(max(0, min(self.fleet_now(), self.duration_ns)))

    def _fail(self, reason: str) -> None:
        self.failure = reason
        self.get_logger().error(reason)
        self.exit_status = 1
        self.finished = True


main = main_for(FleetClockNode)


if __name__ == "__main__":
    main()
