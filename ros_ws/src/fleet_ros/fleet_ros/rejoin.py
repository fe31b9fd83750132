"""A respawned node's way back into a running free-running fleet (run.py --respawn).

A controller or quantizer started again after a kill (its parameter
``respawned`` true, set by the supervisor's fault driver with the state it
resumes from) must not act on a graph it is not part of yet: its outputs
would reach nobody, or its inputs be stale. So it waits until the fleet
clock names this process on ``/fleet/connected`` (every edge of the node
matched again in both directions, fleet_runtime.fleet_clock), then acts from
the next instant on and says so on ``/fleet/restarts``: the fleet time it
acts from and the state it resumed from, which the offline check starts
from (fleet_analysis.restarts).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from . import connections
from .free_ticker import FleetTime
from .qos import FREE_QOS, INPUT_QOS
from .recording import recorded_publisher
from .topics import CONNECTED_TOPIC, RESTARTS_TOPIC

#: Values of the ``event`` key on /fleet/restarts.
KILLED, RESUMED = "killed", "resumed"


def restart_status(node: str, event: str, values: Mapping[str, str]) -> DiagnosticStatus:
    """One status of /fleet/restarts."""
    return DiagnosticStatus(level=DiagnosticStatus.WARN, name=node, hardware_id=node, message=f"{node} {event}",
                            values=[KeyValue(key="event", value=event),
                                    *(KeyValue(key=k, value=v) for k, v in values.items())])


class Rejoin:
    """Waits for the fleet clock to clear this process of ``node``; then ``cleared_ns`` is the fleet time of the
    clearance and :meth:`resumed` reports where it resumed from."""

    def __init__(self, node: Node, fleet: FleetTime, on_clear: Callable[[int], None] | None = None) -> None:
        self.node = node
        self.fleet = fleet
        self.name = node.get_fully_qualified_name()
        self.cleared_ns: int | None = None
        self.on_clear = on_clear
        self.pub = recorded_publisher(node, DiagnosticArray, RESTARTS_TOPIC, FREE_QOS)
        self.sub = node.create_subscription(DiagnosticArray, CONNECTED_TOPIC, self._on_connected, INPUT_QOS)
        node.get_logger().info("respawned: acting only once every edge of this node is matched again")

    @property
    def cleared(self) -> bool:
        return self.cleared_ns is not None

    def _on_connected(self, msg: Any) -> None:
        if self.cleared or not self.fleet.started:
            return
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.hardware_id == self.name and values.get("created") == str(connections.PROCESS_START_NS):
                self.cleared_ns = self.fleet.now()
                self.node.get_logger().info(f"every edge matched again: acting from fleet time "
                                            f"{self.cleared_ns / 1e9:.3f} s")
                if self.on_clear is not None:
                    self.on_clear(self.cleared_ns)
                return

    def resumed(self, from_ns: int, state: Mapping[str, str]) -> None:
        """Say on /fleet/restarts that this process acts from fleet time ``from_ns``, resumed from ``state``."""
        msg = DiagnosticArray(status=[restart_status(self.name, RESUMED, {"from": str(from_ns), **state})])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(max(from_ns, 0), 1_000_000_000)
        self.pub.publish(msg)
