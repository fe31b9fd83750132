"""A free-running bag's restarts and connect times: what the check starts from after a respawn.

A controller or quantizer killed and respawned (``run.py --fault kill:... --respawn``) leaves on
``/fleet/restarts`` the fleet time it was killed (the supervisor) and, from the new process, the fleet time it
acts from and the state it resumed from (fleet_ros.rejoin). Between its last recorded output and that instant
the node was **down**: the check names the window with its length (a note, not a failure) and expects nothing
of the node inside it; after it, every tick is verified from the recorded resume state:

* controller: the ticks of the dead process after its last complete tick (all outputs recorded) and its
  outputs stamped there are set aside; at the first tick of the new process thetahat is the resumed value and
  the chain restarts there (no interval bridges the gap), its alpha rules start afresh;
* quantizer: the plant samples after its last recorded q and before the first sample the new process
  quantized are not replayed; the replay restarts from the resumed memory, its rules afresh;
* a tick of another controller that used a message the node published inside its down window: checked
  from it when the bag holds it (a killed controller's outputs set aside above: ``FreeRun.set_aside``); when
  the bag lacks it (the neighbour received what the recorder never did), the tick is *not verifiable*, named
  as such in (d) (fleet_analysis.free_invariants.check_controllers), not a failure.

``/fleet/connected`` (the fleet clock, before the start) gives each edge's connect time; :func:`connect_notes`
summarises them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from fleet_core.layouts import FOLLOWER_QUANTITIES
from fleet_core.timing import NS

if TYPE_CHECKING:
    from .free_load import FreeRun

RESTARTS_TOPIC = "/fleet/restarts"
CONNECTED_TOPIC = "/fleet/connected"
_CONTROLLER_OUTPUTS = ("e1", "e2", "thetahat", "tau", "alpha", "alpha_dot")


@dataclass
class Restart:
    """One respawn of one node, as the bag records it."""

    node: str
    killed_ns: int
    from_ns: int | None = None  # None: the new process never acted (not reconnected before the end)
    state: dict[str, str] = field(default_factory=dict)

    @property
    def ns(self) -> str:
        return self.node.strip("/").rpartition("/")[0]

    @property
    def kind(self) -> str:
        return self.node.rpartition("/")[2]


@dataclass(frozen=True)
class Window:
    """Where a node was down: from its last recorded output (exclusive) to the instant it acts again."""

    node: str
    start_ns: int
    end_ns: int | None  # None: to the end of the run
    state: dict[str, str]

    def covers(self, stamps: Any) -> Any:
        """Which of ``stamps`` [ns] lie inside the window (after its start, before its end)."""
        return (stamps > self.start_ns) & ((stamps < self.end_ns) if self.end_ns is not None else True)


def read_restarts(bag: Any) -> list[Restart]:
    """Every kill and resume on /fleet/restarts, paired in order per node."""
    if RESTARTS_TOPIC not in bag.topics:
        return []
    out: list[Restart] = []
    for _, _, msg in bag.messages([RESTARTS_TOPIC]):
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            event = values.pop("event", "")
            if event == "killed":
                out.append(Restart(status.name, int(values.get("fleet_time", "0"))))
            elif event == "resumed":
                pending = [r for r in out if r.node == status.name and r.from_ns is None]
                if pending:
                    pending[0].from_ns = int(values.pop("from"))
                    pending[0].state = values
    return out


def connect_notes(bag: Any) -> list[str]:
    """One line on the edges' connect times before the start, and one per reconnected node."""
    if CONNECTED_TOPIC not in bag.topics:
        return []
    notes = []
    for _, _, msg in bag.messages([CONNECTED_TOPIC]):
        times = []
        node, at = "", ""
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            node, at = values.get("node", ""), values.get("fleet_time", "")
            if values.get("connect_s"):
                times.append((float(values["connect_s"]), status.message))
        if not times:
            continue
        slowest = max(times)
        what = (f"{node} reconnected at fleet time {float(at):.3f} s" if node and at
                else "every edge connected before the start")
        notes.append(f"{what}: {len(times)} edges, the slowest {slowest[1]} in {slowest[0]:.3f} s")
    return notes


def connect_dict(bag: Any) -> dict[str, Any]:
    """check --json: every edge's connect time before the start (seconds, by edge), and the slowest."""
    if CONNECTED_TOPIC not in bag.topics:
        return {}
    for _, _, msg in bag.messages([CONNECTED_TOPIC]):
        edges = {}
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if values.get("node"):
                break  # a reconnection, not the start
            if values.get("connect_s"):
                edges[status.message] = float(values["connect_s"])
        if edges:
            slowest = max(edges, key=lambda e: edges[e])
            return {"edges": edges, "slowest_edge": slowest, "slowest_s": edges[slowest]}
    return {}


