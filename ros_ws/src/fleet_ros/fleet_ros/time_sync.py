"""The in-band clock-offset exchange of a host with the shore (the client side; the shore answers with
fleet_runtime.time_sync_responder).

One process per host runs the **client** (role ``client`` in
fleet_ros.time_source): it sends a stamped request on
``/fleet/time_sync/<host>/request`` (sensor_msgs/TimeReference: header.stamp
= t1 in the host's clock, source = a sequence number), the shore answers on
``/fleet/time_sync/<host>/response`` (header.stamp = t3, time_ref = t2 in the
shore's clock, source echoed) and the client takes t4 on arrival; the four
go into fleet_core.clock_sync.ClockOffsetEstimator. First a burst, one
request every BURST_PERIOD_S until BURST_ANSWERS answers are in (the start
waits for it, and for an estimate within the bound: this measures offset and
drift before the start), then a train of TRAIN requests TICK_S apart every
RUN_PERIOD_S (the estimator keeps the shortest trips of each train): about
0.8 kbit/s per host. Both topics are best effort, volatile, depth 1: on a
lossy link an exchange is lost, never repaired (a repaired request would
carry the delay of its repair), and the next one replaces it.

The client publishes the host's estimate (fleet_core.clock_sync.ESTIMATE_KEYS)
on ``/fleet/clock/<host>`` (reliable, latched, depth 1) every ESTIMATE_EVERY
answers of the burst, at its end and after each train, and sets it in its
process's HostClock; the host's other processes (role ``follow``) take it
from there: one exchange per host, not per process, so the traffic on the
host's link does not grow with its processes (a response topic read by
several processes of a host would cross the link once per process), and
the recorder puts the estimates into the bag.
"""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import TimeReference

from fleet_core.clock_sync import (ESTIMATE_TOPIC_PREFIX, SYNC_TOPIC_PREFIX, ClockOffsetEstimator, ClockSyncError,
                                   estimate_of_values, estimate_values)
from .qos import LATCHED_QOS
from .recording import recorded_publisher
from .stamps import time_ns_of
from .time_source import HostClock, host_clock

#: The exchange's QoS: best effort, volatile, the newest only (see the module docstring).
SYNC_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
                      history=HistoryPolicy.KEEP_LAST, depth=1)
#: The client's one timer; every period of the exchange is a multiple of it.
TICK_S = 0.1
BURST_PERIOD_S = 0.2
BURST_ANSWERS = 24
ESTIMATE_EVERY = 6
RUN_PERIOD_S = 8.0
TRAIN = 3
#: A request not answered within this long is forgotten.
PENDING_S = 5.0
#: Wire overhead of one message [bytes]: IPv4 + UDP (28), RTPS header (20), INFO_TS (12), DATA header (24),
#: encapsulation (4); added to the serialized size in the traffic counts.
WIRE_OVERHEAD = 88


def request_topic(host: str) -> str:
    return f"{SYNC_TOPIC_PREFIX}{host}/request"


def response_topic(host: str) -> str:
    return f"{SYNC_TOPIC_PREFIX}{host}/response"


def estimate_topic(host: str) -> str:
    return f"{ESTIMATE_TOPIC_PREFIX}{host}"


def _stamp(msg_time: Any, ns: int) -> None:
    msg_time.sec, msg_time.nanosec = divmod(ns, 1_000_000_000)


def _size(msg: TimeReference) -> int:
    return WIRE_OVERHEAD + 8 + 4 + len(msg.header.frame_id) + 1 + 8 + 4 + len(msg.source) + 1


