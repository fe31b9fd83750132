"""FreeTicker's watchdog: a timer the executor lost is armed again; a healthy one is left alone.

In-process, one node, no other process: the ticker is started by handing its
FleetTime a /fleet/start message directly, and a lost timer is made by
cancelling the ticker's timers behind its back (what the EventsExecutor bug
does, ros2/rclcpp#2803). Every wait is bounded by a deadline.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

pytest.importorskip("rclpy", reason="needs the ROS 2 venv: scripts/bootstrap.sh && . scripts/env.sh")

from ros_harness import wait_until  # noqa: E402


def _ticker(period_s: float) -> tuple[Any, Any, Any, list[int]]:
    import rclpy
    from rosgraph_msgs.msg import Clock

    from fleet_core.timing import NodeClock
    from fleet_ros.free_ticker import FreeTicker
    from fleet_ros.node_main import make_executor

    rclpy.init()
    node = rclpy.create_node("ticker_probe")
    ticks: list[int] = []
    ticker = FreeTicker(node, NodeClock(period_ns=round(period_s * 1e9)), ticks.append)
    executor = make_executor()
    executor.add_node(node)
    start = Clock()
    start.clock.sec, start.clock.nanosec = divmod(time.time_ns(), 1_000_000_000)
    ticker.fleet._start(start)  # as if /fleet/start had arrived: fleet time 0 is now
    return node, ticker, executor, ticks


def _spin(executor: Any, until: Any, timeout: float, what: str) -> Any:
    from fleet_ros.node_main import spin_for

    def poll() -> Any:
        spin_for(executor, 0.02)
        return until()

    return wait_until(poll, timeout, interval=0.0, what=what)


@pytest.fixture
def domain(ros_domain: int, monkeypatch: pytest.MonkeyPatch) -> int:
    """The test's own domain, on localhost only, for the rclpy.init() of this process."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(ros_domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return ros_domain


def test_a_lost_timer_is_armed_again_and_a_healthy_one_is_not_touched(domain: int) -> None:
    import rclpy

    from fleet_ros.free_ticker import WATCHDOG_QUIET_S

    node, ticker, executor, ticks = _ticker(0.01)
    try:
        # healthy: ticks come, the watchdog (every 0.25 s) has nothing to do
        _spin(executor, lambda: len(ticks) >= 150, 30, "150 ticks (1.5 s: past the watchdog's quiet limit)")
        assert ticker.lost_timers == 0
        # lost: the periodic timer stops behind the ticker's back
        ticker.timer.cancel()
        cancelled_at = len(ticks)
        _spin(executor, lambda: ticker.lost_timers >= 1, 30, "the watchdog to notice the lost timer")
        lost_at = len(ticks)
        # nothing ticked in between, but for a timer event the executor had taken before the cancel (seen
        # once in five runs beside a busy core)
        assert lost_at - cancelled_at <= 1, (cancelled_at, lost_at)
        _spin(executor, lambda: len(ticks) >= lost_at + 20, 30, "ticks again after the watchdog armed the ticker")
        # ticks resumed on the grid past the quiet interval: one gap of at least WATCHDOG_QUIET_S, right after the
        # cancel or after the one tick the executor had taken before it (which may also run after the watchdog
        # noticed: seen in a loaded CI run, 10 ms after the tick before it)
        stamps = ticks[cancelled_at - 1:lost_at + 20]
        gaps = [b - a for a, b in zip(stamps, stamps[1:])]
        long_gaps = [k for k, gap in enumerate(gaps) if gap >= WATCHDOG_QUIET_S * 1e9]
        assert long_gaps in ([0], [1]), gaps
        assert ticker.lost_timers == 1
    finally:
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()


GHOST_EDGES = "['/fleet/start /fleet_clock /ghost/leader', '/fleet/stop /fleet_clock /ghost/leader']"


def test_the_fleet_clock_does_not_start_before_every_timed_node_can_hear_it(domain: int) -> None:
    """/fleet/start waits for the start and stop subscriptions of every node that counts fleet time, as the
    node reports them (fleet_ros.connections): a node whose reader matched late got fleet time 0 late (a leader
    1.2-1.6 s late on a busy machine). Nobody subscribes: the clock does not start, its timeout names the node
    and the edges it waits for."""
    import rclpy

    from fleet_runtime.fleet_clock import FleetClockNode

    rclpy.init(args=["--ros-args", "-p", f"edges:={GHOST_EDGES}", "-p", "startup_timeout:=1.5"])
    clock = FleetClockNode()
    executor = make_executor_for(clock)
    try:
        _spin(executor, lambda: clock.finished, 30, "the startup timeout")
        assert not clock.started
        assert clock.failure is not None and "/ghost/leader (no report on /fleet/connections yet)" in clock.failure \
            and "2 edge(s) not matched yet: /fleet/start: /fleet_clock -> /ghost/leader" in clock.failure, clock.failure
    finally:
        executor.remove_node(clock)
        clock.destroy_node()
        rclpy.try_shutdown()


def test_the_fleet_clock_starts_once_the_timed_node_reports_it_hears_it(domain: int) -> None:
    """The node it waits for is up (its FleetTime reports what its start and stop readers matched): the clock
    starts, and the node has the same fleet time 0."""
    import rclpy

    from fleet_ros.free_ticker import FleetTime
    from fleet_runtime.fleet_clock import FleetClockNode

    rclpy.init(args=["--ros-args", "-p", f"edges:={GHOST_EDGES}", "-p", "startup_timeout:=60.0"])
    ghost = rclpy.create_node("leader", namespace="/ghost")
    fleet = FleetTime(ghost)
    clock = FleetClockNode()
    executor = make_executor_for(clock)
    executor.add_node(ghost)
    try:
        _spin(executor, lambda: fleet.started, 60, "the ghost leader to get /fleet/start")
        assert clock.started and not clock.book.unmatched()
        assert fleet.epoch_ns == clock.epoch_ns
        assert clock.connect_times and all(t >= 0 for t in clock.connect_times.values()), clock.connect_times
    finally:
        for n in (clock, ghost):
            executor.remove_node(n)
            n.destroy_node()
        rclpy.try_shutdown()


def make_executor_for(node: Any) -> Any:
    from fleet_ros.node_main import make_executor

    executor = make_executor()
    executor.add_node(node)
    return executor