def windows_dict(run: FreeRun) -> list[dict[str, Any]]:
    """check --json: every window in which a respawned node was down."""
    return [{"node": w.node, "from_s": w.start_ns / NS, "to_s": None if w.end_ns is None else w.end_ns / NS,
             "down_s": None if w.end_ns is None else (w.end_ns - w.start_ns) / NS, "resumed_from": w.state}
            for ws in run.windows.values() for w in ws]


#: The kind of node that publishes a controller input, by the input topic's leaf (the leader is never respawned).
def in_down_window(run: FreeRun, topic: str, stamps: Any) -> Any:
    """Which of ``stamps`` [ns] of messages on ``topic`` (a controller input) fall inside a window in which the
    node that publishes it was down (after its last recorded output, before it acted again)."""
    ns, _, leaf = topic.strip("/").rpartition("/")
    # q_eta_local / q_vbar_local: the on-board copies of q_eta / q_vbar, from the same quantizer
    quantity = FOLLOWER_QUANTITIES.get(leaf.removesuffix("_local"))
    node = f"/{ns}/{quantity.node}" if quantity else ""
    inside = np.zeros(len(stamps), dtype=bool)
    for w in run.windows.get(ns, []):
        if w.node == node:
            inside |= w.covers(stamps)
    return inside


def _last_at_or_before(stamps: Any, t_ns: int) -> int | None:
    i = int(np.searchsorted(stamps, t_ns, side="right"))
    return int(stamps[i - 1]) if i else None


def apply_restarts(run: FreeRun) -> None:
    """Set aside what the dead processes left half done, note the down windows, and tell (b) and (d) where
    each respawned node resumed from (``run.windows``, ControllerTicks.resumes); see the module docstring."""
    for r in read_restarts(run.bag):
        if r.ns in run.names and r.kind in ("controller", "quantizer"):
            apply_restart(run, r)
    run.notes.extend(connect_notes(run.bag))


def apply_restart(run: FreeRun, r: Restart) -> None:
    """:func:`apply_restarts` for one restart."""
    from .free_load import Stream

    end = r.from_ns
    if r.kind == "quantizer":
        lasts = [_last_at_or_before(run.streams[f"/{r.ns}/{leaf}"].stamps, r.killed_ns)
                 for leaf in ("q_eta", "q_vbar") if f"/{r.ns}/{leaf}" in run.streams]
        start = max((t for t in lasts if t is not None), default=-1)
    else:
        ct = run.controllers[r.ns]
        outs = [run.streams[f"/{r.ns}/{leaf}"] for leaf in _CONTROLLER_OUTPUTS if f"/{r.ns}/{leaf}" in run.streams]
        # the last tick of the dead process with every output that goes out each tick recorded
        per_tick = [s for s, leaf in zip(outs, _CONTROLLER_OUTPUTS) if leaf not in ("alpha", "alpha_dot")]
        start = -1
        for t in ct.ticks[ct.ticks <= r.killed_ns][::-1]:
            if all(np.any(s.stamps == t) for s in per_tick):
                start = int(t)
                break
        hi = end if end is not None else run.stop_ns + 1
        keep = (ct.ticks <= start) | (ct.ticks >= hi)
        ct.ticks, ct.inputs = ct.ticks[keep], ct.inputs[keep]
        if ct.adapt is not None:
            ct.adapt = ct.adapt[keep]
        if ct.tau_off is not None:
            ct.tau_off = ct.tau_off[keep]
        for leaf in _CONTROLLER_OUTPUTS:
            topic = f"/{r.ns}/{leaf}"
            if topic in run.streams:
                s = run.streams[topic]
                k = (s.stamps <= start) | (s.stamps >= hi)
                run.streams[topic] = Stream(s.stamps[k], s.values[k])
                run.set_aside[topic] = Stream(s.stamps[~k], s.values[~k])
        if end is not None and "thetahat" in r.state:
            first = int(np.searchsorted(ct.ticks, end))
            if first < len(ct.ticks):
                ct.resumes[first] = float(r.state["thetahat"])
    run.windows.setdefault(r.ns, []).append(Window(r.node, start, end, r.state))
    state = ", ".join(f"{k} = {v}" for k, v in r.state.items())
    run.notes.append(
        f"{r.node} down from {start / NS:.3f} s (its last recorded output; killed at {r.killed_ns / NS:.3f} s) "
        + (f"to {end / NS:.3f} s ({(end - start) / NS:.3f} s down): respawned, resumed from {state}; every "
           f"{'tick' if r.kind == 'controller' else 'sample'} after it checked from that"
           if end is not None else "to the end of the run: not back"))
