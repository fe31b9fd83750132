"""Adding the graph monitor of a run (fleet_runtime.graph_monitor) to a prepared plan.

run.py adds it by default (``--no-monitor`` leaves it out). It lives beside
rundir.prepare_run, not in it: the monitor is a guard of the run, not part
of the fleet, and the plan it checks is exactly the one prepare_run wrote.
"""

from __future__ import annotations

from fleet_ros.topics import MONITOR_NODE

from .rundir import NodeEntry, RunPlan, add_node


def add_monitor(plan: RunPlan, *, fail_on_intruder: bool, period: float = 0.2) -> RunPlan:
    """The plan with the monitor node (its params file written, nodes.yaml updated)."""
    expected = plan.topology.control_publishers()
    entry = NodeEntry("fleet_runtime", "monitor", "/", MONITOR_NODE, f"params/root.{MONITOR_NODE}.yaml", MONITOR_NODE)
    return add_node(plan, entry, {
        "use_sim_time": False, "control_topics": list(expected), "expected_publishers": list(expected.values()),
        "period": float(period), "fail_on_intruder": bool(fail_on_intruder),
    })
