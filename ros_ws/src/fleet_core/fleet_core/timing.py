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
        clocks: per-node overrides ``{"leader" | "<follower>/vessel_sim" |
            "<follower>/controller": {"period": s, "phase": s}}``.
    """

    publish: str = "on_change"
    heartbeat_period: float | None = None
    max_input_age: float = 1.5
    controller_offset: float = 0.3
    level_offset: float = 0.05
    start_lead: float = 0.5
    clocks: Mapping[str, Mapping[str, float]] = field(default_factory=dict)

    def to_document(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "publish": self.publish, "max_input_age": self.max_input_age,
            "controller_offset": self.controller_offset, "level_offset": self.level_offset,
            "start_lead": self.start_lead,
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
              "start_lead", "clocks")


def validate_free_running(fr: FreeRunning, followers: Sequence[str] | None = None) -> list[tuple[str, str]]:
    """Problems of a :class:`FreeRunning` as (field path, reason) pairs."""
    p = "free_running"
    out: list[tuple[str, str]] = []
    if fr.publish not in PUBLISH_MODES:
        out.append((f"{p}.publish", f"unknown {fr.publish!r}, expected one of: {', '.join(PUBLISH_MODES)}"))

    def positive(name: str, value: float, high: float = 3600.0) -> None:
        if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= high):
            out.append((f"{p}.{name}", f"must be a number in (0, {high:g}], got {value!r}"))

    if fr.heartbeat_period is not None:
        positive("heartbeat_period", fr.heartbeat_period)
    positive("max_input_age", fr.max_input_age)
    positive("start_lead", fr.start_lead, 60.0)
    for name in ("controller_offset", "level_offset"):
        value = getattr(fr, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 <= value < 1):
            out.append((f"{p}.{name}", f"must be a fraction of T in [0, 1), got {value!r}"))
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
        if not isinstance(value, Mapping) or not value or set(value) - {"period", "phase"}:
            out.append((path, "expected a mapping with period and/or phase [s]"))
            continue
        if "period" in value:
            period = value["period"]
            if not (isinstance(period, (int, float)) and math.isfinite(period) and 1e-4 <= period <= 3600):
                out.append((f"{path}.period", f"must be a number in [1e-4, 3600] s, got {period!r}"))
        if "phase" in value:
            phase = value["phase"]
            if not (isinstance(phase, (int, float)) and math.isfinite(phase) and 0 <= phase <= 3600):
                out.append((f"{path}.phase", f"must be a number in [0, 3600] s, got {phase!r}"))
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
