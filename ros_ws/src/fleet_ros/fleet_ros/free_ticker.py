"""Fleet time and a node's own clock in the free-running mode.

Every node of a free-running run subscribes to ``/fleet/start`` (the system
time of fleet time 0, sent once by ``/fleet_clock`` when every node is up and
holds its first inputs) and ``/fleet/stop`` (the fleet time after which no
node ticks). :class:`FleetTime` turns the system clock into fleet time;
:class:`FreeTicker` runs a node's periodic timer on the grid of its
:class:`fleet_core.timing.NodeClock` (tick j due at ``phase + j period``),
from the first due tick after the start instant until the stop time.

Alignment: rcl timers count their period from their creation, so the ticker
creates a one-shot timer that fires at the first due tick and creates the
periodic timer there. If that one-shot fired late (a busy CPU), every later
tick would inherit the offset; so when the smallest lateness of the last
``REANCHOR_WINDOW`` ticks exceeds ``REANCHOR_FRACTION`` of the period (a
persistent offset, not jitter), the ticker re-anchors: the periodic timer
is replaced by a one-shot at the next due tick, as at the start.

Watchdog: rclpy's EventsExecutor can miss a timer created inside a callback
(the one-shot, or the periodic timer the one-shot creates; the same bug is
open in rclcpp, ros2/rclcpp#2803, and was seen here once: a leader that
never ticked). A timer made with the node, before spinning, checks every
WATCHDOG_PERIOD_S whether a started, unfinished ticker went WATCHDOG_PERIODS
periods (at least WATCHDOG_QUIET_S) past its first due tick or its last tick
without a tick, and if so arms it again (logged, counted in ``lost_timers``).
A round that itself comes late (the whole process was stalled: SIGSTOP, a
starved CPU) only notes the time: after a stall the periodic timer is overdue
too and fires on its own. The watchdog stops with the ticker's end.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from fleet_core.timing import NodeClock
from .connections import ConnectionReport
from .priority import apply_nice
from .qos import LATCHED_QOS
from .recording import hold_records, release_records
from .stamps import time_ns_of
from .time_source import host_clock
from .time_sync import attach_time_sync
from .topics import START_TOPIC, STOP_TOPIC

#: No stop time known yet.
NEVER_NS = 2**62
#: Re-anchor the timer when every one of the last REANCHOR_WINDOW ticks was
#: later than REANCHOR_FRACTION of the period.
REANCHOR_WINDOW = 10
REANCHOR_FRACTION = 0.1
#: The watchdog's period [s], and how long without a tick it takes as a lost timer: this many
#: periods, at least WATCHDOG_QUIET_S (a starved CPU delays ticks; it does not lose timers).
WATCHDOG_PERIOD_S = 0.25
WATCHDOG_PERIODS = 10
WATCHDOG_QUIET_S = 1.0


class FleetTime:
    """Fleet time of this process: the shore's time (fleet_ros.time_source) minus the start instant.

    Across hosts, the host's clock is corrected by its measured offset to the
    shore's (fleet_ros.time_sync); on one machine they share one clock.
    """

    def __init__(self, node: Node, on_start: Callable[[int], None] | None = None,
                 on_stop: Callable[[int], None] | None = None) -> None:
        self.epoch_ns: int | None = None
        self.stop_ns = NEVER_NS
        self._on_start = on_start
        self._on_stop = on_stop
        self.clock = host_clock()
        # the loop's processes run ahead of the machine's ordinary work (timing.nice; fleet_ros.priority)
        if node.has_parameter("timing.nice"):
            why = apply_nice(int(node.get_parameter("timing.nice").value))
            if why is not None:
                node.get_logger().warning(why)
        attach_time_sync(node)  # once per process: the host's offset to the shore's, measured or followed
        self.sub_start = node.create_subscription(Clock, START_TOPIC, self._start, LATCHED_QOS)
        self.sub_stop = node.create_subscription(Clock, STOP_TOPIC, self._stop, LATCHED_QOS)
        # every free-running node reports what its endpoints matched (the fleet clock starts once all are)
        self.connections = ConnectionReport(node)

    @property
    def started(self) -> bool:
        return self.epoch_ns is not None

    def now(self) -> int:
        """Fleet time [ns] now (before the start: negative or meaningless; check :attr:`started`)."""
        return self.clock.shore_ns() - (self.epoch_ns or 0)

    def of_system(self, system_ns: int) -> int:
        """A stamp in this host's system time (an outside plant's) as fleet time."""
        return self.clock.to_shore(system_ns) - (self.epoch_ns or 0)

    def _start(self, msg: Clock) -> None:
        if self.epoch_ns is not None:
            return  # one run, one start instant
        self.epoch_ns = self.clock.epoch_ns = time_ns_of(msg.clock)
        self.connections.running()
        if self._on_start is not None:
            self._on_start(self.epoch_ns)

    def _stop(self, msg: Clock) -> None:
        self.stop_ns = min(self.stop_ns, time_ns_of(msg.clock))
        if self._on_stop is not None:
            self._on_stop(self.stop_ns)


class FreeTicker:
    """Calls ``on_tick(t_ns)`` on the node's own clock grid, in fleet time, from start to stop."""

    def __init__(self, node: Node, clock: NodeClock, on_tick: Callable[[int], None], *,
                 horizon_ns: int = NEVER_NS) -> None:
        self.node = node
        self.clock = clock
        self.on_tick = on_tick
        self.horizon_ns = horizon_ns
        self.fleet = FleetTime(node, on_start=self._arm)
        self.timer: Any = None
        self._oneshot: Any = None
        self.ticks = 0
        self.reanchors = 0
        self.lost_timers = 0
        self._late_run = 0  # consecutive ticks later than REANCHOR_FRACTION of the period
        self._due_ns = 0  # fleet time of the first tick of the last arming
        self._last_tick_ns = 0
        self._last_watch = time.monotonic()
        self.handed_over = False
        self.watchdog = node.create_timer(WATCHDOG_PERIOD_S, self._watch)

    def hand_over(self) -> None:
        """Its node ticks itself from now on (a controller on board: its sample arms its deadline): no timer is
        armed at the start and the watchdog stands down; fleet time, the stop and the horizon stay here."""
        self.handed_over = True

    @property
    def end_ns(self) -> int:
        """Fleet time after which no tick runs: the horizon or the stop time, whichever is first."""
        return min(self.horizon_ns, self.fleet.stop_ns)

    def _arm(self, _epoch_ns: int | None = None) -> None:
        """A one-shot timer at the next due tick (it then starts the periodic timer)."""
        if self.handed_over:
            return
        now = self.fleet.now()
        first = self.clock.due(self.clock.next_tick(now))
        self._due_ns = first
        self._oneshot = self.node.create_timer(max(first - now, 0) / 1e9, self._first)

    def _first(self) -> None:
        self._oneshot.cancel()
        self.node.destroy_timer(self._oneshot)
        self._oneshot = None
        self.timer = self.node.create_timer(self.clock.period_ns / 1e9, self._tick)
        self._tick()

    def _tick(self) -> None:
        t = self.fleet.now()
        if t > self.end_ns:
            if self.timer is not None:
                self.timer.cancel()
            return
        self.ticks += 1
        self._last_tick_ns = t
        part = hold_records()  # the tick's records in one write call (fleet_ros.recording)
        try:
            self.on_tick(t)
        finally:
            release_records(part)
        late = t - self.clock.due(self.clock.tick_of(t))
        self._late_run = self._late_run + 1 if late > REANCHOR_FRACTION * self.clock.period_ns else 0
        if self._late_run >= REANCHOR_WINDOW and self.timer is not None:
            self._late_run = 0
            self.reanchors += 1
            self.timer.cancel()
            self.node.destroy_timer(self.timer)
            self.timer = None
            self._arm()

    def _watch(self) -> None:
        """Arm again when a started, unfinished ticker has not ticked for WATCHDOG_PERIODS periods."""
        mono = time.monotonic()
        stalled = mono - self._last_watch > 2 * WATCHDOG_PERIOD_S
        self._last_watch = mono
        if not self.fleet.started or stalled or self.handed_over:
            if self.handed_over:
                self.watchdog.cancel()
            return
        now = self.fleet.now()
        if now > self.end_ns:
            self.watchdog.cancel()
            return
        quiet = max(WATCHDOG_PERIODS * self.clock.period_ns, round(WATCHDOG_QUIET_S * 1e9))
        since = now - max(self._last_tick_ns, self._due_ns)
        if since < quiet:
            return
        self.lost_timers += 1
        self.node.get_logger().warning(
            f"no tick for {since / 1e9:.3f} s at fleet time "
            f"{now / 1e9:.3f} s: the executor lost the timer; arming it again")
        for timer in (self._oneshot, self.timer):
            if timer is not None:
                timer.cancel()
                self.node.destroy_timer(timer)
        self._oneshot = self.timer = None
        self._arm()


