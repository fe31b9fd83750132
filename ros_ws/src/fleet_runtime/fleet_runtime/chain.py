"""A vessel's on-board chain: its plant, quantizer and controller in one process, driven by one tick.

Where a container (``run.py --group vessel``, what a boat runs) holds the
plant, the quantizer and the controller of one follower, all free-running,
:func:`link_vessel_chains` hands their values over by direct calls instead
of topics: the plant's tick publishes its state and gives it to the
quantizer, which quantizes it, publishes what its rules send and gives its
controller the on-board q it would have received and the word that the
sample is in; the controller then ticks (when nothing else it waits for is
missing, else at the arrival of that or at its deadline) and its tau goes to
the plant, which holds it for its next tick. No DDS hop, no second and third
timer on the sample's path; every topic is still published as before (same
names, types, QoS and stamps: the neighbours, the recording and the ros2
CLI see the same messages); the controller's deadline is a one-shot its
sample arms (no periodic deadline timer waking the process every period),
and what each node holds is what the replaced
subscription would have decoded (the same floats, the same stamps), so the
offline check recomputes every tick as before.

A follower whose plant is an outside program (docs/plant_contract.md) has
its adapter in the container instead: the chain starts at the adapter's
sample (its odometry, converted and published) and ends at the controller's
tau, which still goes over DDS to the outside program; the controller keeps
its periodic deadline (the outside plant samples on its own clock and may
fall silent). Without the chain its sample took two more executor hops in the
container (adapter -> quantizer -> controller) than a built-in plant's:
beside two busy loops its container's ticks paused 121 and 210 ms at 0.27 s
of fleet time in two of four runs, its own q(vbar) 27-35 ms old at the 90th
percentile of the controller's ticks (the chained built-in plants': 13-18
ms), and in one of them the outside plant, holding the transient's tau
through the pause, was kicked into an oscillation that diverged at 1.07 s.

The subscriptions the direct calls replace (the quantizer's eta and vbar,
the controller's own q, the plant's tau) are removed before the process
spins. Not linked: lockstep runs (their step handshake is the topics) and a
process with an emulated receive delay (fleet_ros.delay: it delays on-board
messages too).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from fleet_ros.delay import DELAY_ENV


def _kind(node: Any) -> str | None:
    name = type(node).__name__
    return {"VesselSimNode": "plant", "PlantAdapterNode": "plant", "QuantizerNode": "quantizer",
            "VesselControllerNode": "controller"}.get(name)


def link_vessel_chains(nodes: Sequence[Any]) -> list[str]:
    """Link the on-board chain of every follower whose three nodes are in ``nodes``; the namespaces linked."""
    if os.environ.get(DELAY_ENV):
        return []
    vessels: dict[str, dict[str, Any]] = {}
    for node in nodes:
        kind = _kind(node)
        if kind is not None:
            vessels.setdefault(node.get_namespace(), {})[kind] = node
    linked = []
    for ns, parts in sorted(vessels.items()):
        if len(parts) == 3 and all(getattr(n, "free", False) for n in parts.values()):
            link(parts["plant"], parts["quantizer"], parts["controller"])
            linked.append(ns)
    return linked


def _connections(node: Any) -> Any:
    """The node's ConnectionReport (fleet_ros.connections), on its FleetTime (a ticker's, or the quantizer's)."""
    fleet = node.ticker.fleet if hasattr(node, "ticker") else node.fleet
    return fleet.connections


def link(plant: Any, quantizer: Any, controller: Any) -> None:
    """plant -> quantizer -> controller -> plant by direct calls (module docstring)."""
    # the controller's own q: from the quantizer's output of the topic it subscribes to (q_* or q_*_local)
    outs = {g.out.publisher.topic_name: g.out for g in quantizer.gated}
    own_topics = controller.input_topics[:2]
    missing = [t for t in own_topics if t not in outs]
    if missing:
        raise ValueError(f"on-board chain of {controller.get_namespace()}: the quantizer publishes no {missing}")
    # a built-in plant takes its tau by a direct call too; an outside plant's adapter has no tau (the outside
    # program subscribes it over DDS)
    built_in = hasattr(plant, "on_tau_free")
    if built_in:
        controller.deadline_on_board()  # its sample comes by direct call every period: the sample arms its deadline
    else:
        # an outside plant samples on its own clock and may fall silent: the controller keeps its periodic
        # deadline (it ticks every period, and publishes tau = 0 once its own q is stale)
        controller.own_direct = True
    for slot, topic in enumerate(own_topics):
        controller.destroy_subscription(controller.subs[slot])
        outs[topic].taps.append(controller._holder(slot))
    for sub in (quantizer.sub_eta, quantizer.sub_vbar):
        quantizer.destroy_subscription(sub)
    if built_in:
        plant.destroy_subscription(plant.sub_tau)
        controller.out_tau.taps.append(plant.on_tau_free)
    # these edges are direct calls now: each side reports them matched (fleet_ros.connections), so the start
    # does not wait for subscriptions that no longer exist
    names = {n: n.get_fully_qualified_name() for n in (plant, quantizer, controller)}
    links = [(plant, quantizer, plant.out_eta), (plant, quantizer, plant.out_vbar),
             (quantizer, controller, outs[own_topics[0]]), (quantizer, controller, outs[own_topics[1]]),
             *([(controller, plant, controller.out_tau)] if built_in else [])]
    for pub_node, sub_node, out in links:
        topic = out.publisher.topic_name
        _connections(pub_node).link_direct("pub", topic, names[sub_node])
        _connections(sub_node).link_direct("sub", topic, names[pub_node])

    def on_sample(stamp_ns: int, eta: tuple[float, ...], vbar: tuple[float, ...]) -> None:
        quantizer.sample(stamp_ns, eta, vbar)
        if not quantizer.finished:
            controller.own_sample(stamp_ns)

    plant.sample_sink = on_sample
    if not built_in:
        controller.get_logger().info("on board: plant adapter -> quantizer -> controller in the adapter's sample "
                                     "(fleet_runtime.chain; tau to the outside plant over DDS), every topic "
                                     "still published")
        return  # the adapter has no sample before the outside plant's first
    controller.get_logger().info("on board: plant -> quantizer -> controller in the plant's tick "
                                 "(fleet_runtime.chain), every topic still published")
    # the initial state, published before the link (stamped 0): what the subscriptions would have delivered
    s = plant.state
    from fleet_core.vessel import earth_velocity_kernel

    on_sample(plant.t_ns, (s[0], s[1], s[2]), earth_velocity_kernel(s[2], (s[3], s[4], s[5])))