class TimeSyncClient:
    """The host's side of the exchange, on ``node`` (see the module docstring)."""

    def __init__(self, node: Node, clock: HostClock) -> None:
        self.node = node
        self.clock = clock
        self.host = clock.host
        self.estimator = ClockOffsetEstimator()
        self.seq = 0
        self.pending: dict[int, int] = {}
        self.exchanges = self.answers = self.bytes_out = self.bytes_in = 0
        self.pub_request = node.create_publisher(TimeReference, request_topic(self.host), SYNC_QOS)
        self.sub_response = node.create_subscription(TimeReference, response_topic(self.host), self._on_response,
                                                     SYNC_QOS)
        self.pub_estimate = recorded_publisher(node, DiagnosticArray, estimate_topic(self.host), LATCHED_QOS)
        self.bursting = True
        self.ticks = 0
        self.timer = node.create_timer(TICK_S, self._on_tick)

    def _on_tick(self) -> None:
        """The schedule: a request every BURST_PERIOD_S in the burst; then trains, the estimate after each."""
        self.ticks += 1
        if self.bursting:
            if self.ticks % round(BURST_PERIOD_S / TICK_S) == 0:
                self._send()
            return
        phase = self.ticks % round(RUN_PERIOD_S / TICK_S)
        if phase < TRAIN:
            self._send()
        elif phase == TRAIN + 5:  # the train's answers are in (or lost)
            self.publish_estimate()

    def _send(self) -> None:
        self.seq += 1
        msg = TimeReference(source=str(self.seq))
        msg.header.frame_id = self.host
        t1 = self.clock.system_ns()
        _stamp(msg.header.stamp, t1)
        self.pending[self.seq] = t1
        self.pub_request.publish(msg)
        self.exchanges += 1
        self.bytes_out += _size(msg)
        for s in [s for s, t in self.pending.items() if t1 - t > PENDING_S * 1e9]:
            del self.pending[s]

    def _on_response(self, msg: TimeReference) -> None:
        t4 = self.clock.system_ns()
        self.bytes_in += _size(msg)
        try:
            t1 = self.pending.pop(int(msg.source))
        except (KeyError, ValueError):
            return  # not ours, or forgotten
        try:
            est = self.estimator.add(t1, time_ns_of(msg.time_ref), time_ns_of(msg.header.stamp), t4)
        except ClockSyncError as exc:
            self.node.get_logger().warning(f"time sync: exchange dropped: {exc}")
            return
        self.answers += 1
        self.clock.estimate = est
        if self.bursting and (self.answers % ESTIMATE_EVERY == 0 or self.answers >= BURST_ANSWERS):
            self.publish_estimate()
        if self.bursting and self.answers >= BURST_ANSWERS:
            self.bursting = False
            self.ticks = 0

    def publish_estimate(self) -> None:
        est = self.clock.estimate
        if est is None:
            return
        values = estimate_values(est, corrected=self.clock.correct, exchanges=self.exchanges, answers=self.answers,
                                 bytes_out=self.bytes_out, bytes_in=self.bytes_in)
        msg = DiagnosticArray()
        # stamped in fleet time like every record of the run (0 before the start); t_ref says when it holds
        epoch = self.clock.epoch_ns
        _stamp(msg.header.stamp, max(0, self.clock.shore_ns() - epoch) if epoch is not None else 0)
        msg.status = [DiagnosticStatus(
            level=DiagnosticStatus.OK, name=self.host, hardware_id=self.host,
            message=f"offset {est.offset_ns / 1e6:+.3f} ms +- {est.uncertainty_ns / 1e6:.3f} ms, "
                    f"drift {est.drift_ppm:+.1f} ppm" + ("" if self.clock.correct else " (not corrected)"),
            values=[KeyValue(key=k, value=v) for k, v in values.items()])]
        self.pub_estimate.publish(msg)


class TimeSyncFollower:
    """Another process of the host: takes the host's estimate from its client."""

    def __init__(self, node: Node, clock: HostClock) -> None:
        self.clock = clock
        self.sub = node.create_subscription(DiagnosticArray, estimate_topic(clock.host), self._on_estimate,
                                            LATCHED_QOS)

    def _on_estimate(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == self.clock.host:
                try:
                    self.clock.estimate = estimate_of_values({kv.key: kv.value for kv in status.values})
                except ClockSyncError:
                    continue


_ATTACHED: object | None = None


def attach_time_sync(node: Node) -> object | None:
    """Once per process: the client or follower of its host's estimate, on ``node`` (None: no hosts)."""
    global _ATTACHED
    if _ATTACHED is None:
        clock = host_clock()
        if clock.role == "client":
            _ATTACHED = TimeSyncClient(node, clock)
        elif clock.role == "follow":
            _ATTACHED = TimeSyncFollower(node, clock)
        else:
            _ATTACHED = False
    return _ATTACHED or None
