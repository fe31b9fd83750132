"""Every node's report of which peers each of its endpoints has matched (free-running mode).

A free-running run may start only once every edge of its graph is matched in
both directions (docs/free_running.md, "Start connected"): the publisher's
writer has matched the subscription's reader and the reader the writer. DDS
tells each side only its own half, and only as a count
(``get_subscription_count`` / ``get_publisher_count``); the graph
(``get_*_info_by_topic``) names the endpoints the participant discovered.
:class:`ConnectionReport` joins the two for every endpoint of its node: when
the matched count covers every endpoint discovered on the
topic, every one of those is matched, and each peer node that gained an
endpoint is noted with the system time of the poll that saw it. It publishes
that on ``/fleet/connections`` (latched, so the fleet clock and the recorder
get the newest report of every node at once) whenever it changes.

One status per node (``diagnostic_msgs/DiagnosticStatus``, ``name`` = the
node's fully qualified name), key/values:

* ``created``: system time [ns] at which this process loaded the module, or a spare became
  the node (before any endpoint of the node existed: a peer matched after it matched this instance);
* ``pub <topic>`` / ``sub <topic>``: ``<matched count>`` then, space separated,
  ``<peer node>=<system time [ns] it was last matched>``.

The fleet clock (fleet_runtime.fleet_clock) compares these with the run's
edges (fleet_ros.edges). Pure reporting: nothing here waits or decides.
"""

from __future__ import annotations

import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from .qos import LATCHED_QOS
from .recording import recorded_publisher
from .topics import CONNECTIONS_TOPIC, DIAGNOSTICS_TOPIC

#: System time at which this process loaded the module: before any of its nodes' endpoints existed (a spare,
#: fleet_ros.spare, marks the instant it becomes the node instead: :func:`mark_process_start`).
PROCESS_START_NS = time.time_ns()
#: Seconds between two looks at the endpoints' matched counts before the start, and after it (when a
#: respawned node has to be seen by its peers again).
POLL_PERIOD_S = 0.05
RUNNING_POLL_PERIOD_S = 0.2
#: Topics that are no edge of the fleet's graph (infrastructure); not reported.
_NOT_EDGES = frozenset({"/parameter_events", "/rosout", CONNECTIONS_TOPIC, DIAGNOSTICS_TOPIC})
#: What rmw reports as the node of an endpoint whose participant info is not in yet.
_UNKNOWN = "_NODE_NAME_UNKNOWN_"


def mark_process_start() -> int:
    """This process starts now, as far as the connection reports go (a spare becoming its node); returns it."""
    global PROCESS_START_NS
    PROCESS_START_NS = time.time_ns()
    return PROCESS_START_NS


