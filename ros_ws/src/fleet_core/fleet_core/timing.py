"""Free-running timing: fleet time, node clocks, event-triggered publication, input ages.

In the free-running mode there is no step barrier. Every node keeps its own
clock: a periodic timer of period ``period`` whose tick j is due at fleet
time ``phase + j * period``. *Fleet time* is the time since one start
instant shared by every node of a run (nanoseconds, int); every message is
stamped with the fleet time at which it was made, so stamps from different
processes (and, with synchronised host clocks, different hosts) compare.

This module is the pure part: the settings of the mode (the scenario's
optional ``free_running:`` section), each node's clock, and the tick and
age arithmetic the nodes and the offline check share. It has no ROS import.

Definitions used throughout (README, "Free-running mode"):

* **lateness** of a tick: its actual fleet time minus the time it was due;
  a **deadline miss** is a tick more than half its period late, or a due
  tick that never ran (the timer skipped it);
* **age** of an input at use: the tick's fleet time minus the stamp of the
  message the node holds for that input (the node always uses the newest
  message it holds: zero-order hold).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

from .flat import ParamDecl
from .kinds import Field

NS = 1_000_000_000

#: The control period T [s] (the scenario's ``control_period``, every node's parameter of that name), declared
#: once: > 0 and a whole number of ns (the scenario checks that; stamps are k T); a node's descriptor enforces
#: [1 us, 1 h]; ``default``: what a node starts from without a parameter file.
CONTROL_PERIOD = Field("control_period", "control period T [s]; stamps are k*T", 0.01, low=0.0, low_open=True,
                       unit="s", ros_range=(1e-6, 3600.0))
CONTROL_PERIOD_PARAM = ParamDecl.of_field(CONTROL_PERIOD.name, CONTROL_PERIOD)

#: How the quantizer publishes q(eta), q(vbar) in the free-running mode.
PUBLISH_MODES = ("on_change", "every_step")


class RunMode(StrEnum):
    """How a run's nodes keep time: the value of scripts/run.py ``--mode``, of every node's ``timing.mode``
    parameter and of a bag's ``mode`` metadata (a ``str``: it compares equal to, and prints as, those strings)."""

    #: one step at a time behind the step barrier of /lockstep/tick, stamps k T (bit-identical to in-process)
    LOCKSTEP = "lockstep"
    #: every node on its own clock from /fleet/start, stamped with fleet time
    FREE = "free"


#: Run modes of scripts/run.py and of every node's ``timing.mode`` parameter.
RUN_MODES = tuple(m.value for m in RunMode)
#: Nodes that run a clock of their own (the quantizer reacts to its plant's samples).
CLOCKED_NODES = ("vessel_sim", "controller")


def seconds_to_ns(seconds: float) -> int:
    """Whole nanoseconds of a time in seconds (the one rounding every part uses)."""
    return round(seconds * NS)


def ns_to_seconds(ns: int) -> float:
    """Seconds of an interval of integer nanoseconds: ``ns / 1e9``, exact to the last bit of a float."""
    return ns / NS


