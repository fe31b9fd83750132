"""A spare process: a node's process started ahead of a restart, its code loaded, waiting to become the node.

``run.py --respawn`` restarts a killed controller or quantizer. A fresh
process first spends about 0.5 s of CPU importing rclpy, NumPy and the
fleet's packages (3-4 s of wall time on a loaded machine), then creates its
DDS participant, which every peer must discover (across ``--hosts``, over
the emulated links) before any of its endpoints can match; all that time its
vessel coasted without control (the plant's tau held for ``tau_timeout``,
then zero) and, with the paper example's gains, the loop diverged after it.

So the supervisor (fleet_bringup.fault_driver) starts, for each planned kill,
a *spare* of the victim's process with the run: the same command line, host
and environment, plus :data:`fleet_ros.registry.SPARE_ENV`. It imports the
node's module as any start does (``python -m vessel_controller.node``), then
:class:`Spare` (from fleet_ros.node_main.run_nodes) initialises rclpy with
the process's arguments and creates a placeholder node, ``<name>_spare`` in
the node's namespace, with no endpoint of the fleet's graph (no parameter
services, no rosout): its participant is discovered by every peer while the
run is quiet. It then waits on stdin. At the kill the supervisor writes the
resume arguments there (``--params-file <resume.yaml>``); the spare marks
that instant as its process start (what its connection report carries,
fleet_ros.connections), creates the node in the same participant with those
arguments (``cli_args``: the node classes that can be respawned take them),
so only the new endpoints have to be discovered, and then destroys the
placeholder (not before: rmw_fastrtps deletes a context's participant with
its last node).

End of file on stdin, SIGINT or SIGTERM while waiting (the run ended before
the kill, or the supervisor died: the spare asks for SIGINT at its parent's
death, as every node process does) dismisses the spare: exit status 0.
"""

from __future__ import annotations

import os
import select
import shlex
import sys
from collections.abc import Callable

from rclpy.node import Node

from . import connections
from .registry import SPARE_ENV

#: Seconds between two looks at the stop signals while waiting on stdin.
_WAIT_SLICE_S = 0.2


def is_spare() -> bool:
    return bool(os.environ.get(SPARE_ENV))


def _remapped(args: list[str], key: str) -> str | None:
    """The value of the ``-r key:=value`` remap in ``args`` (None: not remapped)."""
    for a in args:
        if a.startswith(f"{key}:="):
            return a.partition(":=")[2]
    return None


class Spare:
    """The waiting part of a spare process (see the module docstring); created once rclpy is initialised."""

    def __init__(self, args: list[str] | None) -> None:
        argv = sys.argv if args is None else args
        name = _remapped(argv, "__node") or "node"
        namespace = _remapped(argv, "__ns") or "/"
        # the process's own remaps would rename it to the node it stands in for: ignore them
        self.placeholder: Node | None = Node(f"{name}_spare", namespace=namespace, use_global_arguments=False,
                                             start_parameter_services=False, enable_rosout=False)

    def wait(self, stop: list[int]) -> list[str] | None:
        """Block until the supervisor sends the line of arguments (returned, split) or dismisses the spare
        (None): end of file, or a signal in ``stop`` (fleet_ros.node_main.ros_session's list)."""
        stdin = sys.stdin
        while not stop:
            ready, _, _ = select.select([stdin], [], [], _WAIT_SLICE_S)
            if ready:
                line = stdin.readline()
                if not line.strip():
                    return None
                connections.mark_process_start()
                if self.placeholder is not None:  # when the node's own log starts, in the same log: how long it took
                    self.placeholder.get_logger().info("resume arguments received: becoming the node")
                return shlex.split(line)
        return None

    def close(self) -> None:
        """Destroy the placeholder: once the node exists (rmw_fastrtps deletes a context's participant with its
        last node, and a new one would have to be discovered again)."""
        if self.placeholder is not None:
            self.placeholder.destroy_node()
            self.placeholder = None


def with_arguments(factory: Callable[..., Node], extra: list[str]) -> Callable[[], Node]:
    """``factory`` creating its node with the node-local ROS arguments ``extra`` (``cli_args``)."""
    cli_args = ["--ros-args", *extra]

    def create() -> Node:
        return factory(cli_args=cli_args)

    return create
