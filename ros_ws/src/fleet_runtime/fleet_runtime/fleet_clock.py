"""fleet_clock: the start and the end of a free-running run.

There is no step barrier in the free-running mode; this node only fixes the
one instant every node counts fleet time from. It starts the run once

* every edge of the run's graph (``edges``, fleet_ros.edges: plant state,
  q topics, alpha and alpha_dot, p0 and p0_dot, tau, /fleet/start and
  /fleet/stop, the recording) is matched in both directions as the two nodes
  report it on ``/fleet/connections`` (fleet_ros.connections): the
  publisher's writer has matched the subscription and the subscription's
  reader the publisher. An edge that stays unmatched ``connect_timeout``
  seconds after both its nodes reported fails the start, naming it
  (``/vessel_1/tau: /vessel_1/controller -> /vessel_1/vessel_sim not matched
  after 20 s``); the time each edge took goes out on ``/fleet/connected``
  (recorded) before the start;
* every controller reports on ``/diagnostics`` that it holds its first inputs
  (own and in-neighbours' q, the leader's p0 when b_i > 0) and, when
  recording, the recorder that it holds the first message of each of its
  start topics.

Then it publishes ``/fleet/start`` = the system time of fleet time 0,
``start_lead`` seconds ahead so every node has it before it is due. At fleet
time ``duration`` (or on :meth:`request_stop`, e.g. Ctrl-C) it publishes
``/fleet/stop`` (no node ticks after it) and, ``drain`` seconds later, when
the last messages are delivered, it is finished.

After the start it keeps reading the reports: a node that comes back (a
respawned controller or quantizer, a new process start in its report) is
*reconnected* once every edge of it is matched again, on both sides (a peer's
side counts when it matched an endpoint of that node after the new process
started); ``/fleet/connected`` then names the node (key ``node``) with the
fleet time, and the node acts only from then on.
"""

from __future__ import annotations

import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from fleet_core.timing import DRAIN_PARAM, NS, START_LEAD_PARAM, STARTUP_TIMEOUT_PARAM, seconds_to_ns
from fleet_ros.connections import ConnectionReport, parse_report
from fleet_ros.edges import Edge, EdgeBook
from fleet_ros.node_main import main_for
from fleet_ros.node_params import COMMON_PARAMS, ParamSpec, declare
from fleet_ros.qos import DIAGNOSTICS_QOS, FREE_QOS, INPUT_QOS, LATCHED_QOS
from fleet_ros.topics import CONNECTED_TOPIC, CONNECTIONS_TOPIC, DIAGNOSTICS_TOPIC, START_TOPIC, STOP_TOPIC
from fleet_ros.recording import recorded_publisher
from fleet_ros.time_source import host_clock
from fleet_ros.time_sync import BURST_ANSWERS, estimate_topic

from .time_sync_responder import TimeSyncResponder

