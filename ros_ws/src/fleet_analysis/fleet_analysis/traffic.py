"""Messages and bytes per topic, per kind of message and per link of the graph, against every-step publication.

One table for both run modes: the free-running report counts what was published
(fleet_analysis.free_measures.wire_stats), the lockstep report what the run's
communication policy sends (its rules replayed over the recorded values:
lockstep itself publishes every step, the step handshake needs it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from fleet_core.communication import KINDS
from fleet_core.scenario import Scenario


@dataclass
class WireStats:
    """Messages and bytes of one topic, and what publishing at every tick of its sender would have cost."""

    topic: str
    messages: int
    bytes: int
    every_step_messages: int
    every_step_bytes: int


@dataclass
class TrafficStats:
    """Messages and bytes of one kind of message (fleet_core.communication.KINDS) or one link of the graph."""

    name: str
    messages: int
    bytes: int
    every_step_messages: int
    every_step_bytes: int

    @property
    def saving(self) -> float:
        """every-step bytes / bytes (how many times fewer bytes than sending every tick)."""
        return self.every_step_bytes / self.bytes if self.bytes else math.inf


def _sum(name: str, rows: list[WireStats]) -> TrafficStats:
    return TrafficStats(name, sum(w.messages for w in rows), sum(w.bytes for w in rows),
                        sum(w.every_step_messages for w in rows), sum(w.every_step_bytes for w in rows))


def kind_stats(wire: list[WireStats]) -> list[TrafficStats]:
    """Per kind of message (q_eta, ..., p0_dot): every sender's topic of that kind summed."""
    return [_sum(kind, rows) for kind in KINDS if (rows := [w for w in wire if w.topic.rsplit("/", 1)[-1] == kind])]


def link_stats(scenario: Scenario, wire: list[WireStats]) -> list[TrafficStats]:
    """Per link of the graph, sender -> receiver: what the receiver's controller reads of the sender (q_eta,
    q_vbar, alpha, alpha_dot of an in-neighbour; p0, p0_dot of the leader when b_i > 0)."""
    by_topic = {w.topic: w for w in wire}
    graph = scenario.graph
    names = [f.name for f in scenario.followers]
    out = []
    for i, ns in enumerate(names):
        if float(graph.b[i]) > 0:
            out.append(_sum(f"leader -> {ns}", [by_topic[t] for t in ("/leader/p0", "/leader/p0_dot") if t in by_topic]))
        for k, _ in graph.in_neighbours(i):
            src = names[k]
            topics = [f"/{src}/{leaf}" for leaf in ("q_eta", "q_vbar", "alpha", "alpha_dot")]
            out.append(_sum(f"{src} -> {ns}", [by_topic[t] for t in topics if t in by_topic]))
    return out


def traffic_dict(scenario: Scenario, wire: list[WireStats], seconds: float) -> dict[str, Any]:
    """The JSON of a report: the policy, and messages and bytes per second per kind and per link."""
    def rates(ts: TrafficStats) -> dict[str, Any]:
        return {"name": ts.name, "messages_per_s": ts.messages / seconds, "bytes_per_s": ts.bytes / seconds,
                "every_step_messages_per_s": ts.every_step_messages / seconds,
                "every_step_bytes_per_s": ts.every_step_bytes / seconds, "saving": ts.saving}

    if not seconds:
        return {"communication": scenario.communication.to_document(), "kinds": [], "links": []}
    return {"communication": scenario.communication.to_document(),
            "kinds": [rates(ts) for ts in kind_stats(wire)], "links": [rates(ts) for ts in link_stats(scenario, wire)]}
