"""A per-tick output with no reader writes nothing to DDS, records everything, and gives late readers its history.

fleet_ros.recording.RecordedPublisher(quiet_unmatched=True): in-process, one
node, a part in ``tmp_path``; every wait bounded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("rclpy", reason="needs the ROS 2 venv: scripts/bootstrap.sh && . scripts/env.sh")

from ros_harness import wait_until  # noqa: E402


@pytest.fixture
def domain(ros_domain: int, monkeypatch: pytest.MonkeyPatch) -> int:
    """The test's own domain, on localhost only, for the rclpy.init() of this process."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(ros_domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("FLEET_QUIET_UNMATCHED", "1")  # opt-in (fleet_ros.recording.QUIET_UNMATCHED_ENV)
    return ros_domain


def _spin(executor: Any, until: Any, what: str, timeout: float = 20.0) -> Any:
    from fleet_ros.node_main import spin_for

    def poll() -> Any:
        spin_for(executor, 0.02)
        return until()

    return wait_until(poll, timeout, interval=0.0, what=what)


@pytest.mark.parametrize("reader", ["transient_local", "volatile", "volatile_then_transient_local"])
def test_an_unmatched_output_is_recorded_sent_to_nobody_and_its_history_reaches_a_late_reader(
        reader: str, domain: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.qos import DurabilityPolicy, QoSProfile

    from fleet_bag import open_bag
    from fleet_ros.node_main import make_executor
    from fleet_ros.qos import FREE_QOS, INPUT_QOS
    from fleet_ros.recording import PART_ENV, close_part, open_part
    from fleet_ros.stamped_io import StampedOut
    from fleet_ros.wire import layout_wire

    monkeypatch.setenv(PART_ENV, str(tmp_path / "part"))
    rclpy.init()
    executor = make_executor()
    try:
        open_part()
        node = rclpy.create_node("quiet_probe")
        out = StampedOut(node, TwistStamped, "probe", FREE_QOS, 10_000_000)
        executor.add_node(node)
        # 150 messages with no reader: none written to DDS, every one recorded, the last 100 (depth) kept
        for k in range(150):
            out.publish_at(k * 10_000_000, (float(k), -float(k), 0.5))
        assert out.publisher.unmatched and len(out.publisher.unsent) == FREE_QOS.depth
        wire = layout_wire(TwistStamped)
        got: list[int] = []
        qos = INPUT_QOS if reader == "transient_local" else QoSProfile(depth=100, durability=DurabilityPolicy.VOLATILE)
        assert (qos.durability == DurabilityPolicy.TRANSIENT_LOCAL) == (reader == "transient_local")
        node.create_subscription(TwistStamped, "probe", lambda data: got.append(wire.decode(data, "probe")[0]),
                                 qos, raw=True)
        _spin(executor, lambda: not out.publisher.unmatched, "the writer's matched event")
        assert not out.publisher.unsent
        late: list[int] = []
        if reader == "volatile_then_transient_local":
            # the live view's case: its volatile reader matched first, the fleet's transient-local one after it
            node.create_subscription(TwistStamped, "probe", lambda data: late.append(wire.decode(data, "probe")[0]),
                                     INPUT_QOS, raw=True)
            _spin(executor, lambda: out.publisher.get_subscription_count() == 2, "the second reader's match")
        out.publish_at(150 * 10_000_000, (150.0, -150.0, 0.5))
        _spin(executor, lambda: got and got[-1] == 150 * 10_000_000, "the message published after the match")
        # the first reader, whatever its durability, gets the last 100 the writer kept (what its history would hold)
        assert got == [k * 10_000_000 for k in range(50, 151)]
        if reader == "volatile_then_transient_local":  # and a transient-local one that matched later, from it
            _spin(executor, lambda: late and late[-1] == 150 * 10_000_000, "the late reader's messages")
            # the writer's history of 100 before or after the newest message, whichever reached it first
            assert late in ([k * 10_000_000 for k in range(50, 151)], [k * 10_000_000 for k in range(51, 151)])
        close_part()
        stamps = [t for topic, t, _ in open_bag(tmp_path / "part").raw_messages() if topic == "/probe"]
        assert stamps == [k * 10_000_000 for k in range(151)]  # recorded whether sent or not, once each
        monkeypatch.delenv("FLEET_QUIET_UNMATCHED")  # the default: every message written to DDS
        assert not StampedOut(node, TwistStamped, "probe_default", FREE_QOS, 10_000_000).publisher.unmatched
        node.destroy_node()
    finally:
        close_part()
        executor.shutdown()
        rclpy.try_shutdown()
