"""One table of the message layouts (fleet_core.layouts), read by every side of a topic.

The topic table's types are the layouts' types; every field path names a float64
leaf of its message type (checked against rosbags' Jazzy type store, not against
the code that uses the table); fleet_analysis no longer imports fleet_ros.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from fleet_bag import open_bag  # noqa: F401  (fleet_bag on sys.path for the type store)
from fleet_bag.typesupport import jazzy_typestore
from fleet_core.layouts import FOLLOWER_QUANTITIES, LAYOUTS, LEADER_QUANTITIES, SAMPLE_LEAVES
from fleet_ros.topics import TOPIC_TABLE

REPO = Path(__file__).resolve().parents[1]


def leaf_type(msgtype: str, path: str) -> str:
    store = jazzy_typestore()
    *parents, leaf = path.split(".")
    for part in parents:
        fields = dict(store.fielddefs[msgtype][1])
        msgtype = fields[part][1]
    kind, rest = dict(store.fielddefs[msgtype][1])[leaf]
    return str(rest[0])


def test_every_layout_field_is_a_float64_leaf() -> None:
    for name, layout in LAYOUTS.items():
        assert layout.msgtype == name
        assert len(set(layout.fields)) == 3
        for path in layout.fields:
            assert leaf_type(name, path) == "float64", (name, path)


def test_topic_table_types_and_publishers_are_the_layouts() -> None:
    by_leaf = {info.name.rsplit("/", 1)[-1]: info for info in TOPIC_TABLE if info.name.startswith("/{ns}/")}
    for leaf, q in FOLLOWER_QUANTITIES.items():
        assert by_leaf[leaf].type == q.msgtype, leaf
        assert by_leaf[leaf].per_step == q.per_step, leaf
        assert by_leaf[leaf].publisher == q.node, leaf  # the node a check says was down publishes it
    for leaf, q in LEADER_QUANTITIES.items():
        assert {i.name: i.type for i in TOPIC_TABLE}[f"/leader/{leaf}"] == q.msgtype
        assert {i.name: i.publisher for i in TOPIC_TABLE}[f"/leader/{leaf}"] == q.node
    assert SAMPLE_LEAVES == ("eta", "vbar", "v", "q_eta", "q_vbar")


def test_fleet_analysis_does_not_import_fleet_ros() -> None:
    code = ("import sys; sys.path[:0] = sys.argv[1].split(\":\"); "
            "import fleet_analysis.cli, fleet_analysis.series, fleet_analysis.report; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('fleet_ros', 'rclpy')); "
            "assert not bad, bad")
    proc = subprocess.run([sys.executable, "-c", code, ":".join(str(d) for d in sorted((REPO / "ros_ws" / "src").glob("*")))], capture_output=True, text=True,
                          timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    assert "fleet_ros" not in (REPO / "ros_ws/src/fleet_analysis/package.xml").read_text(encoding="utf-8")


def test_odometry_view_of_a_vessel_state() -> None:
    """nav_msgs/Odometry (REP 105): pose in world with the yaw quaternion, twist in the body frame, exact."""
    import math

    import pytest

    pytest.importorskip("rclpy", reason="needs the ROS 2 venv")
    from fleet_ros.visualization import odometry_msg

    eta, v = (1.25, -3.5, 0.7), (0.4, -0.05, 0.125)
    msg = odometry_msg(7 * 10_000_000, eta, v, "vessel_2/base_link")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (0, 70_000_000)
    assert msg.header.frame_id == "world" and msg.child_frame_id == "vessel_2/base_link"
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    assert (p.x, p.y, p.z) == (1.25, -3.5, 0.0)
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, math.sin(0.35), math.cos(0.35))
    assert 2 * math.atan2(q.z, q.w) == pytest.approx(0.7, abs=1e-15)
    t = msg.twist.twist
    assert (t.linear.x, t.linear.y, t.angular.z) == v and (t.linear.z, t.angular.x, t.angular.y) == (0.0, 0.0, 0.0)
