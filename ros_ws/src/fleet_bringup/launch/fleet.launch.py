"""Start a prepared run on a full ROS 2 install.

    python3 scripts/run.py scenarios/paper_example.yaml --prepare-only --run-dir /tmp/run1
    ros2 launch fleet_bringup fleet.launch.py run_dir:=/tmp/run1

Reads ``<run_dir>/nodes.yaml`` (written by ``scripts/run.py``) and starts every
node, and the lockstep node, with its generated parameter file: the same
graph, topics and parameters as ``scripts/run.py`` starts itself. When the
lockstep node exits (all steps done and, if recording, the recorder holds
them all) the launch shuts down, which stops every node and closes the bag.
Every node gets the run's Fast DDS profile (``<run_dir>/fastdds_profile.xml``,
see README "Throughput") unless FASTRTPS_DEFAULT_PROFILES_FILE names one.
Needs a full ROS 2 install and a colcon build (launch_ros looks executables
up in ``<prefix>/lib/<package>``).
"""

import os
from pathlib import Path

import yaml
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context, *args, **kwargs):
    run_dir = Path(LaunchConfiguration("run_dir").perform(context)).resolve()
    doc = yaml.safe_load((run_dir / "nodes.yaml").read_text())
    profile = run_dir / "fastdds_profile.xml"
    env = {}
    if profile.is_file() and not (os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE")
                                  or os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE")):
        env = {"FASTRTPS_DEFAULT_PROFILES_FILE": str(profile), "FASTDDS_DEFAULT_PROFILES_FILE": str(profile)}
    actions = []
    for entry in [*doc["nodes"], doc["lockstep"]]:
        actions.append(Node(
            package=entry["package"], executable=entry["executable"],
            namespace=entry["namespace"], name=entry["name"],
            parameters=[str(run_dir / entry["params_file"])], output="screen", additional_env=env,
        ))
    lockstep = actions[-1]
    actions.append(RegisterEventHandler(OnProcessExit(
        target_action=lockstep, on_exit=[EmitEvent(event=Shutdown(reason="lockstep finished"))])))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("run_dir", description="run directory prepared by scripts/run.py --prepare-only"),
        OpaqueFunction(function=_nodes),
    ])