@dataclass(frozen=True)
class NodeClock:
    """The timer of one node: tick j is due at fleet time ``phase_ns + j * period_ns``."""

    period_ns: int
    phase_ns: int = 0

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise ValueError(f"period_ns: must be > 0, got {self.period_ns}")
        if not 0 <= self.phase_ns:
            raise ValueError(f"phase_ns: must be >= 0, got {self.phase_ns}")

    def due(self, j: int) -> int:
        """Fleet time [ns] at which tick j is due."""
        return self.phase_ns + j * self.period_ns

    def next_tick(self, t_ns: int) -> int:
        """Index of the first tick due at or after fleet time ``t_ns``."""
        if t_ns <= self.phase_ns:
            return 0
        return -((self.phase_ns - t_ns) // self.period_ns)

    def tick_of(self, t_ns: int) -> int:
        """Index of the last tick due at or before ``t_ns`` (a tick never runs early)."""
        return (t_ns - self.phase_ns) // self.period_ns


#: The numeric fields of ``free_running:`` (:class:`FreeRunning`), declared once: the scenario check
#: (:func:`validate_free_running`) and the node parameters that carry them (:data:`MAX_INPUT_AGE_PARAM` of the
#: controller, :data:`START_LEAD_PARAM` of the fleet clock, the ``timing.*`` of :data:`TIMING_PARAMS`).
HEARTBEAT_PERIOD = Field("heartbeat_period", "heartbeat of the q(eta), q(vbar) rules sent on events", None,
                         low=0.0, high=3600.0, low_open=True, unit="s")
MAX_INPUT_AGE = Field("max_input_age", "an input older than this at use is reported stale [s] (it is still held); "
                      "must exceed the heartbeats of the communication policy's rules", 1.5, low=0.0, high=3600.0,
                      low_open=True, unit="s", ros_range=(1e-3, 3600.0))
CONTROLLER_OFFSET = Field("controller_offset", "the controllers' deadline after their sample (fraction of T)",
                          0.3, low=0.0, high=1.0, high_open=True)
LEVEL_OFFSET = Field("level_offset", "extra deadline per topological level of the follower graph (fraction of T)",
                     0.05, low=0.0, high=1.0, high_open=True)
START_LEAD = Field("start_lead", "seconds between publishing /fleet/start and fleet time 0", 0.5, low=0.0, high=60.0,
                   low_open=True, unit="s", ros_range=(1e-3, 60.0))
#: The scheduling priority of the control loop's processes (leader, plants, quantizers, controllers): the
#: paper example's law diverges once its loop delay reaches about 40 ms (docs/free_running.md, "Priority of the
#: loop"), and a loaded machine gave it more than that at normal priority.
NICE = Field("nice", "the nice value of the control loop's processes (lower: a larger share of the CPU and shorter "
             "wake-up delays than the machine's ordinary work at 0; below the process's own it needs root or "
             "CAP_SYS_NICE, else a warning and the priority is left as it is; 0: left as it is)",
             -10, low=-20, high=19, integer=True)
#: The run clocks' own (lockstep and fleet clock): the wait for every node, and the free-running drain after the stop.
#: Declared here, not in the nodes, because the bring-up writes them and a per-host run reads them back.
STARTUP_TIMEOUT = Field("startup_timeout", "seconds for every node to come up and report ready", 60.0, low=0.1,
                        high=1e6, unit="s")
DRAIN = Field("drain", "seconds after /fleet/stop before the run is over (last deliveries)", 0.5, low=0.0, high=60.0,
              unit="s")
#: ``free_running.clocks.<node>``: a node's own period and phase
CLOCK_PERIOD = Field("period", "period of this node's timer [s]", None, low=1e-4, high=3600.0, unit="s")
CLOCK_PHASE = Field("phase", "fleet time of this node's first tick [s]; tick j is due at phase + j period", 0.0,
                    low=0.0, high=3600.0, unit="s")


@dataclass(frozen=True)
class FreeRunning:
    """Settings of the free-running mode (scenario section ``free_running:``).

    Attributes:
        publish: ``on_change`` (q(eta), q(vbar) published only when the
            quantized value changes, plus a heartbeat) or ``every_step``
            (every plant sample, as in lockstep).
        heartbeat_period: when set, the heartbeat [s] of the q(eta), q(vbar)
            rules sent on events (fleet_core.communication.free_running_policy);
            None (the default): the communication policy's own heartbeats.
        max_input_age: an input older than this at use is reported stale [s];
            must exceed ``heartbeat_period`` when set (an unchanged q is that old).
        controller_offset: the controllers' deadline after their sample, as a
            fraction of T: a controller ticks as soon as its own sample of the
            period (and the every-tick inputs it waits for) is in, and at the
            latest at this deadline on what it holds (:meth:`deadline_of`).
        level_offset: extra deadline per topological level of the follower graph
            (fraction of T): an in-neighbour's alpha of this period comes later.
        start_lead: seconds between the start message and fleet time 0.
        connect_timeout: seconds an edge of the graph may stay unmatched (after both its nodes are up)
            before the start fails naming it.
        tau_timeout: seconds a plant holds the last tau it heard (by its stamp) before it applies zero
            (docs/plant_contract.md).
        clocks: per-node overrides ``{"leader" | "<follower>/vessel_sim" |
            "<follower>/controller": {"period": s, "phase": s}}``.
        nice: the nice value the control loop's processes run at (:data:`NICE`; every thread of the
            process, fleet_ros.priority).
    """

    publish: str = "on_change"
    heartbeat_period: float | None = None
    max_input_age: float = float(MAX_INPUT_AGE.default or 0.0)
    controller_offset: float = float(CONTROLLER_OFFSET.default or 0.0)
    level_offset: float = float(LEVEL_OFFSET.default or 0.0)
    start_lead: float = float(START_LEAD.default or 0.0)
    connect_timeout: float = 20.0
    tau_timeout: float = 0.5
    clocks: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    nice: int = int(NICE.default or 0)

    def to_document(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "publish": self.publish, "max_input_age": self.max_input_age,
            "controller_offset": self.controller_offset, "level_offset": self.level_offset,
            "start_lead": self.start_lead, "connect_timeout": self.connect_timeout,
            "tau_timeout": self.tau_timeout, "nice": self.nice,
        }
        if self.heartbeat_period is not None:
            doc["heartbeat_period"] = self.heartbeat_period
        if self.clocks:
            doc["clocks"] = {k: dict(v) for k, v in self.clocks.items()}
        return doc

    def with_overrides(self, **changes: Any) -> "FreeRunning":
        """A copy with the given fields replaced (None values ignored); validated again."""
        new = replace(self, **{k: v for k, v in changes.items() if v is not None})
        problems = validate_free_running(new)
        if problems:
            raise ValueError("; ".join(f"{p}: {m}" for p, m in problems))
        return new

    def clock_of(self, node: str, control_period: float, level: int = 0) -> NodeClock:
        """The clock of ``node`` ("leader", "<follower>/vessel_sim", "<follower>/controller").

        Defaults: period T; phase 0 for the leader and the plants (they sample
        together); a controller's tick j is due at its plant's sample j (its
        phase is its plant's): it ticks when that sample is in, at the latest at
        its deadline (:meth:`deadline_of`), so its lateness is how long it waited.
        """
        period = control_period
        phase = 0.0
        if node.endswith("/controller"):
            plant = self.clocks.get(node.rsplit("/", 1)[0] + "/vessel_sim", {})
            phase = float(plant.get("phase", phase))
        own = self.clocks.get(node, {})
        period = float(own.get("period", period))
        phase = float(own.get("phase", phase))
        return NodeClock(seconds_to_ns(period), seconds_to_ns(phase))


    def deadline_of(self, control_period: float, level: int = 0) -> int:
        """A controller's deadline after its due time [ns]: ``(controller_offset + level * level_offset) T``
        for a controller at topological ``level`` of the follower graph, at most ``MAX_DEADLINE`` T (a tick
        later than T / 2 counts as a deadline miss)."""
        fraction = min(self.controller_offset + level * self.level_offset, MAX_DEADLINE)
        return seconds_to_ns(fraction * control_period)


#: The latest deadline of a controller, fraction of T (below the deadline miss at T / 2).
MAX_DEADLINE = 0.45

_FREE_KEYS = ("publish", "heartbeat_period", "max_input_age", "controller_offset", "level_offset",
              "start_lead", "connect_timeout", "tau_timeout", "clocks", "nice")


#: The controller's ``max_input_age`` (changeable while it runs) and the fleet clock's ``start_lead``.
MAX_INPUT_AGE_PARAM = ParamDecl.of_field(MAX_INPUT_AGE.name, MAX_INPUT_AGE, description=f"free mode: "
                                         f"{MAX_INPUT_AGE.description}", read_only=False)
START_LEAD_PARAM = ParamDecl.of_field(START_LEAD.name, START_LEAD)
STARTUP_TIMEOUT_PARAM = ParamDecl.of_field(STARTUP_TIMEOUT.name, STARTUP_TIMEOUT)
DRAIN_PARAM = ParamDecl.of_field(DRAIN.name, DRAIN)


def timing_decls(*, clocked: bool = True, deadline: bool = False) -> tuple[ParamDecl, ...]:
    """The ``timing.*`` parameters of a fleet node (``clocked``: it has a timer of its own, :data:`CLOCKED_NODES`
    and the leader); ``timing.period`` / ``timing.phase`` hold its clock (:meth:`FreeRunning.clock_of`);
    ``deadline``: a node driven by its samples (the controller), with the latest time of its tick after its due
    time (:meth:`FreeRunning.deadline_of`)."""
    rows = [
        ParamDecl("timing.mode", RunMode.LOCKSTEP.value, "lockstep (ticks of /lockstep/tick, stamps k*T) or free "
                  "(own clock, stamps in fleet time since /fleet/start)"),
        ParamDecl("timing.duration", 0.0, "free mode: fleet time [s] after which the node stops ticking (0: none)",
                  0.0, 1e9),
        ParamDecl.of_field("timing.nice", NICE, default=0, description="free mode: the nice value this node's "
                           "process runs at, every thread of it (lower: a larger share of the CPU and shorter wake-up "
                           "delays than the machine's ordinary work at 0; below the process's own it needs root or "
                           "CAP_SYS_NICE, else a warning; 0: left as it is; fleet_ros.priority)"),
    ]
    if clocked:
        rows += [
            # 0: not set (the control period); a set one lies in CLOCK_PERIOD's range
            ParamDecl("timing.period", 0.0, f"free mode: {CLOCK_PERIOD.description} (0: control_period)", 0.0,
                      CLOCK_PERIOD.high),
            ParamDecl.of_field("timing.phase", CLOCK_PHASE, description=f"free mode: {CLOCK_PHASE.description}"),
        ]
    if deadline:
        rows.append(ParamDecl("timing.deadline", 0.0, "free mode: tick j runs as soon as the node's own sample of "
                              "period j (and the every-tick inputs it waits for) is in, at the latest this long "
                              "after it is due, on what it holds [s] (0: at the due time)", 0.0, 3600.0))
    return tuple(rows)


def validate_free_running(fr: FreeRunning, followers: Sequence[str] | None = None) -> list[tuple[str, str]]:
    """Problems of a :class:`FreeRunning` as (field path, reason) pairs."""
    p = "free_running"
    out: list[tuple[str, str]] = []
    if fr.publish not in PUBLISH_MODES:
        out.append((f"{p}.publish", f"unknown {fr.publish!r}, expected one of: {', '.join(PUBLISH_MODES)}"))

    def check(path: str, value: Any, f: Field) -> None:
        why = (f.problem(value) if isinstance(value, (int, float)) and not isinstance(value, bool)
               else f"expected a number, got {value!r}")
        if why is not None:
            out.append((path, why))

    for f in (HEARTBEAT_PERIOD, MAX_INPUT_AGE, START_LEAD, CONTROLLER_OFFSET, LEVEL_OFFSET):
        if getattr(fr, f.name) is not None:  # heartbeat_period: None is the policy's own
            check(f"{p}.{f.name}", getattr(fr, f.name), f)
    if isinstance(fr.nice, bool) or not isinstance(fr.nice, int) or NICE.problem(fr.nice) is not None:
        out.append((f"{p}.nice", f"must be a whole number in [-20, 19], got {fr.nice!r}"))
    for name in ("connect_timeout", "tau_timeout"):
        value = getattr(fr, name)
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                and 0 < value <= 3600.0):
            out.append((f"{p}.{name}", f"must be a number in (0, 3600], got {value!r}"))
    if not out and fr.heartbeat_period is not None and fr.max_input_age <= fr.heartbeat_period:
        out.append((f"{p}.max_input_age", f"must exceed heartbeat_period ({fr.heartbeat_period:g} s): an "
                    f"unchanged q is up to that old, got {fr.max_input_age:g}"))
    allowed = None
    if followers is not None:
        allowed = {"leader"} | {f"{n}/{node}" for n in followers for node in CLOCKED_NODES}
    for key, value in fr.clocks.items():
        path = f"{p}.clocks.{key}"
        if allowed is not None and key not in allowed:
            out.append((path, "unknown node (allowed: leader, <follower>/vessel_sim, <follower>/controller)"))
            continue
        if not isinstance(value, Mapping) or not value or set(value) - {CLOCK_PERIOD.name, CLOCK_PHASE.name}:
            out.append((path, "expected a mapping with period and/or phase [s]"))
            continue
        for f in (CLOCK_PERIOD, CLOCK_PHASE):
            if f.name in value:
                check(f"{path}.{f.name}", value[f.name], f)
    return out


