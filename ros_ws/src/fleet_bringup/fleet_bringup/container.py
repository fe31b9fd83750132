"""container: several fleet nodes in one process, on one executor.

    python -m fleet_bringup.container --node vessel_sim@/vessel_1/vessel_sim \\
        --node vessel_controller@/vessel_1/controller --ros-args --params-file a.yaml ...

Each ``--node KIND@/namespace/name`` creates one node; parameter files are
keyed by the node's fully qualified name, so the same files serve a node run
alone (``ros2 run``) and in a container. The nodes still talk only over
topics (intra-process delivery is an rmw detail).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable

from rclpy.node import Node

from fleet_ros.node_support import profiled, run_nodes

#: Node kinds: the executable name of each node, and its class.
NODE_CLASSES = {
    "vessel_sim": "vessel_sim.node:VesselSimNode",
    "quantizer_node": "quantizer_node.node:QuantizerNode",
    "vessel_controller": "vessel_controller.node:VesselControllerNode",
    "leader_node": "leader_node.node:LeaderNode",
    "recorder": "fleet_bringup.recorder:RecorderNode",
    "lockstep": "fleet_bringup.lockstep:LockstepNode",
    "monitor": "fleet_bringup.monitor:GraphMonitorNode",
    "fleet_clock": "fleet_bringup.fleet_clock:FleetClockNode",
}


def node_factory(spec: str) -> Callable[[], Node]:
    """Factory of ``KIND@/namespace/name``."""
    kind, sep, fqn = spec.partition("@")
    if not sep or kind not in NODE_CLASSES or not fqn.startswith("/"):
        raise ValueError(f"--node {spec!r}: expected KIND@/namespace/name with KIND in {', '.join(NODE_CLASSES)}")
    namespace, _, name = fqn.rpartition("/")
    module, _, cls_name = NODE_CLASSES[kind].partition(":")
    cls = getattr(importlib.import_module(module), cls_name)
    return lambda: cls(node_name=name, namespace=namespace or "/")  # type: ignore[no-any-return]


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv if argv is None else argv)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    own = argv[1: len(argv) - len(ros_args)] if ros_args else argv[1:]
    parser = argparse.ArgumentParser(prog="container", description=__doc__.split("\n")[0])
    parser.add_argument("--node", action="append", required=True, help="KIND@/namespace/name (repeatable)")
    args = parser.parse_args(own)
    try:
        factories = [node_factory(s) for s in args.node]
    except ValueError as exc:
        parser.error(str(exc))
    sys.exit(profiled(lambda: run_nodes(factories, [argv[0], *ros_args])))


if __name__ == "__main__":
    main()
