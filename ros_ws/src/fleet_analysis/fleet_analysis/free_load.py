"""A free-running bag, read: every stream stamped with fleet time, and what each controller held.

A free-running run has no steps: every stream is stamped with fleet time
and every controller records, per tick, the stamps of the inputs it used
(``/<ns>/input_stamps``). :func:`load_free` reads them from the bag alone
(no rclpy) into a :class:`FreeRun`, which :mod:`.free_invariants`,
:mod:`.free_measures` and :mod:`.free_report` check, measure and report.

Definitions: fleet_core.timing and README "Free-running mode".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet_bag import Bag, BagError
from fleet_core.layouts import DERIVED_LEAVES, FOLLOWER_QUANTITIES, LEADER_QUANTITIES
from fleet_core.scenario import Scenario
from fleet_core.timing import NS

from .loading import BagRun, cut_part_notes, recording_report

#: The streams a free-running check reads, and the fields of their three values (fleet_core.layouts); a run
#: with publish_derived false has none of DERIVED_LEAVES.
LEAF_FIELDS = {leaf: FOLLOWER_QUANTITIES[leaf].fields for leaf in
               ("eta", "vbar", "v", "q_eta", "q_vbar", "alpha", "alpha_dot", "e1", "e2", "thetahat", "tau")}
#: own_q current (fleet_core.communication): the quantizers' on-board q, in q's layout.
LOCAL_FIELDS = {"q_eta_local": LEAF_FIELDS["q_eta"], "q_vbar_local": LEAF_FIELDS["q_vbar"]}
LEADER_FIELDS = {f"/leader/{leaf}": q.fields for leaf, q in LEADER_QUANTITIES.items()}
#: Input kinds of a controller, by the leaf of the input topic.
INPUT_KINDS = ("q_eta", "q_vbar", "alpha", "alpha_dot", "p0", "p0_dot")


class FreeRunError(Exception):
    """A free-running bag cannot be checked; the message names the file and the problem."""


@dataclass
class Stream:
    """One recorded topic: stamps [ns] in log order and the 3-vector of each message."""

    stamps: NDArray[np.int64]
    values: NDArray[np.float64]

    def lookup(self, stamps: NDArray[np.int64]) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        """Index of the message stamped each of ``stamps`` (and whether it exists)."""
        idx = np.searchsorted(self.stamps, stamps)
        idx = np.minimum(idx, max(len(self.stamps) - 1, 0))
        found = (len(self.stamps) > 0) & (self.stamps[idx] == stamps) if len(self.stamps) else \
            np.zeros(len(stamps), dtype=bool)
        return idx, found


@dataclass
class ControllerTicks:
    """What one controller recorded per tick: its stamp and the stamp of each input it used."""

    topics: list[str]
    ticks: NDArray[np.int64]
    inputs: NDArray[np.int64]  # (J, n_inputs), -1: never received (zero used)
    stale_ticks: int


@dataclass
class FreeRun(BagRun):
    """A recorded free-running run."""

    stop_ns: int
    streams: dict[str, Stream] = field(repr=False)
    controllers: dict[str, ControllerTicks] = field(repr=False)
    sizes: dict[str, NDArray[np.int64]] = field(repr=False)
    truncated: bool = False
    notes: list[str] = field(default_factory=list)
    #: samples the recorder's DDS readers reported lost, per topic (recording_report)
    lost: dict[str, int] = field(default_factory=dict)
    #: fleet time [ns] the invariants were checked up to, when a recording gap cut them short (None: all of it)
    checked_until_ns: int | None = None



def is_free_bag(bag: Bag) -> bool:
    """Was this bag recorded from a free-running run?"""
    return bag.metadata.get("mode") == "free" or "/fleet/start" in bag.topics


def _read_stream(bag: Bag, topic: str, fields: Sequence[str]) -> Stream:
    arr = bag.read_arrays(topic, ["stamp_ns", *fields])
    stamps = np.asarray(arr["stamp_ns"], dtype=np.int64)
    if len(fields) == 1:  # named values: one float64[3] field (a JointState's position)
        values = np.asarray(arr[fields[0]], dtype=np.float64).reshape(len(stamps), 3)
    else:
        values = (np.stack([np.asarray(arr[f], dtype=np.float64) for f in fields], axis=1)
                  if len(stamps) else np.zeros((0, len(fields))))
    order = np.argsort(stamps, kind="stable")  # log time = stamp already; keep it robust
    return Stream(stamps[order], values[order])


def expected_inputs(scenario: Scenario, i: int) -> list[str]:
    """The input topics of controller i in the order the kernels take them (the node's order)."""
    names = [f.name for f in scenario.followers]
    ns = names[i]
    own = "_local" if scenario.communication.own_q == "current" else ""
    out = [f"/{ns}/q_eta{own}", f"/{ns}/q_vbar{own}"]
    for k, _ in scenario.graph.in_neighbours(i):
        nb = names[k]
        out += [f"/{nb}/q_eta", f"/{nb}/q_vbar", f"/{nb}/alpha", f"/{nb}/alpha_dot"]
    if scenario.graph.b[i] > 0:
        out += ["/leader/p0", "/leader/p0_dot"]
    return out


def _read_input_stamps(bag: Bag, topic: str, want: list[str]) -> ControllerTicks:
    ticks: list[int] = []
    rows: list[list[int]] = []
    stale = 0
    for _, _, msg in bag.messages([topic]):
        status = msg.status[0]
        keys = [kv.key for kv in status.values]
        if keys != want:
            raise FreeRunError(f"{topic}: inputs {keys} differ from what the graph gives: {want}")
        ticks.append(msg.header.stamp.sec * NS + msg.header.stamp.nanosec)
        rows.append([int(kv.value) for kv in status.values])
        stale += status.level != 0
    return ControllerTicks(want, np.asarray(ticks, dtype=np.int64),
                           np.asarray(rows, dtype=np.int64).reshape(len(rows), len(want)), stale)


def load_free(path: Path, bag_path: Path, bag: Bag, scenario: Scenario,
              sizes: dict[str, NDArray[np.int64]]) -> FreeRun:
    """Read every stream a free-running check needs; raises FreeRunError when one is missing.

    ``sizes``: serialized size of every message per topic (the checker reads them from the chunk index).
    """
    names = tuple(f.name for f in scenario.followers)
    leaves = [leaf for leaf in LEAF_FIELDS if scenario.publish_derived or leaf not in DERIVED_LEAVES]
    if scenario.communication.own_q == "current":
        leaves += list(LOCAL_FIELDS)
    topics = [f"/{ns}/{leaf}" for ns in names for leaf in leaves] + list(LEADER_FIELDS)
    stamp_topics = [f"/{ns}/input_stamps" for ns in names]
    missing = [t for t in topics + stamp_topics if t not in bag.topics]
    if missing:
        raise FreeRunError(f"{bag_path}: not a complete free-running bag: topic(s) missing: {', '.join(missing[:8])}")
    try:
        fields = {**LEAF_FIELDS, **LOCAL_FIELDS}
        streams = {t: _read_stream(bag, t, LEADER_FIELDS.get(t) or fields[t.rsplit("/", 1)[-1]]) for t in topics}
        controllers = {ns: _read_input_stamps(bag, f"/{ns}/input_stamps", expected_inputs(scenario, i))
                       for i, ns in enumerate(names)}
        stop: Any = bag.read_arrays("/fleet/stop", ["clock_ns"])["clock_ns"] if "/fleet/stop" in bag.topics else []
    except BagError as exc:
        raise FreeRunError(str(exc)) from exc
    stop_ns = int(stop[0]) if len(stop) else int(max(s.stamps.max(initial=0) for s in streams.values()))
    report, _ = recording_report(bag)
    try:
        lost = {str(k): int(v) for k, v in ((report or {}).get("lost") or {}).items()}
    except (ValueError, AttributeError, TypeError):
        lost = {}
    return FreeRun(path, bag_path, bag, scenario, names, stop_ns, streams, controllers, sizes,
                   truncated=bag.truncated, lost=lost, notes=cut_part_notes(report))
