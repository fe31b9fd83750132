"""Adding the graph monitor of a run (fleet_runtime.graph_monitor) to a prepared plan.

run.py adds it by default (``--no-monitor`` leaves it out). It lives beside
rundir.prepare_run, not in it: the monitor is a guard of the run, not part
of the fleet, and the plan it checks is exactly the one prepare_run wrote.
"""

from __future__ import annotations

import dataclasses

import yaml

from fleet_ros.topics import MONITOR_NODE

from .rundir import NodeEntry, RunPlan, _write_params


def add_monitor(plan: RunPlan, *, fail_on_intruder: bool, period: float = 0.2) -> RunPlan:
    """The plan with the monitor node (its params file written, nodes.yaml updated)."""
    expected = plan.topology.control_publishers()
    fname = f"root.{MONITOR_NODE}.yaml"
    fqn = f"/{MONITOR_NODE}"
    _write_params(plan.run_dir / "params" / fname, fqn, {
        "use_sim_time": False, "control_topics": list(expected), "expected_publishers": list(expected.values()),
        "period": float(period), "fail_on_intruder": bool(fail_on_intruder),
    })
    entry = NodeEntry("fleet_runtime", "monitor", "/", MONITOR_NODE, f"params/{fname}", MONITOR_NODE)
    nodes_yaml = plan.run_dir / "nodes.yaml"
    doc = yaml.safe_load(nodes_yaml.read_text(encoding="utf-8"))
    doc["nodes"].append(dataclasses.asdict(entry))
    nodes_yaml.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return dataclasses.replace(plan, nodes=(*plan.nodes, entry))
