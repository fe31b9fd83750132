"""run.py --live: the live view of a run (fleet_runtime.live_view), its options checked; a guard of the plan.

The live view is a node of the run's own, like the graph monitor: its own
process (fleet_bringup.processes never puts it into a container, so the
WebSocket server it holds cannot slow a fleet process), on the supervisor's
host (shore) with --hosts. ``check_live`` runs before anything is written or
started: a port outside 1..65535, a host that is not an address of this
machine, or a port already taken is bad input.
"""

from __future__ import annotations

import errno
import ipaddress
import socket
from dataclasses import dataclass
from typing import Any

from fleet_ros.topics import LIVE_VIEW_NODE, Topology

from .rundir import NodeEntry


def check_live(host: str, port: int) -> list[str]:
    """Problems with --live-host / --live-port (none: the port could be bound a moment ago)."""
    if not 1 <= port <= 65535:
        return [f"--live-port: must lie in 1..65535, got {port}"]
    try:
        family = socket.AF_INET6 if ipaddress.ip_address(host).version == 6 else socket.AF_INET
    except ValueError:
        return [f"--live-host: not an IP address: {host!r} (127.0.0.1 serves this machine only)"]
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        # as the SDK's server binds (SO_REUSEADDR): a port in TIME_WAIT is free, a listening one is not
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return [f"--live-port: port {port} on {host} is in use already (pick another with --live-port)"]
            return [f"--live-host: cannot bind {host}:{port}: {exc.strerror}"]
    return []


@dataclass(frozen=True)
class LiveView:
    """The live view node (a rundir.Guard), serving ``host``:``port``."""

    host: str
    port: int
    period: float = 0.05

    def node(self, topology: Topology) -> tuple[NodeEntry, dict[str, Any]]:
        entry = NodeEntry("fleet_runtime", "live_view", "/", LIVE_VIEW_NODE, f"params/root.{LIVE_VIEW_NODE}.yaml",
                          LIVE_VIEW_NODE)
        return entry, {"use_sim_time": False, "followers": list(topology.followers), "host": self.host,
                       "port": int(self.port), "period": float(self.period)}
