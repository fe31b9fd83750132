"""The graph monitor of a run (fleet_runtime.graph_monitor): a guard node that rundir.prepare_run writes with the plan.

run.py adds it by default (``--no-monitor`` leaves it out). It is a guard of
the run, not part of the fleet: its parameters are what the plan's topology
expects of the fleet's publishers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fleet_ros.topics import MONITOR_NODE, Topology

from .rundir import NodeEntry


@dataclass(frozen=True)
class Monitor:
    """The graph monitor (a rundir.Guard): ``fail_on_intruder`` fails the run on a foreign publisher."""

    fail_on_intruder: bool
    period: float = 0.2

    def node(self, topology: Topology) -> tuple[NodeEntry, dict[str, Any]]:
        expected = topology.control_publishers()
        entry = NodeEntry("fleet_runtime", "monitor", "/", MONITOR_NODE, f"params/root.{MONITOR_NODE}.yaml",
                          MONITOR_NODE)
        return entry, {"use_sim_time": False, "control_topics": list(expected),
                       "expected_publishers": list(expected.values()), "period": float(self.period),
                       "fail_on_intruder": bool(self.fail_on_intruder)}
