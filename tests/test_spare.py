"""A spare's warm-up (fleet_ros.spare.warm_up) takes ahead all that building its node computes once and caches.

A spare (run.py --respawn) builds its node only at the kill, under the node's name; everything else of the
build must be done while it waits. Each case runs in a fresh interpreter (the caches are per process): it
builds a free-running controller and quantizer of the paper example in vessel_1's namespace, recording into a
part as in a run, with and without the warm-up first, and counts the misses of the caches the build goes
through (message definitions, QoS strings, message templates). With the warm-up the build misses none (a node
that starts publishing a new type, frame or profile shows here); without, it misses some (the count can fail).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy", reason="needs the ROS 2 venv: scripts/bootstrap.sh && . scripts/env.sh")

from ros_harness import PAPER_SCENARIO  # noqa: E402

BUILD = r"""
import json, sys
import rclpy
from fleet_bag.qos import _qos_yaml
from fleet_bag.typesupport import message_definition
from fleet_ros import wire
from fleet_ros.recording import close_part, open_part
from fleet_ros.spare import warm_up
from quantizer_node.node import QuantizerNode
from vessel_controller.node import VesselControllerNode

caches = {"message_definition": message_definition, "qos_yaml": _qos_yaml, "layout_wire": wire.layout_wire,
          "named_wire": wire.named_wire}
warm, run_dir = sys.argv[1] == "warm", sys.argv[2]
rclpy.init(args=[])
if warm:
    warm_up("/vessel_1")
before = {k: c.cache_info().misses for k, c in caches.items()}
open_part()
nodes = [cls(namespace="/vessel_1", cli_args=["--ros-args", "--params-file", f"{run_dir}/params/vessel_1.{name}.yaml"])
         for cls, name in ((VesselControllerNode, "controller"), (QuantizerNode, "quantizer"))]
after = {k: c.cache_info().misses for k, c in caches.items()}
for n in nodes:
    n.destroy_node()
close_part()
rclpy.shutdown()
print(json.dumps({k: after[k] - before[k] for k in caches}))
"""


def _build_misses(tmp_path: Path, domain: int, *, warm: bool) -> dict[str, int]:
    from fleet_bringup.rundir import prepare_run
    from fleet_core.scenario import load_scenario
    from fleet_ros.recording import PART_ENV

    plan = prepare_run(load_scenario(PAPER_SCENARIO), tmp_path / "run", mode="free")
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               **{PART_ENV: str(tmp_path / "part")})
    out = subprocess.run([sys.executable, "-c", BUILD, "warm" if warm else "cold", str(plan.run_dir)], env=env,
                         capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def test_after_the_warm_up_building_the_node_misses_no_cache(tmp_path: Path, ros_domain: int) -> None:
    misses = _build_misses(tmp_path, ros_domain, warm=True)
    assert misses == {"message_definition": 0, "qos_yaml": 0, "layout_wire": 0, "named_wire": 0}, misses


def test_without_the_warm_up_building_the_node_fills_the_caches(tmp_path: Path, ros_domain: int) -> None:
    misses = _build_misses(tmp_path, ros_domain, warm=False)
    assert all(n > 0 for n in misses.values()), misses
