"""The shore's side of the clock-offset exchange (fleet_ros.time_sync is the hosts' side).

Created by ``/fleet_clock`` (fleet_runtime.fleet_clock), next to the clock
the fleet counts its time in: for every host of the run it answers each
request on ``/fleet/time_sync/<host>/request`` at once on
``/fleet/time_sync/<host>/response`` with the time the request arrived (t2,
``time_ref``) and the time the answer leaves (t3, ``header.stamp``), both
read from the shore's clock (fleet_ros.time_source), the request's sequence
number echoed in ``source``. One response topic per host, so an answer
crosses only the link of the host that asked.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import partial

from rclpy.node import Node
from sensor_msgs.msg import TimeReference

from fleet_ros.time_source import host_clock
from fleet_ros.time_sync import SYNC_QOS, request_topic, response_topic


class TimeSyncResponder:
    """Answers every host's time-sync requests on ``node`` (see the module docstring)."""

    def __init__(self, node: Node, hosts: Sequence[str]) -> None:
        self.clock = host_clock()
        self.answered: dict[str, int] = {h: 0 for h in hosts}
        self.pubs = {h: node.create_publisher(TimeReference, response_topic(h), SYNC_QOS) for h in hosts}
        self.subs = [node.create_subscription(TimeReference, request_topic(h),
                                              partial(self._answer, h), SYNC_QOS) for h in hosts]

    def _answer(self, host: str, request: TimeReference) -> None:
        t2 = self.clock.system_ns()
        answer = TimeReference(source=request.source)
        answer.header.frame_id = host
        answer.time_ref.sec, answer.time_ref.nanosec = divmod(t2, 1_000_000_000)
        t3 = self.clock.system_ns()
        answer.header.stamp.sec, answer.header.stamp.nanosec = divmod(t3, 1_000_000_000)
        self.pubs[host].publish(answer)
        self.answered[host] += 1
