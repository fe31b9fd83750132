"""Emulated hosts: one Linux network namespace per host, joined by a bridge.

Layout of a run's network (``tag`` is unique per run, ``fl<pid>`` by
default, or FLEET_NETNS_TAG; so concurrent runs and tests never share a name)::

    netns fleet-<tag>-sw       the switch: bridge br0 and one port p<i> per host
    netns fleet-<tag>-<host>   one per host: lo and eth0 = 10.213.0.<i+1>/24,
                               the other end of a veth pair whose peer p<i> is a
                               port of br0

Nothing is created in the caller's own network namespace: the subnet exists
only inside the run's namespaces, so no packet can leave them, and deleting
the namespaces removes every link, address, qdisc and nftables rule of the
run. :meth:`FleetNetwork.close` does that; it runs on every exit path of
``run.py`` (normal end, failure, Ctrl-C/SIGTERM), and :func:`sweep_stale`
removes what a killed run (SIGKILL) left behind, identified by its dead PID.

The supervisor joins its own host namespace with :meth:`FleetNetwork.enter`
(setns(2) of the calling thread before rclpy starts any thread); child
processes are started with ``ip netns exec <ns>`` (:meth:`exec_prefix`),
which switches namespace and then execs the command, so the PID the
supervisor holds is the node's own.

Fast DDS must use UDPv4 only (:data:`DDS_ENV`): its shared-memory transport
would carry traffic between processes past the emulated network.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass

from fleet_ros.host_namespace import NamespaceError, join_namespace, leave_namespace

#: Environment of every process in a multi-host run (see the module docstring).
DDS_ENV = {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
SUBNET = "10.213.0"
PREFIX = "fleet-"
HOST_IFACE = "eth0"
BRIDGE = "br0"
MAX_HOSTS = 250
_NAME = re.compile(r"^fleet-fl(\d+)[a-z0-9]*-")


class NetworkError(RuntimeError):
    """The emulated network cannot be set up or changed; the message says why."""


class NotPermittedError(NetworkError):
    """Multi-host runs need root (CAP_NET_ADMIN) and iproute2's ``ip``."""


def check_permitted() -> None:
    """Raise NotPermittedError when namespaces cannot be made here (nothing is created)."""
    if shutil.which("ip") is None:
        raise NotPermittedError("multi-host runs need iproute2's 'ip' command (Debian package iproute2)")
    if os.geteuid() != 0:
        raise NotPermittedError("multi-host runs create network namespaces: run as root (CAP_NET_ADMIN)")


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run ``ip ARGS``; a failure raises NetworkError with ip's message."""
    try:
        done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NetworkError(f"ip {' '.join(args)}: {exc}") from exc
    if check and done.returncode != 0:
        raise NetworkError(f"ip {' '.join(args)}: {done.stderr.strip() or f'exit status {done.returncode}'}")
    return done


def list_namespaces() -> list[str]:
    """Names of the named network namespaces of this machine (``ip netns list``)."""
    out = ip("netns", "list", check=False).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale() -> list[str]:
    """Delete the namespaces of runs whose process is gone (a SIGKILLed run); return their names."""
    removed = []
    for name in list_namespaces():
        m = _NAME.match(name)
        if m and not _pid_alive(int(m.group(1))):
            if ip("netns", "del", name, check=False).returncode == 0:
                removed.append(name)
    return removed


@dataclass(frozen=True)
class Host:
    name: str
    index: int
    netns: str

    @property
    def address(self) -> str:
        return f"{SUBNET}.{self.index + 1}"

    @property
    def switch_port(self) -> str:
        return f"p{self.index}"


def valid_host_name(name: str) -> bool:
    return bool(re.fullmatch(r"[a-z][a-z0-9_]{0,31}", name))


