"""Per-host bring-up: a run directory prepared for a hosts file, and one host's share of it started by itself.

``run --prepare-only --hosts FILE`` writes the run directory as usual and
:func:`write_hosts` adds ``hosts.yaml``: which host holds each node, the
network the hosts share (ROS domain, discovery range, static peers), the
grouping (the clocks' roles are clock.yaml's: fleet_bringup.clock_setup). It creates no
namespace and no link. The directory is then copied to every machine, and on
each one ``run --host NAME --run-dir R`` (:func:`run_host`) starts exactly
that host's processes, in whatever network it finds, with no supervisor
elsewhere:

* the host of ``/fleet_clock`` (the shore) hosts the fleet clock in its own
  process (and its time-sync responder), as the supervisor does; it starts the
  run once every node of every host reports ready, and names the hosts whose
  nodes never appeared after its bounded wait (exit 1); after the drain it
  stays up until every reader has acknowledged ``/fleet/stop`` (at most
  :data:`STOP_ACK_S`), so a stop lost on a lossy link is repaired;
* every other host waits (bounded) for ``/fleet/start``, then for
  ``/fleet/stop``, lets the last messages drain, stops its processes and
  exits 0 by itself; a stop it never hears (its link down past the shore's
  wait) ends its share :data:`STOP_GRACE_S` after the planned end, where its
  nodes stopped ticking anyway (their horizon), with a warning.

A host whose process had to be killed (it did not stop within
fleet_bringup.processes.GRACE_S of SIGINT) exits 1 naming it: its part may be
cut.

Every process records what it publishes into its part under
``R/parts/<host>/`` of the host's own copy; ``R/parts/<host>/host.yaml`` says
how the host's share ended. ``check R --parts DIR [DIR ...]``
(fleet_bag.merge.collect_parts) brings the hosts' parts together. Free-running
runs only (a lockstep step barrier across machines is not what a real fleet
runs).
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import yaml

from fleet_core.timing import DRAIN, START_LEAD, STARTUP_TIMEOUT

from .processes import GRACE_S, Child, dead_child, plan_children, start_child, stop_children
from .rundir import NodeEntry, RunPlan

HOSTS_FILE = "hosts.yaml"
#: where a host's processes record their parts (``R/parts/<host>/<process>``) and the host's manifest
PARTS_DIR = "parts"
MANIFEST = "host.yaml"
#: the part of the fleet clock (its /fleet/start, /fleet/stop and the time-sync answers)
CLOCK_PART = "fleet_clock"
#: the metadata and attachments of the bag the hosts' parts are collected into (fleet_bag.merge.collect_parts)
BAG_METADATA_FILE = "bag_metadata.yaml"


#: how long past the planned end a host waits for /fleet/stop before it stops by itself
STOP_GRACE_S = 5.0
#: how long the shore stays up after its drain for every reader to acknowledge /fleet/stop (its repairs need the
#: writer alive); a reader whose process left before its acknowledgement got through is waited for this long too
STOP_ACK_S = 3.0


class HostRunError(ValueError):
    """A host cannot start its share (bad run directory or host name); nothing was started."""


@dataclass(frozen=True)
class _Nodes:
    """The part of a RunPlan that processes.plan_children reads."""

    run_dir: Path
    nodes: tuple[NodeEntry, ...]
    recorder_runs: bool = False


def write_hosts(plan: RunPlan, host_of: Mapping[str, str], children: list[Child], *, domain: int, discovery: str,
                static_peers: str, group: str, clocks: Any, bag_metadata: dict[str, Any]) -> Path:
    """Write ``hosts.yaml`` (and the collected bag's metadata) into the run directory; its path."""
    hosts: dict[str, list[str]] = {}
    for fqn, h in host_of.items():
        hosts.setdefault(h, []).append(fqn)
    doc = {
        "hosts": hosts, "clock_host": host_of[plan.clock_node.fqn], "group": group,
        "network": {"domain": int(domain), "discovery": discovery, "static_peers": static_peers},
        "clock_reference": None if clocks is None else clocks.reference,  # the roles: clock.yaml
        "processes": {c.name: host_of[c.nodes[0].fqn] for c in children},
    }
    path = plan.run_dir / HOSTS_FILE
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    (plan.run_dir / BAG_METADATA_FILE).write_text(yaml.safe_dump(bag_metadata, sort_keys=False), encoding="utf-8")
    return path


@dataclass(frozen=True)
class HostShare:
    """What one host starts: its processes (the fleet clock too, on the shore), its network settings."""

    run_dir: Path
    host: str
    children: tuple[Child, ...]
    clock: NodeEntry | None
    env: dict[str, str]
    doc: dict[str, Any]
    duration_s: float
    startup_timeout_s: float
    drain_s: float
    #: seconds from /fleet/start to fleet time 0
    start_lead_s: float = float(START_LEAD.default or 0.0)

    @property
    def parts_dir(self) -> Path:
        return self.run_dir / PARTS_DIR / self.host


def load_share(run_dir: Path, host: str, environ: Mapping[str, str] | None = None) -> HostShare:
    """Host ``host``'s share of the run prepared in ``run_dir``; HostRunError names what is wrong."""
    from .fastdds import use_profile
    from .session import run_environment

    run_dir = run_dir.resolve()
    hosts_path = run_dir / HOSTS_FILE
    if not hosts_path.is_file():
        raise HostRunError(f"--run-dir {run_dir}: holds no {HOSTS_FILE} (prepare it with "
                           "run SCENARIO --prepare-only --hosts FILE --mode free)")
    doc = yaml.safe_load(hosts_path.read_text(encoding="utf-8"))
    nodes_doc = yaml.safe_load((run_dir / "nodes.yaml").read_text(encoding="utf-8"))
    if host not in doc["hosts"]:
        raise HostRunError(f"--host: {host!r} is no host of {hosts_path} (hosts: {', '.join(doc['hosts'])})")
    if (run_dir / PARTS_DIR / host / MANIFEST).exists():
        raise HostRunError(f"--host {host}: {run_dir / PARTS_DIR / host} holds a finished share already "
                           "(start from a fresh copy of the prepared run directory)")
    mine = set(doc["hosts"][host])
    nodes = tuple(NodeEntry(**e) for e in nodes_doc["nodes"]
                  if e["namespace"].rstrip("/") + "/" + e["name"] in mine and e["executable"] != "recorder")
    clock_entry = NodeEntry(**nodes_doc["lockstep"])
    clock = clock_entry if clock_entry.fqn in mine else None
    run = nodes_doc["run"]  # free-running: the loop's processes at the run's nice value (processes.loop_nice)
    children = plan_children(cast(RunPlan, _Nodes(run_dir, nodes)), doc["group"],
                             nice=int(run.get("nice", 0)) if run.get("mode") == "free" else 0)
    net = doc["network"]
    env = run_environment(os.environ if environ is None else environ, {"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"},
                          domain=net["domain"], discovery=net["discovery"], static_peers=net["static_peers"])
    use_profile(env, run_dir)
    clock_params = yaml.safe_load((run_dir / clock_entry.params_file).read_text(encoding="utf-8"))
    p = clock_params[clock_entry.fqn]["ros__parameters"]
    return HostShare(run_dir, host, tuple(children), clock, env, doc, float(p["duration"]),
                     float(p.get(STARTUP_TIMEOUT.name, STARTUP_TIMEOUT.default)), float(p.get(DRAIN.name, DRAIN.default)),
                     float(p.get(START_LEAD.name, START_LEAD.default or 0.0)))


def _clock_env(share: HostShare, child: Child) -> dict[str, str]:
    """The clock roles of one process (fleet_bringup.clock_setup, from the run directory's clock.yaml)."""
    from .clock_setup import load_clock_setup

    setup = load_clock_setup(share.run_dir)
    return {} if setup is None else setup.env_for(share.host, child)


def run_host(share: HostShare, *, say: Callable[[str], None], start_timeout: float | None = None) -> int:
    """Start this host's processes, wait for the fleet's start and stop, stop them; 0 if all went well."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import try_shutdown

    from fleet_ros.node_main import make_executor, spin_for
    from fleet_ros.recording import PART_ENV, close_part, open_part

    from .supervisor import PARTICIPANT_ENV

    stop_signal: list[int] = []
    old = {s: signal.signal(s, lambda signum, _f: stop_signal.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    os.environ.update({k: share.env[k] for k in PARTICIPANT_ENV if k in share.env})
    share.parts_dir.mkdir(parents=True, exist_ok=True)
    wait_start = start_timeout if start_timeout is not None else share.startup_timeout_s + 30.0
    args = ["host"]
    if share.clock is not None:
        args += ["--ros-args", "--params-file", str(share.run_dir / share.clock.params_file)]
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    failure: str | None = None
    node: Any = None
    executor = make_executor()
    children = list(share.children)
    try:
        if share.clock is not None:
            open_part({PART_ENV: str(share.parts_dir / CLOCK_PART)})  # the fleet clock's own topics
            from fleet_runtime.fleet_clock import FleetClockNode

            node = FleetClockNode(node_name=share.clock.name, namespace="/")
        else:
            node = _watcher()
        executor.add_node(node)
        for c in children:
            env = {**share.env, **_clock_env(share, c), PART_ENV: str(share.parts_dir / c.name)}
            cwd = Path(c.nodes[0].cwd) if c.nodes[0].cwd else share.run_dir
            start_child(c, env=env, cwd=cwd)
        say(f"host {share.host}: started {len(children)} processes"
            + (" and the fleet clock" if share.clock is not None else "") + "; waiting for the fleet's start")
        failure = _drive(share, node, executor, children, spin_for, stop_signal, wait_start, say)
    finally:
        notes = stop_children(children)
        if node is not None:
            executor.remove_node(node)
            node.destroy_node()
        close_part()
        try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    for n in notes:
        say(f"warning: {n}")
    killed = killed_processes(children)
    if killed and failure is None:  # its part may be cut: the share did not end as it should
        failure = (f"process(es) {', '.join(killed)} did not stop within {GRACE_S:g} s of SIGINT and had to be "
                   "killed")
    status = 1 if failure else (128 + stop_signal[0] if stop_signal else 0)
    manifest = {"host": share.host, "status": status, "message": failure or "finished",
                "parts": sorted(p.name for p in share.parts_dir.iterdir() if p.is_dir())}
    (share.parts_dir / MANIFEST).write_text(yaml.safe_dump(manifest, sort_keys=False), encoding="utf-8")
    say(f"error: host {share.host}: {failure}" if failure else f"host {share.host}: finished; its parts in "
        f"{share.parts_dir}")
    return status


def killed_processes(children: Sequence[Child]) -> list[str]:
    """The processes that ended by SIGKILL (stop_children kills what outlives its grace period)."""
    return [c.name for c in children if c.proc is not None and c.proc.returncode == -signal.SIGKILL]


def _watcher() -> Any:
    """The node of a host without the fleet clock: it hears /fleet/start and /fleet/stop (latched)."""
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from fleet_ros.qos import LATCHED_QOS
    from fleet_ros.topics import START_TOPIC, STOP_TOPIC

    class Watcher(Node):
        def __init__(self) -> None:
            super().__init__(f"host_watcher_{os.getpid()}")
            self.start_ns: int | None = None
            self.stop_ns: int | None = None
            self.create_subscription(Clock, START_TOPIC, self._on_start, LATCHED_QOS)
            self.create_subscription(Clock, STOP_TOPIC, self._on_stop, LATCHED_QOS)

        def _on_start(self, msg: Clock) -> None:
            self.start_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec

        def _on_stop(self, msg: Clock) -> None:
            self.stop_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec

    return Watcher()


def unheard_hosts(hosts: Mapping[str, Sequence[str]], clock_host: str, unheard: Iterable[str]) -> list[str]:
    """The hosts (other than the clock's) none of whose nodes the fleet clock has heard of: they never appeared.

    ``unheard``: the nodes with neither a status nor a report on /fleet/connections. A host some of whose
    nodes did report is up (what it waits for is in the clock's message), not absent."""
    gone = set(unheard)
    return [h for h, fqns in hosts.items()
            if h != clock_host and (mine := [f for f in fqns if f]) and all(f in gone for f in mine)]


def _unheard(node: Any) -> list[str]:
    """The nodes the fleet clock ``node`` has heard nothing from (see :func:`unheard_hosts`)."""
    return [n for n in node.book.unreported() if not node.status.get(n)]


def _await_stop_acked(host: str, node: Any, executor: Any, spin_for: Any, say: Callable[[str], None]) -> None:
    """Stay up (at most :data:`STOP_ACK_S`) until every reader of /fleet/stop has acknowledged it.

    The stop is reliable and latched: a reader on a lossy, saturated link whose copy was lost gets it
    repaired only while this writer lives; a shore that left right after its drain made a lost stop final
    (that host then ended :data:`STOP_GRACE_S` after the planned end, with a warning)."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + STOP_ACK_S
    while not node.pub_stop.wait_for_all_acked(Duration(seconds=0)):
        if time.monotonic() > deadline:
            say(f"host {host}: /fleet/stop not acknowledged by every reader {STOP_ACK_S:g} s after the "
                "drain (a host whose link is down, or readers that left before their acknowledgement got through)")
            return
        spin_for(executor, 0.05)


def _drive(share: HostShare, node: Any, executor: Any, children: list[Child], spin_for: Any,
           stop_signal: list[int], wait_start: float, say: Callable[[str], None]) -> str | None:
    t0 = time.monotonic()
    last = 0.0
    if share.clock is not None:
        while not node.finished:
            spin_for(executor, 0.05)
            if stop_signal and node.stop_ns is None:
                node.request_stop()
            dead = dead_child(children)
            if dead is not None:
                return f"process {dead.name} exited with status {dead.proc.returncode if dead.proc else None}"
            if time.monotonic() - last >= 2.0:
                last = time.monotonic()
                say(f"fleet t = {node.fleet_now() / 1e9:.1f} s" if node.started
                    else f"waiting for the nodes: {node.waiting_for()}")
        if node.failure:
            hosts = unheard_hosts(share.doc["hosts"], share.doc["clock_host"], _unheard(node))
            return (f"the start failed: host(s) {', '.join(hosts)} never appeared; " if hosts else
                    "the start failed: ") + str(node.failure)
        _await_stop_acked(share.host, node, executor, spin_for, say)
        return None
    planned_end: float | None = None
    seen_stop: float | None = None
    while True:
        spin_for(executor, 0.05)
        now = time.monotonic()
        if stop_signal:
            return None
        dead = dead_child(children)
        if dead is not None and node.stop_ns is None:
            return f"process {dead.name} exited with status {dead.proc.returncode if dead.proc else None}"
        if node.start_ns is None:
            if now - t0 > wait_start:
                return f"no /fleet/start within {wait_start:g} s (is the host {share.doc['clock_host']} up?)"
            continue
        if node.stop_ns is None:
            if planned_end is None:
                # this host's nodes stop ticking at the run's duration by themselves (their horizon): the
                # stop may never arrive (the link down for longer than the shore waits for its acknowledgement)
                planned_end = now + share.start_lead_s + share.duration_s
            if now < planned_end + STOP_GRACE_S:
                continue
            say(f"warning: host {share.host}: no /fleet/stop heard {STOP_GRACE_S:g} s after the planned end "
                f"(fleet time {share.duration_s:g} s): its nodes stopped there, the host stops now")
            return None
        # the fleet clock's drain (the last messages delivered), counted from when this host heard the stop
        if seen_stop is None:
            seen_stop = now
        elif now - seen_stop >= share.drain_s + 0.2:
            return None
