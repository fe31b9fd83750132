"""The edges of a free-running run's graph: every (topic, publisher node, subscriber node) that must be matched.

Pure Python, no rclpy import. The fleet clock gets them as a parameter
(``edges``: one string ``"<topic> <publisher> <subscriber>"`` each) and starts
the run only once every one of them is matched in both directions, as the
nodes report it (fleet_ros.connections). An outside plant's node is not the
fleet's (its names are its own): its side of an edge is written
``/<ns>/*`` (any node of the follower's namespace that is not one of the
fleet's), see docs/plant_contract.md.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from .topics import (ADAPTER_NODE, CONNECTED_TOPIC, CONTROLLER_NODE, FLEET_CLOCK_NODE, LEADER_NODE, LEADER_NS,
                     PLANT_NODE, QUANTIZER_NODE, RECORDER_NODE, START_TOPIC, STOP_TOPIC, Topology)

#: The subscriber or publisher of an edge that is an outside program in namespace ``/<ns>``.
OUTSIDE_SUFFIX = "/*"

#: The node of a follower that publishes each leaf (the plant's leaves: vessel_sim or the adapter).
_PLANT_LEAVES = ("eta", "vbar", "v", "pose", "path", "odom")
_QUANTIZER_LEAVES = ("q_eta", "q_vbar", "q_eta_local", "q_vbar_local")
_CONTROLLER_LEAVES = ("alpha", "alpha_dot", "tau", "e1", "e2", "thetahat", "input_stamps")


@dataclass(frozen=True, order=True)
class Edge:
    topic: str
    publisher: str
    subscriber: str

    def __str__(self) -> str:
        return f"{self.topic} {self.publisher} {self.subscriber}"

    @classmethod
    def parse(cls, text: str) -> Edge:
        parts = text.split()
        if len(parts) != 3 or not all(p.startswith("/") for p in parts):
            raise ValueError(f"edge {text!r}: expected '<topic> <publisher node> <subscriber node>'")
        return cls(*parts)

    def describe(self) -> str:
        """``/vessel_1/tau: /vessel_1/controller -> /vessel_1/vessel_sim`` (an outside side named so)."""
        def side(fqn: str) -> str:
            return f"{fqn} (the outside plant)" if is_outside(fqn) else fqn

        return f"{self.topic}: {side(self.publisher)} -> {side(self.subscriber)}"


def is_outside(fqn: str) -> bool:
    return fqn.endswith(OUTSIDE_SUFFIX)


def outside_of(ns: str) -> str:
    return f"/{ns}{OUTSIDE_SUFFIX}"


def publisher_of(topic: str, topology: Topology) -> str | None:
    """The fully qualified node that publishes ``topic`` in this run (None: no single fleet node does)."""
    if topic in (START_TOPIC, STOP_TOPIC, CONNECTED_TOPIC):
        return f"/{FLEET_CLOCK_NODE}"
    ns, _, leaf = topic.strip("/").rpartition("/")
    if ns == LEADER_NS.strip("/"):
        return f"{LEADER_NS}/{LEADER_NODE}" if leaf in ("p0", "p0_dot", "pose", "path") else None
    if ns not in topology.followers:
        return None
    if leaf in _PLANT_LEAVES:
        return f"/{ns}/{ADAPTER_NODE if ns in topology.outside_plants else PLANT_NODE}"
    if leaf in _QUANTIZER_LEAVES:
        return f"/{ns}/{QUANTIZER_NODE}"
    if leaf in _CONTROLLER_LEAVES:
        return f"/{ns}/{CONTROLLER_NODE}"
    return None


def run_edges(topology: Topology, *, recorded: Sequence[str] = (), timed: Sequence[str] = (),
              odom_topics: Mapping[str, str] | None = None) -> list[Edge]:
    """Every edge of a free-running run: the plant's state to the quantizer, each controller's inputs
    (topology.controller_inputs), tau to the plant, ``/fleet/start`` and ``/fleet/stop`` to every ``timed``
    node, every ``recorded`` topic to the recorder, and each outside plant's odometry (``odom_topics``:
    follower -> resolved topic) to its adapter."""
    edges: set[Edge] = set()
    for i, ns in enumerate(topology.followers):
        outside = ns in topology.outside_plants
        plant = f"/{ns}/{ADAPTER_NODE if outside else PLANT_NODE}"
        quantizer, controller = f"/{ns}/{QUANTIZER_NODE}", f"/{ns}/{CONTROLLER_NODE}"
        edges.update(Edge(f"/{ns}/{leaf}", plant, quantizer) for leaf in ("eta", "vbar"))
        edges.add(Edge(f"/{ns}/tau", controller, outside_of(ns) if outside else plant))
        if outside and odom_topics and ns in odom_topics:
            edges.add(Edge(odom_topics[ns], outside_of(ns), plant))
        for topic in topology.controller_inputs(i):
            pub = publisher_of(topic, topology)
            if pub is not None:
                edges.add(Edge(topic, pub, controller))
    for node in timed:
        edges.update(Edge(t, f"/{FLEET_CLOCK_NODE}", node) for t in (START_TOPIC, STOP_TOPIC))
    for topic in recorded:
        pub = publisher_of(topic, topology)
        if pub is not None:
            edges.add(Edge(topic, pub, f"/{RECORDER_NODE}"))
    return sorted(edges)


@dataclass
class NodeReport:
    """The newest report of one node (fleet_ros.connections): its process start and matched peers."""

    created: int
    endpoints: dict[tuple[str, str], dict[str, int]]
    #: monotonic time [s] at which this instance (this ``created``) first reported
    seen: float


class EdgeBook:
    """Which edges are matched in both directions, from the nodes' reports; pure (the fleet clock feeds it).

    A side of an edge is matched when its node's endpoint on the topic lists the other node as a matched
    peer, matched at or after that node's process started (so a peer's match of a killed instance does not
    count for the respawned one; across real hosts this compares system clocks). An outside plant's side is
    not reported: the fleet side of its edge counts alone (docs/plant_contract.md)."""

    def __init__(self, edges: Sequence[Edge]) -> None:
        self.edges = list(edges)
        self.fleet_nodes = {n for e in self.edges for n in (e.publisher, e.subscriber) if not is_outside(n)}
        self.reports: dict[str, NodeReport] = {}

    def update(self, node: str, created: int, endpoints: dict[tuple[str, str], dict[str, int]],
               now: float) -> bool:
        """Take a node's report; True when it comes from a new process of a node that had reported before."""
        old = self.reports.get(node)
        renewed = old is not None and old.created != created
        seen = old.seen if old is not None and not renewed else now
        self.reports[node] = NodeReport(created, endpoints, seen)
        return renewed

    def _side(self, node: str, kind: str, topic: str, peer: str) -> int | None:
        """System time [ns] at which ``node``'s endpoint of ``kind`` on ``topic`` matched ``peer`` (None: not)."""
        rep = self.reports.get(node)
        if rep is None:
            return None
        peers = rep.endpoints.get((kind, topic))
        if not peers:
            return None
        if is_outside(peer):
            prefix = peer[:-1]
            times = [t for p, t in peers.items() if p.startswith(prefix) and p not in self.fleet_nodes]
            return max(times) if times else None
        t = peers.get(peer)
        other = self.reports.get(peer)
        if t is None or other is None or t < other.created:
            return None
        return t

    def sides(self, edge: Edge) -> tuple[int | None | bool, int | None | bool]:
        """(publisher's side, subscriber's side): the time it matched, None if not, True for an outside side."""
        pub: int | None | bool = (True if is_outside(edge.publisher)
                                  else self._side(edge.publisher, "pub", edge.topic, edge.subscriber))
        sub: int | None | bool = (True if is_outside(edge.subscriber)
                                  else self._side(edge.subscriber, "sub", edge.topic, edge.publisher))
        return pub, sub

    def matched(self, edge: Edge) -> bool:
        return all(s is not None for s in self.sides(edge))

    def connect_s(self, edge: Edge) -> float | None:
        """Seconds from the later of the two nodes' process starts until both sides matched."""
        times = [s for s in self.sides(edge) if not isinstance(s, bool)]
        if any(t is None for t in times):
            return None
        starts = [self.reports[n].created for n in (edge.publisher, edge.subscriber) if n in self.reports]
        return max(0, max(times) - max(starts)) / 1e9  # type: ignore[type-var, operator]

    def edges_of(self, node: str) -> list[Edge]:
        return [e for e in self.edges if node in (e.publisher, e.subscriber)]

    def since(self, edge: Edge) -> float | None:
        """Monotonic time [s] since which both (fleet) nodes of the edge have reported (None: not yet)."""
        seen = [self.reports[n].seen for n in (edge.publisher, edge.subscriber)
                if not is_outside(n) and n in self.reports]
        wanted = sum(1 for n in (edge.publisher, edge.subscriber) if not is_outside(n))
        return max(seen) if len(seen) == wanted else None

    def unreported(self) -> list[str]:
        return sorted(n for n in self.fleet_nodes if n not in self.reports)

    def unmatched(self, edges: Sequence[Edge] | None = None) -> list[Edge]:
        return [e for e in (self.edges if edges is None else edges) if not self.matched(e)]

    def overdue(self, now: float, timeout: float, edges: Sequence[Edge] | None = None) -> list[str]:
        """Every edge unmatched ``timeout`` s after both its nodes reported: ``<edge> not matched after N s (...)``."""
        out = []
        for e in self.unmatched(edges):
            since = self.since(e)
            if since is None or now - since < timeout:
                continue
            pub, sub = self.sides(e)
            why = ("neither side has matched the other" if pub is None and sub is None
                   else "the publisher has not matched the subscription" if pub is None
                   else "the subscription has not matched the publisher")
            out.append(f"{e.describe()} not matched after {timeout:g} s ({why})")
        return out
