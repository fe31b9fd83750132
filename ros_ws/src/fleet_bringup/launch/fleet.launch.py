"""Start a run on a full ROS 2 install: from a scenario, or a prepared run directory.

    ros2 launch fleet_bringup fleet.launch.py scenario:=scenarios/paper_example.yaml steps:=50
    ros2 launch fleet_bringup fleet.launch.py scenario:=scenarios/paper_example.yaml mode:=free group:=vessel
    python3 scripts/run.py scenarios/paper_example.yaml --prepare-only --run-dir /tmp/run1
    ros2 launch fleet_bringup fleet.launch.py run_dir:=/tmp/run1

With ``scenario:=`` the launch first prepares the run directory exactly as
the ``run`` command does before it supervises (fleet_bringup.launch_plan:
its one prepare step, fleet_bringup.bringup: the same scenario checks,
overrides, pre-flight, parameter files, nodes.yaml, graph monitor and Fast DDS
profile); with only ``run_dir:=`` it starts the run
directory prepared there (``run --prepare-only``); with ``run_dir:=`` and
``host:=NAME`` (a run prepared with ``run --prepare-only --hosts FILE``) it
starts that host's share, as ``run --host NAME --run-dir DIR`` does
(docs/running.md, the same run across real machines). Otherwise it then starts
every node of ``<run_dir>/nodes.yaml`` and the lockstep node (the fleet clock
in free mode) with its generated parameter file: the same graph, topics and
parameters as ``run`` starts itself. ``group:=vessel|all`` puts the nodes of a
vessel, or all nodes, into one ``fleet_runtime container`` process, grouped
as ``run --group`` groups them. When the lockstep node exits (all steps done
and, if recording, the recorder holds them all) the launch shuts down, which
stops every node and closes the bag (``<run_dir>/bag``; check it with
``scripts/check.py <run_dir>``). Every node gets the run's Fast DDS profile
(``<run_dir>/fastdds_profile.xml``, see README "Throughput") unless
FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_DEFAULT_PROFILES_FILE names one.
The domain and discovery range are the environment's (ROS_DOMAIN_ID,
ROS_AUTOMATIC_DISCOVERY_RANGE). Bad arguments are refused before anything
is written or started, with an error naming the argument. Emulated hosts,
faults and respawns, and the offline check after the run, are the ``run``
command's (a scenario with faults is refused here).

The launch arguments are run's options of the same name (``-`` as ``_``),
one table in fleet_bringup.launch_plan.ARGUMENTS (``ros2 launch
fleet_bringup fleet.launch.py -s`` lists them with their defaults and
descriptions). All but scenario, run_dir and group shape a new run directory
and are refused with only run_dir:= (a prepared directory keeps its own).

Needs a full ROS 2 install and a colcon build (launch_ros looks executables
up in ``<prefix>/lib/<package>``).
"""

import os
import sys

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from fleet_bringup.launch_plan import ARGUMENTS, HostLaunch, launch_plan


def _nodes(context, *args, **kwargs):
    plan = launch_plan({k: LaunchConfiguration(k).perform(context) for k in ARGUMENTS}, os.environ)
    run_dir = plan.run_dir
    if isinstance(plan, HostLaunch):  # one host's share: the run command's own per-host process
        share = Node(package="fleet_bringup", executable="run", arguments=plan.arguments, output="screen")
        return [share, RegisterEventHandler(OnProcessExit(
            target_action=share, on_exit=[EmitEvent(event=Shutdown(reason="host share finished"))]))]
    print(f"run directory: {run_dir}", file=sys.stderr)
    actions = []
    for proc in plan.processes:
        params = [str(run_dir / n.params_file) for n in proc.nodes]
        if proc.container:
            arguments = []
            for n in proc.nodes:
                arguments += ["--node", f"{n.executable}@{n.fqn}"]
            actions.append(Node(package="fleet_runtime", executable="container", arguments=arguments,
                                parameters=params, output="screen", additional_env=plan.env))
        else:
            (n,) = proc.nodes
            actions.append(Node(package=n.package, executable=n.executable, namespace=n.namespace, name=n.name,
                                parameters=params, output="screen", additional_env=plan.env))
    n = plan.lockstep
    lockstep = Node(package=n.package, executable=n.executable, namespace=n.namespace, name=n.name,
                    parameters=[str(run_dir / n.params_file)], output="screen", additional_env=plan.env)
    actions.append(lockstep)
    actions.append(RegisterEventHandler(OnProcessExit(
        target_action=lockstep, on_exit=[EmitEvent(event=Shutdown(reason="lockstep finished"))])))
    return actions


def generate_launch_description():
    return LaunchDescription([
        *(DeclareLaunchArgument(k, default_value=a.default, description=a.description)
          for k, a in ARGUMENTS.items()),
        OpaqueFunction(function=_nodes),
    ])