def _fqn(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


class _Endpoint:
    """What one endpoint of the node has matched so far."""

    __slots__ = ("kind", "topic", "handle", "count", "pending", "peers", "endpoints")

    def __init__(self, kind: str, topic: str, handle: Any) -> None:
        self.kind = kind  # "pub" or "sub"
        self.topic = topic
        self.handle = handle
        self.count = 0
        self.pending = False  # the count rose but not every endpoint is named/matched yet
        self.peers: dict[str, int] = {}  # peer node -> system time it was last matched
        self.endpoints: dict[str, int] = {}  # peer node -> its matched endpoints on this topic


class ConnectionReport:
    """Publishes, on ``/fleet/connections``, the peers every endpoint of ``node`` has matched; see the module
    docstring. Endpoints created later are picked up at the next poll."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.name = node.get_fully_qualified_name()
        self.endpoints: dict[tuple[str, str], _Endpoint] = {}
        #: (kind, topic) -> {peer: time}: links by direct calls in one process (fleet_runtime.chain), no DDS
        self.direct: dict[tuple[str, str], dict[str, int]] = {}
        self.pub = recorded_publisher(node, DiagnosticArray, CONNECTIONS_TOPIC, LATCHED_QOS)
        self.changed = True
        self.timer = node.create_timer(POLL_PERIOD_S, self.poll)

    def link_direct(self, kind: str, topic: str, peer: str) -> None:
        """This node's ``kind`` endpoint of ``topic`` reaches ``peer`` by direct calls in this process (the
        on-board chain replaced the DDS subscription): reported as matched from now on."""
        self.direct.setdefault((kind, topic), {})[peer] = time.time_ns()
        self.changed = True

    def peers_of(self, kind: str, topic: str) -> dict[str, int]:
        """Every peer the endpoint reaches, by DDS or directly, with the time it was matched."""
        ep = self.endpoints.get((kind, topic))
        return {**(ep.peers if ep is not None else {}), **self.direct.get((kind, topic), {})}

    def running(self) -> None:
        """The fleet has started: look less often (a respawned peer is still seen within RUNNING_POLL_PERIOD_S)."""
        self.timer.timer_period_ns = round(RUNNING_POLL_PERIOD_S * 1e9)

    def _scan(self) -> None:
        """Follow the node's endpoints: pick up the ones created since the last poll, drop destroyed ones (a node
        may destroy a subscription while it runs: the fleet clock's clock-sync readers after the start)."""
        live = {(kind, h.topic_name): h for kind, handles in (("pub", self.node.publishers),
                                                               ("sub", self.node.subscriptions)) for h in handles}
        for key in [k for k, ep in self.endpoints.items() if live.get(k) is not ep.handle]:
            del self.endpoints[key]
            self.changed = True
        for key, h in live.items():
            if key not in self.endpoints:
                self.endpoints[key] = _Endpoint(key[0], key[1], h)

    def poll(self) -> None:
        self._scan()
        now = time.time_ns()
        for ep in self.endpoints.values():
            if ep.topic in _NOT_EDGES:
                continue
            count = ep.handle.get_subscription_count() if ep.kind == "pub" else ep.handle.get_publisher_count()
            if count == ep.count and not ep.pending:
                continue
            if count < ep.count:  # a peer left (or its lease ran out): forget the ones the graph no longer has
                ep.count = count
                self._refresh(ep, now, rose=False)
                continue
            ep.count = count
            self._refresh(ep, now, rose=True)
        if self.changed:
            self.changed = False
            self.pub.publish(self.message())

    def _refresh(self, ep: _Endpoint, now: int, *, rose: bool) -> None:
        node = self.node
        infos = (node.get_subscriptions_info_by_topic(ep.topic) if ep.kind == "pub"
                 else node.get_publishers_info_by_topic(ep.topic))
        # (rclpy's qos_check_compatible misjudges the graph's profiles: their unset deadline and lease read as
        # set; an endpoint of incompatible QoS keeps the count short, and the start then names the edge)
        compatible = list(infos)
        named = [i for i in compatible if i.node_name != _UNKNOWN]
        counts: dict[str, int] = {}
        for info in named:
            peer = _fqn(info.node_namespace, info.node_name)
            counts[peer] = counts.get(peer, 0) + 1
        if rose and (ep.count < len(compatible) or len(named) < len(compatible)):
            ep.pending = True  # not all matched, or not all named yet: look again next poll
            return
        ep.pending = False
        for peer in list(ep.peers):
            if peer not in counts:
                del ep.peers[peer]
                ep.endpoints.pop(peer, None)
                self.changed = True
        for peer, n in counts.items():
            if rose and n > ep.endpoints.get(peer, 0):  # a new endpoint of that peer (first match, or respawned)
                ep.peers[peer] = now
                self.changed = True
            if rose or peer in ep.peers:
                ep.endpoints[peer] = n

    def message(self) -> DiagnosticArray:
        values = [KeyValue(key="created", value=str(PROCESS_START_NS))]
        for kind, topic in sorted(set(self.endpoints) | set(self.direct)):
            if topic in _NOT_EDGES:
                continue
            ep = self.endpoints.get((kind, topic))
            peers = " ".join(f"{p}={t}" for p, t in sorted(self.peers_of(kind, topic).items()))
            values.append(KeyValue(key=f"{kind} {topic}", value=f"{ep.count if ep else 0} {peers}".rstrip()))
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name=self.name, message="connections",
                                  hardware_id=self.name, values=values)
        msg = DiagnosticArray(status=[status])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        return msg


def parse_report(status: Any) -> tuple[int, dict[tuple[str, str], dict[str, int]]]:
    """(created [ns], {(kind, topic): {peer: matched at [ns]}}) of one status of /fleet/connections."""
    created = 0
    endpoints: dict[tuple[str, str], dict[str, int]] = {}
    for kv in status.values:
        if kv.key == "created":
            created = int(kv.value)
            continue
        kind, _, topic = kv.key.partition(" ")
        if kind not in ("pub", "sub") or not topic:
            continue
        peers: dict[str, int] = {}
        for token in kv.value.split()[1:]:
            peer, _, t = token.rpartition("=")
            peers[peer] = int(t)
        endpoints[(kind, topic)] = peers
    return created, endpoints
