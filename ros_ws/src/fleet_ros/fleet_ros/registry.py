"""The node kinds of the fleet and how a process that hosts them is started (pure, no rclpy).

One registry for the supervisor (which starts ``python -m <module>`` per node),
the container (which creates the classes in one process) and the docs.
"""

from __future__ import annotations

#: Node kinds (the executables of the packages) -> ``module:Class``; ``python -m <module>``
#: runs one alone, the container creates the class. The one registry of the nodes.
NODE_KINDS = {
    "vessel_sim": "vessel_sim.node:VesselSimNode",
    "plant_adapter": "vessel_sim.adapter:PlantAdapterNode",
    "quantizer_node": "quantizer_node.node:QuantizerNode",
    "vessel_controller": "vessel_controller.node:VesselControllerNode",
    "leader_node": "leader_node.node:LeaderNode",
    "recorder": "fleet_runtime.recorder:RecorderNode",
    "lockstep": "fleet_runtime.lockstep:LockstepNode",
    "fleet_clock": "fleet_runtime.fleet_clock:FleetClockNode",
    "monitor": "fleet_runtime.graph_monitor:GraphMonitorNode",
    "live_view": "fleet_runtime.live_view:LiveViewNode",
}


#: The node kinds of the control loop (free-running: their processes run at ``free_running.nice``, each in a
#: session of its own: fleet_ros.priority).
LOOP_KINDS = frozenset({"vessel_sim", "plant_adapter", "quantizer_node", "vessel_controller", "leader_node"})


def node_module(kind: str) -> str:
    """The module that runs a node of ``kind`` as a process (``python -m``)."""
    return NODE_KINDS[kind].partition(":")[0]


#: Set by a supervisor in a child's environment: the signal (name) the child asks the
#: kernel for when its parent dies, and the parent's PID (to catch a parent gone already).
PARENT_DEATH_SIGNAL_ENV = "FLEET_PARENT_DEATH_SIGNAL"
PARENT_PID_ENV = "FLEET_PARENT_PID"
#: Set (to any non-empty value) in a spare's environment: the process waits to become its node (fleet_ros.spare).
SPARE_ENV = "FLEET_SPARE"
