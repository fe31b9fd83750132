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
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet_bag import Bag, BagError
from fleet_core.layouts import DERIVED_LEAVES, FOLLOWER_QUANTITIES, LEADER_QUANTITIES, controller_inputs
from fleet_core.scenario import Scenario
from fleet_core.timing import NS

from .recording import Recording
from .restarts import RESTARTS_TOPIC, Window, apply_restarts

#: The streams a free-running check reads, and the fields of their three values (fleet_core.layouts); a run
#: with publish_derived false has none of DERIVED_LEAVES.
LEAF_FIELDS = {leaf: FOLLOWER_QUANTITIES[leaf].fields for leaf in
               ("eta", "vbar", "v", "q_eta", "q_vbar", "alpha", "alpha_dot", "e1", "e2", "thetahat", "tau")}
#: own_q current (fleet_core.communication): the quantizers' on-board q, in q's layout.
LOCAL_FIELDS = {"q_eta_local": LEAF_FIELDS["q_eta"], "q_vbar_local": LEAF_FIELDS["q_vbar"]}
LEADER_FIELDS = {f"/leader/{leaf}": q.fields for leaf, q in LEADER_QUANTITIES.items()}
#: The fleet clock's stop (a rosgraph_msgs/Clock of the fleet time the run stopped at).
STOP_TOPIC = "/fleet/stop"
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

    def held_at(self, stamps: NDArray[np.int64]) -> NDArray[np.float64]:
        """The value held at each of ``stamps``, as a receiver that keeps the newest message holds it: the
        newest message stamped at or before it (the first message before the first; NaN when there is none)."""
        if not len(self.stamps):
            return np.full((len(stamps), *self.values.shape[1:]), np.nan)
        idx = np.maximum(np.searchsorted(self.stamps, stamps, side="right") - 1, 0)
        return np.asarray(self.values[idx], dtype=np.float64)


@dataclass
class ControllerTicks:
    """What one controller recorded per tick: its stamp and the stamp of each input it used."""

    topics: list[str]
    ticks: NDArray[np.int64]
    inputs: NDArray[np.int64]  # (J, n_inputs), -1: never received (zero used)
    stale_ticks: int
    #: per tick: was its thetahat_dot integrated into the next thetahat (False while the controller was blind:
    #: an input stale or its tau not heard, docs/free_running.md); None: a bag from before the key existed
    adapt: NDArray[np.bool_] | None = None
    #: per tick: its own q was stale, so it published tau = 0 (None: as adapt)
    tau_off: NDArray[np.bool_] | None = None
    #: tick index -> thetahat a respawned controller resumed from at that tick (fleet_analysis.restarts)
    resumes: dict[int, float] = field(default_factory=dict)


@dataclass
class FreeRun(Recording):
    """A recorded free-running run."""

    #: fleet time [ns] of /fleet/stop (no node ticks after it), or of the newest message of a bag without it
    stop_ns: int
    streams: dict[str, Stream] = field(repr=False)
    controllers: dict[str, ControllerTicks] = field(repr=False)
    #: samples the recorder's DDS readers reported lost, per topic (recording_report)
    lost: dict[str, int] = field(default_factory=dict)
    #: the topics the invariants (b), (d), (p) read: only a sample lost on one of them can explain a discrepancy
    read_topics: frozenset[str] = frozenset()
    #: fleet time [ns] the invariants were checked up to, when a recording gap or the cut end of the bag cut
    #: them short (None: all of it), and why
    checked_until_ns: int | None = None
    checked_until_why: str = ""
    #: the bag holds the fleet clock's /fleet/stop (else ``stop_ns`` is only its newest message)
    stopped: bool = True
    #: thetahat of every controller tick as check (d) recomputes it (thetahat, thetahat_dot, kappa), by
    #: follower: what stands in for it when the run did not publish it (fleet_analysis.requirements_check)
    recomputed_thetahat: dict[str, Stream] = field(default_factory=dict, repr=False)
    #: per follower: the windows in which its respawned controller or quantizer was down (fleet_analysis.restarts)
    windows: dict[str, list[Window]] = field(default_factory=dict)
    #: per topic: the messages a killed controller published after its last complete tick, set aside from
    #: ``streams`` (its half-done ticks are not checked) but still what its out-neighbours may have used
    set_aside: dict[str, Stream] = field(default_factory=dict, repr=False)


#: The key after the inputs in a tick's input_stamps: "1" when its thetahat_dot is integrated, "0" when the
#: controller was blind (vessel_controller: no windup while blind).
ADAPT_KEY = "adapt"
#: Its value when the controller's own q was stale: no adaptation, and it published tau = 0.
TAU_OFF = "off"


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
    return controller_inputs(names[i], [names[k] for k, _ in scenario.graph.in_neighbours(i)],
                             bool(scenario.graph.b[i] > 0), local_q=scenario.communication.own_q == "current")


def _read_input_stamps(bag: Bag, topic: str, want: list[str]) -> ControllerTicks:
    ticks: list[int] = []
    rows: list[list[int]] = []
    adapt: list[bool] = []
    off: list[bool] = []
    stale = 0
    n = len(want)
    for _, _, msg in bag.messages([topic]):
        status = msg.status[0]
        keys = [kv.key for kv in status.values]
        if keys[:n] != want or keys[n:] not in ([], [ADAPT_KEY]):
            raise FreeRunError(f"{topic}: inputs {keys} differ from what the graph gives: {want}")
        ticks.append(msg.header.stamp.sec * NS + msg.header.stamp.nanosec)
        rows.append([int(kv.value) for kv in status.values[:n]])
        if len(keys) > n:
            adapt.append(status.values[n].value == "1")
            off.append(status.values[n].value == TAU_OFF)
        stale += status.level != 0
    return ControllerTicks(want, np.asarray(ticks, dtype=np.int64),
                           np.asarray(rows, dtype=np.int64).reshape(len(rows), len(want)), stale,
                           np.asarray(adapt, dtype=bool) if len(adapt) == len(ticks) and adapt else None,
                           tau_off=np.asarray(off, dtype=bool) if len(off) == len(ticks) and off else None)


def load_free(rec: Recording) -> FreeRun:
    """Read every stream a free-running check needs from an open recording; raises FreeRunError when one is
    missing."""
    bag, bag_path, scenario, names = rec.bag, rec.bag_path, rec.scenario, rec.names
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
        stop: Any = bag.read_arrays(STOP_TOPIC, ["clock_ns"])["clock_ns"] if STOP_TOPIC in bag.topics else []
    except BagError as exc:
        raise FreeRunError(str(exc)) from exc
    stop_ns = int(stop[0]) if len(stop) else int(max(s.stamps.max(initial=0) for s in streams.values()))
    try:
        lost = {str(k): int(v) for k, v in ((rec.recorder_report or {}).get("lost") or {}).items()}
    except (ValueError, AttributeError, TypeError):
        lost = {}
    run = FreeRun(**{**rec.recording_fields(), "notes": list(rec.notes)}, stop_ns=stop_ns, streams=streams,
                  controllers=controllers, lost=lost, stopped=len(stop) > 0,
                  read_topics=frozenset([*topics, *stamp_topics, STOP_TOPIC, RESTARTS_TOPIC]))
    apply_restarts(run)  # respawned nodes: their down windows and resume states (fleet_analysis.restarts)
    return run
