"""container: several fleet nodes in one process, on one executor.

    python -m fleet_runtime.container --node vessel_sim@/vessel_1/vessel_sim \\
        --node vessel_controller@/vessel_1/controller --ros-args --params-file a.yaml ...

Each ``--node KIND@/namespace/name`` creates one node; parameter files are
keyed by the node's fully qualified name, so the same files serve a node run
alone (``ros2 run``) and in a container. The nodes talk over topics, but for
a follower whose plant, quantizer and controller are all here, free-running:
their on-board chain runs by direct calls in the plant's tick
(:mod:`fleet_runtime.chain`), every topic still published.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable

from rclpy.node import Node

from fleet_ros.node_main import profiled, run_nodes
from fleet_ros.registry import NODE_KINDS

from .chain import link_vessel_chains


def node_factory(spec: str) -> Callable[[], Node]:
    """Factory of ``KIND@/namespace/name``."""
    kind, sep, fqn = spec.partition("@")
    if not sep or kind not in NODE_KINDS or not fqn.startswith("/"):
        raise ValueError(f"--node {spec!r}: expected KIND@/namespace/name with KIND in {', '.join(NODE_KINDS)}")
    namespace, _, name = fqn.rpartition("/")
    module, _, cls_name = NODE_KINDS[kind].partition(":")
    cls = getattr(importlib.import_module(module), cls_name)
    return lambda: cls(node_name=name, namespace=namespace or "/")


def main(argv: list[str] | None = None) -> None:
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else argv)
    own = remove_ros_args(args=argv)[1:]
    parser = argparse.ArgumentParser(prog="container", description=__doc__.split("\n")[0])
    parser.add_argument("--node", action="append", required=True, help="KIND@/namespace/name (repeatable)")
    args = parser.parse_args(own)
    try:
        factories = [node_factory(s) for s in args.node]
    except ValueError as exc:
        parser.error(str(exc))
    sys.exit(profiled(lambda: run_nodes(factories, argv, setup=link_vessel_chains)))


if __name__ == "__main__":
    main()
