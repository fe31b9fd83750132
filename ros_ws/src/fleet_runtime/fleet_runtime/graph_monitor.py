"""monitor: the graph monitor of a run, which catches intruders on the control topics.

Every ``period`` seconds it asks the ROS graph who publishes on each watched
topic (``control_topics``; the run's plan gives, in ``expected_publishers``,
the one node allowed on each). A publisher from any other node is an
intruder: it is logged once per (node, topic) as an error and published on
``/monitor/intruders`` (diagnostic_msgs/DiagnosticArray, level ERROR, the
node and topic as key/values; reliable and transient-local, so the recorder
keeps it in the bag). With ``fail_on_intruder`` (lockstep runs) the monitor
then exits with status 1, which fails the run naming the monitor and, in its
log tail, the intruder.

What it cannot see without DDS security (SROS2): a process that takes the
expected node's name, or writes raw DDS with forged participant data. The
graph only reports what participants announce.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from fleet_ros.node_main import main_for
from fleet_ros.node_params import ConfigError, ParamSpec, declare
from fleet_ros.topics import INTRUDERS_TOPIC
from fleet_ros.recording import recorded_publisher

PARAMS = (
    ParamSpec("control_topics", [""], "topics to watch (fleet control topics of the run)"),
    ParamSpec("expected_publishers", [""], "fully qualified name of the one node allowed to publish on each "
                                           "topic, in the order of control_topics"),
    ParamSpec("period", 0.2, "seconds between two looks at the graph", 0.01, 60.0),
    ParamSpec("fail_on_intruder", False, "exit with status 1 once an intruder is reported (lockstep runs)"),
)

#: History of the reports: every intruder of a run fits.
REPORT_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                        history=HistoryPolicy.KEEP_LAST, depth=100)
#: What rmw reports as the node of an endpoint whose participant info is not in yet.
UNKNOWN_NAME = "_NODE_NAME_UNKNOWN_"
UNNAMED_GRACE_S = 5.0
#: After a report, how long a failing monitor waits for its subscribers (the recorder) to acknowledge it.
ACK_TIMEOUT_S = 3.0


def fqn_of(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


class GraphMonitorNode(Node):
    """Graph monitor; see the module docstring."""

    def __init__(self, *, node_name: str = "monitor", namespace: str | None = None) -> None:
        super().__init__(node_name, namespace=namespace)
        values = declare(self, PARAMS)
        topics = [t for t in values["control_topics"] if t]
        expected = [e for e in values["expected_publishers"] if e]
        if len(topics) != len(expected):
            raise ConfigError(f"{self.get_fully_qualified_name()}: control_topics ({len(topics)}) and "
                              f"expected_publishers ({len(expected)}) must have the same length")
        self.expected = dict(zip(topics, expected))
        self.fail_on_intruder = bool(values["fail_on_intruder"])
        self.reported: set[tuple[str, str]] = set()
        self.unnamed: dict[bytes, float] = {}
        self.finished = False
        self.exit_status = 0
        self.fail_deadline: float | None = None
        self.pub = recorded_publisher(self, DiagnosticArray, INTRUDERS_TOPIC, REPORT_QOS)
        self.timer = self.create_timer(float(values["period"]), self.look)

    def intruders(self) -> list[tuple[str, str]]:
        """(node, topic) of every publisher on a watched topic that is not the expected node.

        DDS announces an endpoint before ROS tells which node owns it (the
        participant's ``ros_discovery_info``): such a publisher counts only if
        it stays nameless for UNNAMED_GRACE_S.
        """
        out = []
        now = time.monotonic()
        for topic, want in self.expected.items():
            for info in self.get_publishers_info_by_topic(topic):
                if info.node_name == UNKNOWN_NAME:
                    first = self.unnamed.setdefault(bytes(info.endpoint_gid), now)
                    if now - first >= UNNAMED_GRACE_S:
                        out.append((f"(a nameless DDS participant, no ROS node info for {UNNAMED_GRACE_S:g} s)",
                                    topic))
                    continue
                who = fqn_of(info.node_namespace, info.node_name)
                if who != want:
                    out.append((who, topic))
        return out

    def look(self) -> None:
        if self.fail_deadline is not None:
            # failing: leave once the report is acknowledged (bounded), so the bag holds it
            if self.pub.wait_for_all_acked(timeout=Duration(seconds=0)) or time.monotonic() > self.fail_deadline:
                self.finished = True
            return
        new = [x for x in self.intruders() if x not in self.reported]
        if not new:
            return
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        for who, topic in new:
            self.reported.add((who, topic))
            allowed = self.expected[topic]
            text = f"intruder: node {who} publishes on {topic} (only {allowed} may)"
            self.get_logger().error(text)
            msg.status.append(DiagnosticStatus(
                level=DiagnosticStatus.ERROR, name=self.get_fully_qualified_name(), message=text,
                hardware_id=who, values=[KeyValue(key="node", value=who), KeyValue(key="topic", value=topic),
                                         KeyValue(key="expected", value=allowed)]))
        self.pub.publish(msg)
        if self.fail_on_intruder:
            self.exit_status = 1
            self.fail_deadline = time.monotonic() + ACK_TIMEOUT_S


main = main_for(GraphMonitorNode)


if __name__ == "__main__":
    main()