def parse_free_running(value: Any, followers: Sequence[str]) -> tuple[FreeRunning | None, list[tuple[str, str]]]:
    """The ``free_running:`` section of a scenario document, and its problems."""
    if value is None:
        return FreeRunning(), []
    if not isinstance(value, Mapping):
        return None, [("free_running", f"expected a mapping, got {type(value).__name__}")]
    unknown = sorted(str(k) for k in value if k not in _FREE_KEYS)
    if unknown:
        return None, [(f"free_running.{k}", f"unknown key (allowed: {', '.join(_FREE_KEYS)})") for k in unknown]
    kwargs: dict[str, Any] = {}
    for key in _FREE_KEYS:
        if key in value:
            raw = value[key]
            if key == "clocks":
                if not isinstance(raw, Mapping):
                    return None, [("free_running.clocks", "expected a mapping of node -> {period, phase}")]
                raw = {str(k): v for k, v in raw.items()}
            elif key != "publish" and isinstance(raw, bool):
                return None, [(f"free_running.{key}", f"expected a number, got {raw!r}")]
            kwargs[key] = raw
    fr = FreeRunning(**kwargs)
    problems = validate_free_running(fr, followers)
    return (None if problems else fr), problems


def graph_levels(in_neighbours: Sequence[Sequence[int]], order: Sequence[int] | None) -> list[int]:
    """Topological level of each follower (0: no in-neighbour); all 0 on a graph with cycles."""
    n = len(in_neighbours)
    if order is None:
        return [0] * n
    level = [0] * n
    for i in order:
        level[i] = max((level[k] + 1 for k in in_neighbours[i]), default=0)
    return level
