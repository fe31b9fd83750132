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
run is quiet. It then computes, while it waits, everything of building a
fleet node that a process computes once and keeps (:func:`warm_up`: the
message definitions and QoS strings its recorded publishers write into its
part, the serialized templates of its messages, the lazy imports behind
them), and waits on stdin. At the kill the supervisor writes the
resume arguments there (``--params-file <resume.yaml>``); the spare marks
that instant as its process start (what its connection report carries,
fleet_ros.connections), creates the node in the same participant with those
arguments (``cli_args``: the node classes that can be respawned take them),
so only the new endpoints have to be discovered, and then destroys the
placeholder (not before: rmw_fastrtps deletes a context's participant with
its last node).

Why the node itself is not built ahead: an rcl node's name is fixed when it
is created, and a node built under its final name before the kill would be
a second ``/vessel_1/controller`` in the graph (``ros2 node list`` warns of
duplicate names, ``ros2 param`` reaches either), with endpoints that match
the live fleet (its tau writer a second publisher of the plant's tau, its
readers peers in every connection report) while the real node still runs.
Measured beside a busy core (the paper example, ``--hosts per-vessel
--group node``, a controller's spare): building the node took 1.40-1.43 s of
wall time, 1.08 s of it in the recording layer (0.69 s importing rosbags'
type store for the message definitions, 0.27 s PyYAML for the QoS strings)
and 0.14 s serializing the message templates (fleet_ros.wire); rclpy's own
part (the node, its parameters, 11 publishers, 8 subscriptions, 6
parameter services) 0.3 s. :func:`warm_up` takes all but rclpy's part
ahead.

End of file on stdin, SIGINT or SIGTERM while waiting (the run ended before
the kill, or the supervisor died: the spare asks for SIGINT at its parent's
death, as every node process does) dismisses the spare: exit status 0.
"""

from __future__ import annotations

import os
import select
import shlex
import sys
import time
from collections.abc import Callable

from rclpy.node import Node
from rclpy.qos import QoSProfile

from fleet_bag.qos import qos_yaml_string
from fleet_bag.typesupport import message_definition
from fleet_core.layouts import BODY, FOLLOWER_QUANTITIES, LEADER_QUANTITIES

from . import connections, qos
from .recording import qos_spec
from .registry import SPARE_ENV
from .stamps import WORLD_FRAME, message_class
from .topics import TOPIC_TABLE
from .wire import layout_wire, named_wire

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


def warm_up(namespace: str) -> None:
    """Compute what building a fleet node in ``namespace`` computes once per process and caches: the message
    definition of every type of the topic table (a recorded publisher writes it into the part), the QoS string
    of every profile of fleet_ros.qos, the wire of every quantity in the frame its node publishes it in. No
    endpoint, no file: the process stays invisible to the fleet (see the module docstring)."""
    for row in TOPIC_TABLE:
        message_definition(row.type)
    for profile in vars(qos).values():
        if isinstance(profile, QoSProfile):
            qos_yaml_string([qos_spec(profile)])
    ns = namespace.strip("/")
    for quantity in (*FOLLOWER_QUANTITIES.values(), *LEADER_QUANTITIES.values()):
        if quantity.named:
            named_wire(quantity.leaf)
        else:  # the body frame of this follower (its tau: "<ns>/base_link", as the nodes name it), else the world
            body = BODY.format(ns=ns) if ns else BODY.rpartition("/")[2]
            layout_wire(message_class(quantity.msgtype), body if quantity.frame == BODY else WORLD_FRAME)


class Spare:
    """The waiting part of a spare process (see the module docstring); created once rclpy is initialised."""

    def __init__(self, args: list[str] | None) -> None:
        argv = sys.argv if args is None else args
        name = _remapped(argv, "__node") or "node"
        namespace = _remapped(argv, "__ns") or "/"
        # the process's own remaps would rename it to the node it stands in for: ignore them
        self.placeholder: Node | None = Node(f"{name}_spare", namespace=namespace, use_global_arguments=False,
                                             start_parameter_services=False, enable_rosout=False)
        warm_up(namespace)
        # when it is ready, in the node's log: a spare still warming up at the fleet's start competes with it
        self.placeholder.get_logger().info(
            f"spare ready: {(time.time_ns() - connections.PROCESS_START_NS) / 1e9:.3f} s after its process started")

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
