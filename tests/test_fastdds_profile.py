"""The run's Fast DDS profile: written by prepare_run, handed to every process, parsed by Fast DDS.

A profile Fast DDS cannot parse is only logged (XMLPARSER Error) and the run
goes on with the defaults, so the test loads each profile in a fresh process
and fails on any XMLPARSER message; a deliberately broken profile shows the
check does catch one.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

from fleet_bringup.fastdds import (  # noqa: E402
    BEST_EFFORT_LINK_PROFILE, LOSSY_LINK_PROFILE, PROFILE_ENV, PROFILE_NAME, SAME_HOST_PROFILE, link_profile,
    use_profile, user_profile, write_profile,
)

pytest.importorskip("rclpy", reason="needs the ROS 2 venv: scripts/bootstrap.sh && . scripts/env.sh")

from ros_harness import claim_domain  # noqa: E402

LOAD = r"""
import rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("profile_probe")
node.create_publisher(String, "probe", 10)
node.create_subscription(String, "probe", lambda m: None, 10)
node.destroy_node()
rclpy.shutdown()
print("loaded")
"""


def parse_errors(profile: Path, domain: int) -> str:
    """Fast DDS's XMLPARSER messages when a process creates a node with ``profile``."""
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
           **{k: str(profile) for k in PROFILE_ENV}}
    out = subprocess.run([sys.executable, "-c", LOAD], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "loaded" in out.stdout, out.stderr
    return "\n".join(line for line in (out.stdout + out.stderr).splitlines() if "XMLPARSER" in line)


def test_both_profiles_parse_and_a_broken_one_is_caught(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    for name, text in (("same_host", SAME_HOST_PROFILE), ("lossy", LOSSY_LINK_PROFILE),
                       ("best_effort", BEST_EFFORT_LINK_PROFILE)):
        (tmp_path / name).mkdir()
        assert parse_errors(write_profile(tmp_path / name, text), domain) == "", name
    (tmp_path / "broken").mkdir()
    broken = SAME_HOST_PROFILE.replace("disable_heartbeat_piggyback>", "disable_heartbeat_piggy>")
    assert "disable_heartbeat_piggy" in parse_errors(write_profile(tmp_path / "broken", broken), domain)


def test_the_slow_repairs_only_where_the_data_is_best_effort() -> None:
    """Free-running with best-effort data (lean): heartbeats every 200 ms, announcements every 15 s; reliable
    data or lockstep: 20 ms and 5 s."""
    assert link_profile("free", "best_effort") == BEST_EFFORT_LINK_PROFILE
    assert "<nanosec>200000000</nanosec></heartbeatPeriod>" in BEST_EFFORT_LINK_PROFILE
    for mode, reliability in (("free", "reliable"), ("lockstep", "best_effort"), ("lockstep", "reliable")):
        assert link_profile(mode, reliability) == LOSSY_LINK_PROFILE, (mode, reliability)
    assert "<nanosec>20000000</nanosec></heartbeatPeriod>" in LOSSY_LINK_PROFILE
    assert "<leaseAnnouncement><sec>15</sec>" in BEST_EFFORT_LINK_PROFILE and "<count>10</count>" in (
        BEST_EFFORT_LINK_PROFILE)
    assert "<leaseAnnouncement><sec>5</sec>" in LOSSY_LINK_PROFILE and "initialAnnouncements" not in LOSSY_LINK_PROFILE


def test_every_run_gets_the_same_host_profile_unless_the_user_names_one(tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from fleet_core.scenario import load_scenario
    from fleet_bringup.rundir import prepare_run
    from fleet_bringup.supervisor import Supervisor

    plan = prepare_run(load_scenario(ROOT / "scenarios" / "paper_example.yaml"), tmp_path / "run", steps=5)
    profile = plan.run_dir / PROFILE_NAME
    assert profile.read_text() == SAME_HOST_PROFILE
    sup = Supervisor(plan, env={"PATH": "/usr/bin"})
    assert [sup.env[k] for k in PROFILE_ENV] == [str(profile)] * 2
    mine = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/my_profile.xml"}
    assert user_profile(mine) == "/etc/my_profile.xml"
    sup = Supervisor(plan, env=dict(mine))
    assert sup.env["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/etc/my_profile.xml"
    assert "FASTDDS_DEFAULT_PROFILES_FILE" not in sup.env
    # a run directory without a profile (prepared by an older version) changes nothing
    profile.unlink()
    env: dict[str, str] = {}
    use_profile(env, plan.run_dir)
    assert env == {}