PARAMS = COMMON_PARAMS + (
    ParamSpec("duration", 1.0, "fleet time [s] at which the run ends", 1e-6, 1e9),
    ParamSpec("controllers", [""], "fully qualified names of the controllers that must be ready"),
    ParamSpec("recorder", "", "fully qualified name of the recorder that must be ready ('' when not recording)"),
    ParamSpec("edges", [""], "every edge of the run's graph, '<topic> <publisher> <subscriber>' (fleet_ros.edges; "
              "'/<ns>/*' stands for an outside plant): the run starts once each is matched in both directions"),
    ParamSpec("connect_timeout", 20.0, "seconds an edge may stay unmatched after both its nodes reported, before "
              "the start fails naming it", 0.1, 1e6),
    *ParamSpec.of((START_LEAD_PARAM,)),  # start_lead (fleet_core.timing.START_LEAD)
    *ParamSpec.of((DRAIN_PARAM,)),  # drain (fleet_core.timing.DRAIN)
    ParamSpec("clock_sync_hosts", [""], "hosts whose clock offset to this one must be estimated before the start "
              "(every host of the run but this one; fleet_ros.time_sync): this node answers their time-sync requests"),
    ParamSpec("clock_bound", 0.0, "seconds: the start waits until every clock_sync_hosts estimate's uncertainty "
              "(half its best round trip) is within this (0: a quarter of control_period)", 0.0, 60.0),
    *ParamSpec.of((STARTUP_TIMEOUT_PARAM,)),  # startup_timeout (fleet_core.timing.STARTUP_TIMEOUT)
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
        self.book = EdgeBook([Edge.parse(e) for e in values["edges"] if e])
        self.connect_timeout = float(values["connect_timeout"])
        #: seconds each edge took to connect before the start (the report and check read them from the bag)
        self.connect_times: dict[Edge, float] = {}
        #: respawned nodes waiting for their edges (monotonic time their new process first reported)
        self.rejoining: dict[str, float] = {}
        self._overdue_logged: set[str] = set()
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
        self.pub_connected = recorded_publisher(self, DiagnosticArray, CONNECTED_TOPIC, FREE_QOS)
        self.sub_diag = self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics,
                                                 DIAGNOSTICS_QOS)
        self.sub_connections = self.create_subscription(DiagnosticArray, CONNECTIONS_TOPIC, self._on_connections,
                                                        INPUT_QOS)
        self.connections = ConnectionReport(self)  # its own side of /fleet/start, /fleet/stop, /fleet/connected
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

    def _on_connections(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for status in msg.status:
            created, endpoints = parse_report(status)
            if self.book.update(status.name, created, endpoints, now) and self.started:
                # a new process of a node the run had (a respawn): cleared once its edges are matched again
                self.rejoining[status.name] = now
                self.get_logger().info(f"{status.name} is back (a new process): waiting for its edges")

    def waiting_for(self) -> str:
        """Who is not ready yet, and what each says it waits for; the edges not matched yet."""
        out = []
        for name, message in self.status.items():
            if name not in self.ready:
                out.append(f"{name} ({message or 'no status yet: not up, or not discovered'})")
        out += [f"{name} (no report on {CONNECTIONS_TOPIC} yet)" for name in self.book.unreported()]
        out += self.clocks_unsynced()
        unmatched = self.book.unmatched()
        if unmatched:
            shown = "; ".join(e.describe() for e in unmatched[:5])
            more = f" and {len(unmatched) - 5} more" if len(unmatched) > 5 else ""
            out.append(f"{len(unmatched)} edge(s) not matched yet: {shown}{more}")
        return ", ".join(out) or "nothing"

    def _connected(self) -> bool:
        """Is every edge matched? Fails the start once one is overdue (connect_timeout)."""
        if self.book.unmatched():
            overdue = self.book.overdue(time.monotonic(), self.connect_timeout)
            if overdue:
                self._fail("the run did not start: " + "; ".join(overdue))
            return False
        return True

    def publish_connected(self, edges: list[Edge], *, node: str = "", fleet_time_ns: int | None = None) -> None:
        """/fleet/connected: each edge with the seconds it took to connect (recorded; check and report read it)."""
        msg = DiagnosticArray()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), NS)
        for e in edges:
            connect = self.book.connect_s(e)
            values = [KeyValue(key="publisher", value=e.publisher), KeyValue(key="subscriber", value=e.subscriber),
                      KeyValue(key="connect_s", value="" if connect is None else f"{connect:.6f}")]
            if node:
                values += [KeyValue(key="node", value=node),
                           KeyValue(key="created", value=str(self.book.reports[node].created))]
            if fleet_time_ns is not None:
                values.append(KeyValue(key="fleet_time", value=f"{fleet_time_ns / NS:.6f}"))
            msg.status.append(DiagnosticStatus(level=DiagnosticStatus.OK, name=e.topic, message=e.describe(),
                                               hardware_id=node, values=values))
        self.pub_connected.publish(msg)

    def _on_timer(self) -> None:
        if self.finished:
            return
        if not self.started:
            if self._connected() and len(self.ready) == len(self.status) and not self.clocks_unsynced():
                self.publish_connected(self.book.edges)
                self._log_connect_times()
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
            elif not self.finished and time.monotonic() - self.created_wall > self.startup_timeout:
                self._fail(f"the run did not start within {self.startup_timeout:g} s: waiting for {self.waiting_for()}")
            return
        now = self.fleet_now()
        if self.rejoining:
            self._clear_rejoining(now)
        if self.stop_ns is None and now >= self.duration_ns:
            self._publish_stop(self.duration_ns)
        if self.stop_ns is not None and now >= self.stop_ns + self.drain_ns:
            self.finished = True
            self.get_logger().info(f"finished at fleet time {self.stop_ns / NS:g} s")

    def _clear_rejoining(self, now_ns: int) -> None:
        """Clear every respawned node whose edges are all matched again (/fleet/connected names it)."""
        mono = time.monotonic()
        for name, since in list(self.rejoining.items()):
            edges = self.book.edges_of(name)
            if not self.book.unmatched(edges):
                del self.rejoining[name]
                self.publish_connected(edges, node=name, fleet_time_ns=now_ns)
                slowest = max((self.book.connect_s(e) or 0.0) for e in edges) if edges else 0.0
                self.get_logger().info(f"{name} reconnected at fleet time {now_ns / NS:.3f} s: {len(edges)} edges "
                                       f"matched again, the slowest in {slowest:.3f} s")
            elif name not in self._overdue_logged:
                overdue = self.book.overdue(mono, self.connect_timeout, edges)
                if overdue:  # it stays inactive (and the check shows it down); the run goes on
                    self._overdue_logged.add(name)
                    self.get_logger().error(f"{name} not reconnected: " + "; ".join(overdue))

    def _log_connect_times(self) -> None:
        times = {e: self.book.connect_s(e) for e in self.book.edges}
        known = {e: t for e, t in times.items() if t is not None}
        self.connect_times = known
        if known:
            slowest = max(known, key=lambda e: known[e])
            self.get_logger().info(f"every edge matched ({len(known)}); the slowest: {slowest.describe()} in "
                                   f"{known[slowest]:.3f} s")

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
