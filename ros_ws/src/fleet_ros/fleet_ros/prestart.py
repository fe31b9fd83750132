"""Re-sending the last message of a best-effort topic until the fleet starts.

Under a communication policy with ``reliability: best_effort``
(fleet_core.communication) nothing latches a value: a message published
before a subscriber matched it (DDS discovery is asynchronous) is gone, and
before ``/fleet/start`` nothing ticks, so nothing would follow it. The fleet
clock starts a run only once every controller holds its inputs, so the first
values (p0(0), the q of the first plant sample) are re-sent, the same bytes
(same stamp, same value: a repeat, not an event), every PRESTART_REPEAT_S
until the start. Under ``reliable`` the writers' transient-local history does
this and the timer is not created.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rclpy.node import Node

from .free_ticker import FleetTime
from .stamped_io import StampedOut

#: Seconds between two repeats of the first values before the start.
PRESTART_REPEAT_S = 0.2


class PrestartRepeat:
    """Re-publishes the last message of each output every PRESTART_REPEAT_S until ``fleet`` has started."""

    def __init__(self, node: Node, fleet: FleetTime, reliability: str, outputs: Sequence[StampedOut]) -> None:
        self.fleet = fleet
        self.outputs = list(outputs)
        self.timer: Any = (node.create_timer(PRESTART_REPEAT_S, self._repeat)
                           if reliability == "best_effort" else None)

    def _repeat(self) -> None:
        if self.fleet.started:
            self.timer.cancel()
            return
        for out in self.outputs:
            if out.last is not None:
                out.publisher.publish(out.last)
