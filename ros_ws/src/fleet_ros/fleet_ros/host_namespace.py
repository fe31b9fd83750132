"""Joining an emulated host's network namespace from inside a process (run.py --hosts).

setns(2) moves only the calling thread; threads it starts afterwards
inherit the namespace, threads started before keep theirs. So a process
that joins before rclpy starts any thread has every DDS socket on the host
(the supervisor: fleet_bringup.netns.FleetNetwork.enter), and one that
starts a thread first can keep that thread, and the sockets it opens, in
the machine's own namespace (the live view's WebSocket server, which a
client on the machine must reach). Pure Python (ctypes), no rclpy.
"""

from __future__ import annotations

import ctypes
import os

#: Set by the supervisor in the environment of a process that joins a host itself: the namespace's path.
NETNS_ENV = "FLEET_NETNS"
#: ... and the path of the machine's own namespace (the supervisor, inside its host, starts children there).
MACHINE_NETNS_ENV = "FLEET_MACHINE_NETNS"
_CLONE_NEWNET = 0x40000000


class NamespaceError(OSError):
    """setns(2) into a network namespace failed; the message names the namespace."""


def join_namespace(path: str) -> int:
    """Move the calling thread into the network namespace at ``path``; an fd of the one it left."""
    libc = ctypes.CDLL(None, use_errno=True)
    home = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    target = os.open(path, os.O_RDONLY)
    try:
        if libc.setns(target, _CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            os.close(home)
            raise NamespaceError(err, f"setns into {path}: {os.strerror(err)}")
    finally:
        os.close(target)
    return home


def leave_namespace(home: int) -> None:
    """Back to the namespace ``home`` (an fd from join_namespace), which is closed."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.setns(home, _CLONE_NEWNET)
    os.close(home)