class FleetNetwork:
    """The namespaces of one run; a context manager that always removes them."""

    def __init__(self, hosts: Sequence[str], *, tag: str | None = None) -> None:
        if not hosts:
            raise NetworkError("no hosts")
        if len(hosts) > MAX_HOSTS:
            raise NetworkError(f"at most {MAX_HOSTS} hosts, got {len(hosts)}")
        bad = [h for h in hosts if not valid_host_name(h)]
        if bad:
            raise NetworkError(f"host names must match [a-z][a-z0-9_]{{0,31}}: {', '.join(bad)}")
        if len(set(hosts)) != len(hosts):
            raise NetworkError("host names must be unique")
        # FLEET_NETNS_TAG (fl<pid>[suffix]) lets a test know the names of its run's namespaces
        self.tag = tag or os.environ.get("FLEET_NETNS_TAG") or f"fl{os.getpid()}"
        if not re.fullmatch(r"fl\d+[a-z0-9]*", self.tag):
            raise NetworkError(f"tag must look like fl<pid>[suffix], got {self.tag!r}")
        self.switch = f"{PREFIX}{self.tag}-sw"
        self.hosts = {h: Host(h, i, f"{PREFIX}{self.tag}-{h}") for i, h in enumerate(hosts)}
        self.created: list[str] = []
        self._home: int | None = None

    # --- life cycle -----------------------------------------------------------------

    def create(self) -> "FleetNetwork":
        """Make every namespace and link (removing all of them again if any step fails)."""
        check_permitted()
        sweep_stale()
        try:
            self._add_netns(self.switch)
            sw = self.switch
            ip("-n", sw, "link", "set", "lo", "up")
            ip("-n", sw, "link", "add", BRIDGE, "type", "bridge", "mcast_snooping", "0")
            ip("-n", sw, "link", "set", BRIDGE, "up")
            for h in self.hosts.values():
                self._add_netns(h.netns)
                ip("-n", sw, "link", "add", h.switch_port, "type", "veth", "peer", "name", HOST_IFACE,
                   "netns", h.netns)
                ip("-n", sw, "link", "set", h.switch_port, "master", BRIDGE, "up")
                ip("-n", h.netns, "link", "set", "lo", "up")
                ip("-n", h.netns, "addr", "add", f"{h.address}/24", "dev", HOST_IFACE)
                ip("-n", h.netns, "link", "set", HOST_IFACE, "up")
                # DDS discovery multicasts (239.255.0.1): route it onto the bridge
                ip("-n", h.netns, "route", "add", "224.0.0.0/4", "dev", HOST_IFACE)
        except NetworkError as exc:
            self.close()
            if "Operation not permitted" in str(exc):
                raise NotPermittedError(f"not permitted to create network namespaces: {exc}") from exc
            raise
        return self

    def _add_netns(self, name: str) -> None:
        ip("netns", "add", name)
        self.created.append(name)

    def close(self) -> list[str]:
        """Leave the run's namespace, delete every namespace made; return problems (empty: all gone)."""
        self.leave()
        problems = []
        for name in reversed(self.created):
            done = ip("netns", "del", name, check=False)
            if done.returncode != 0 and name in list_namespaces():
                problems.append(f"could not delete network namespace {name}: {done.stderr.strip()}")
        self.created.clear()
        return problems

    def __enter__(self) -> "FleetNetwork":
        return self.create()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- using it ------------------------------------------------------------------

    def host(self, name: str) -> Host:
        try:
            return self.hosts[name]
        except KeyError:
            raise NetworkError(f"unknown host {name!r}; hosts: {', '.join(self.hosts)}") from None

    def exec_prefix(self, host: str) -> list[str]:
        """argv prefix that runs a command on ``host`` (same PID: ip execs the command)."""
        return ["ip", "netns", "exec", self.host(host).netns]

    def run_on(self, host: str, *argv: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        """Run a short command (tc, nft, ip) inside ``host``'s namespace."""
        cmd = [*self.exec_prefix(host), *argv]
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise NetworkError(f"{' '.join(argv)} on {host}: {exc}") from exc
        if check and done.returncode != 0:
            raise NetworkError(f"{' '.join(argv)} on {host}: {done.stderr.strip() or done.returncode}")
        return done

    def switch_prefix(self) -> list[str]:
        """argv prefix that runs a command in the switch's namespace."""
        return ["ip", "netns", "exec", self.switch]

    def run_on_switch(self, *argv: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        cmd = [*self.switch_prefix(), *argv]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
        if check and done.returncode != 0:
            raise NetworkError(f"{' '.join(argv)} on the switch: {done.stderr.strip() or done.returncode}")
        return done

    def enter(self, host: str) -> None:
        """Move the calling thread (the supervisor, before rclpy starts) into ``host``'s namespace."""
        if self._home is not None:
            raise NetworkError("already inside a host namespace")
        try:
            self._home = join_namespace(self.netns_path(host))
        except NamespaceError as exc:
            raise NetworkError(str(exc)) from exc

    def leave(self) -> None:
        """Back to the namespace the process came from (no-op when not inside one)."""
        if self._home is None:
            return
        leave_namespace(self._home)
        self._home = None

    def home_path(self) -> str | None:
        """A path of the namespace this process came from, while inside a host's (None: not inside one).

        A child started from here starts on the host; one that must reach the machine's side opens this."""
        return None if self._home is None else f"/proc/{os.getpid()}/fd/{self._home}"

    def netns_path(self, host: str) -> str:
        """The path of ``host``'s namespace (what setns(2) opens)."""
        return f"/run/netns/{self.host(host).netns}"

    def set_link(self, host: str, up: bool) -> None:
        """Take ``host``'s link down (a partition) or up again, on both ends of the wire."""
        state = "up" if up else "down"
        h = self.host(host)
        ip("-n", self.switch, "link", "set", h.switch_port, state)
        ip("-n", h.netns, "link", "set", HOST_IFACE, state)
        if up:  # a link that went down lost its routes: the multicast route comes back
            ip("-n", h.netns, "route", "replace", "224.0.0.0/4", "dev", HOST_IFACE)
