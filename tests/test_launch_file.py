"""The launch file starts exactly the nodes of nodes.yaml with their parameter files.

launch and launch_ros are not installable here, so this test stands in minimal
fakes for the few classes the launch file uses and checks what it builds.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "ros_ws" / "src" / "fleet_bringup" / "launch" / "fleet.launch.py"


class _Recorder:
    def __init__(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        self.args, self.kwargs = args, kwargs


def _fake_launch_modules(run_dir: Path) -> dict[str, types.ModuleType]:
    launch = types.ModuleType("launch")
    launch.LaunchDescription = _Recorder  # type: ignore[attr-defined]
    actions = types.ModuleType("launch.actions")
    for name in ("DeclareLaunchArgument", "OpaqueFunction", "EmitEvent", "RegisterEventHandler"):
        setattr(actions, name, type(name, (_Recorder,), {}))
    handlers = types.ModuleType("launch.event_handlers")
    handlers.OnProcessExit = type("OnProcessExit", (_Recorder,), {})  # type: ignore[attr-defined]
    events = types.ModuleType("launch.events")
    events.Shutdown = type("Shutdown", (_Recorder,), {})  # type: ignore[attr-defined]
    subs = types.ModuleType("launch.substitutions")

    class LaunchConfiguration:
        def __init__(self, name: str) -> None:
            self.name = name

        def perform(self, context: object) -> str:
            return str(run_dir)

    subs.LaunchConfiguration = LaunchConfiguration  # type: ignore[attr-defined]
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = _Recorder  # type: ignore[attr-defined]
    return {"launch": launch, "launch.actions": actions, "launch.substitutions": subs,
            "launch.event_handlers": handlers, "launch.events": events,
            "launch_ros": launch_ros, "launch_ros.actions": ros_actions}


def test_launch_file_builds_every_node_from_nodes_yaml(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from fleet_core.scenario import load_scenario
    from fleet_bringup.rundir import prepare_run

    plan = prepare_run(load_scenario(ROOT / "scenarios" / "paper_example.yaml"), tmp_path / "run", steps=10)
    for k in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        monkeypatch.delenv(k, raising=False)
    for name, mod in _fake_launch_modules(plan.run_dir).items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location("fleet_launch", LAUNCH)
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    desc = module.generate_launch_description()
    opaque = desc.args[0][1]
    built = opaque.kwargs["function"](context=None)
    nodes = [a for a in built if type(a).__name__ == "_Recorder"]
    # the last action shuts the launch down when the lockstep node exits
    handler = built[-1]
    assert type(handler).__name__ == "RegisterEventHandler"
    on_exit = handler.args[0]
    assert on_exit.kwargs["target_action"] is nodes[-1]
    assert type(on_exit.kwargs["on_exit"][0].kwargs["event"]).__name__ == "Shutdown"
    doc = yaml.safe_load((plan.run_dir / "nodes.yaml").read_text())
    expected = [*doc["nodes"], doc["lockstep"]]
    assert [(n.kwargs["namespace"], n.kwargs["name"]) for n in nodes] == \
        [(e["namespace"], e["name"]) for e in expected]
    profile = str(plan.run_dir / "fastdds_profile.xml")
    for node, entry in zip(nodes, expected):
        assert node.kwargs["additional_env"] == {"FASTRTPS_DEFAULT_PROFILES_FILE": profile,
                                                 "FASTDDS_DEFAULT_PROFILES_FILE": profile}
        assert node.kwargs["package"] == entry["package"]
        assert node.kwargs["executable"] == entry["executable"]
        params = Path(node.kwargs["parameters"][0])
        assert params.is_file()
        fqn = f"{entry['namespace'].rstrip('/')}/{entry['name']}"
        assert list(yaml.safe_load(params.read_text())) == [fqn]
    # every executable named there is a console script of its package
    for entry in expected:
        setup = (ROOT / "ros_ws" / "src" / entry["package"] / "setup.py").read_text()
        assert f"'{entry['executable']} = " in setup