def timing_params(*, clocked: bool = True, deadline: bool = False) -> tuple[Any, ...]:
    """The ``timing.*`` parameters of a fleet node (fleet_core.timing.timing_decls, as ParamSpec rows)."""
    from fleet_core.timing import timing_decls

    from .node_params import ParamSpec

    return ParamSpec.of(timing_decls(clocked=clocked, deadline=deadline))


def clock_of(values: dict[str, Any]) -> NodeClock:
    """The node's clock from its declared parameters (timing.period 0 means control_period)."""
    from fleet_core.timing import seconds_to_ns

    period = float(values["timing.period"]) or float(values["control_period"])
    return NodeClock(seconds_to_ns(period), seconds_to_ns(float(values["timing.phase"])))


def horizon_of(values: dict[str, Any]) -> int:
    from fleet_core.timing import seconds_to_ns

    duration = float(values["timing.duration"])
    return seconds_to_ns(duration) if duration > 0 else NEVER_NS


def is_free(values: dict[str, Any]) -> bool:
    """True in the free-running mode; raises ValueError on an unknown mode."""
    mode = values["timing.mode"]
    if mode not in ("lockstep", "free"):
        raise ValueError(f"timing.mode: expected lockstep or free, got {mode!r}")
    return bool(mode == "free")
