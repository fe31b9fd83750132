"""The launch file starts exactly the nodes the run command would, with their parameter files.

launch and launch_ros are not installable here, so this test stands in minimal
fakes for the few classes the launch file uses and checks what it builds: from
a prepared run directory (run_dir:=) and from a scenario (scenario:=, for each
mode and group), and that bad arguments are refused naming the argument.
"""

from __future__ import annotations

import importlib.util
import signal
import sys
import types
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "ros_ws" / "src" / "fleet_bringup" / "launch" / "fleet.launch.py"
SCENARIO = ROOT / "scenarios" / "paper_example.yaml"
PROFILE_ENV = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


class _Recorder:
    def __init__(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        self.args, self.kwargs = args, kwargs


def _fake_launch_modules() -> dict[str, types.ModuleType]:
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

        def perform(self, context: dict[str, str]) -> str:
            return context[self.name]  # a KeyError for an undeclared argument, as launch would fail

    subs.LaunchConfiguration = LaunchConfiguration  # type: ignore[attr-defined]
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = _Recorder  # type: ignore[attr-defined]
    return {"launch": launch, "launch.actions": actions, "launch.substitutions": subs,
            "launch.event_handlers": handlers, "launch.events": events,
            "launch_ros": launch_ros, "launch_ros.actions": ros_actions}


@pytest.fixture
def launch_file(monkeypatch):  # type: ignore[no-untyped-def]
    """launch(**arguments): the actions the launch file builds (the declared defaults fill the rest)."""
    for k in PROFILE_ENV:
        monkeypatch.delenv(k, raising=False)
    for name, mod in _fake_launch_modules().items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location("fleet_launch", LAUNCH)
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    desc = module.generate_launch_description()
    *declared, opaque = desc.args[0]
    defaults = {d.args[0]: d.kwargs["default_value"] for d in declared}

    def launch(**arguments: str) -> list[_Recorder]:
        assert set(arguments) <= set(defaults), "an undeclared launch argument"
        return opaque.kwargs["function"](context={**defaults, **arguments})  # type: ignore[no-any-return]

    return launch


def _check_shutdown(built: list[_Recorder]) -> list[_Recorder]:
    """The processes; the last action shuts the launch down when the lockstep node (last process) exits."""
    procs = [a for a in built if type(a).__name__ == "_Recorder"]
    handler = built[-1]
    assert type(handler).__name__ == "RegisterEventHandler"
    on_exit = handler.args[0]
    assert on_exit.kwargs["target_action"] is procs[-1]
    assert type(on_exit.kwargs["on_exit"][0].kwargs["event"]).__name__ == "Shutdown"
    return procs


def test_launch_file_builds_every_node_from_nodes_yaml(tmp_path: Path, launch_file) -> None:  # type: ignore[no-untyped-def]
    from fleet_core.scenario import load_scenario
    from fleet_bringup.rundir import prepare_run

    plan = prepare_run(load_scenario(SCENARIO), tmp_path / "run", steps=10)
    nodes = _check_shutdown(launch_file(run_dir=str(plan.run_dir)))
    doc = yaml.safe_load((plan.run_dir / "nodes.yaml").read_text())
    expected = [*doc["nodes"], doc["lockstep"]]
    assert [(n.kwargs["namespace"], n.kwargs["name"]) for n in nodes] == \
        [(e["namespace"], e["name"]) for e in expected]
    profile = str(plan.run_dir / "fastdds_profile.xml")
    for node, entry in zip(nodes, expected):
        assert node.kwargs["additional_env"] == {k: profile for k in PROFILE_ENV}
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


def _run_cli_prepare(run_dir: Path, *options: str) -> None:
    """run --prepare-only (restoring the signal handlers its main installs)."""
    from fleet_bringup.run_cli import main

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        assert main([str(SCENARIO), "--run-dir", str(run_dir), "--prepare-only", *options]) == 0
    finally:
        for s, h in saved.items():
            signal.signal(s, h)


def _tree(run_dir: Path) -> dict[str, str]:
    """Every file of a prepared run directory, with the directory's own path taken out."""
    return {str(p.relative_to(run_dir)): p.read_text().replace(str(run_dir), "<run>")
            for p in sorted(run_dir.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("mode", ["lockstep", "free"])
@pytest.mark.parametrize("group", ["node", "vessel", "all"])
def test_scenario_launch_prepares_what_run_prepares(tmp_path: Path, launch_file, mode: str,  # type: ignore[no-untyped-def]
                                                    group: str) -> None:
    from fleet_bringup.fastdds import use_profile
    from fleet_bringup.processes import plan_children
    from fleet_bringup.launch_plan import _prepared, processes

    options = ["--mode", mode, "--group", group, "--steps", "10"] + (["--rate", "2"] if mode == "lockstep" else [])
    _run_cli_prepare(tmp_path / "cli", *options)
    built = launch_file(scenario=str(SCENARIO), run_dir=str(tmp_path / "launch"), mode=mode, group=group,
                        steps="10", **({"rate": "2"} if mode == "lockstep" else {}))
    procs = _check_shutdown(built)
    # the same run directory: scenario, graph, nodes.yaml, every parameter file, the Fast DDS profile
    assert _tree(tmp_path / "launch") == _tree(tmp_path / "cli")
    run_dir = (tmp_path / "launch").resolve()
    env: dict[str, str] = {}
    use_profile(env, run_dir)
    assert env and all(p.kwargs["additional_env"] == env for p in procs)
    # the same processes as the supervisor starts, the lockstep node last (the supervisor hosts it itself)
    nodes, lockstep = _prepared(run_dir)
    children = [c.nodes for c in plan_children(types.SimpleNamespace(run_dir=run_dir, nodes=nodes, recorder_runs=True), group)]
    assert len(procs) == len(children) + 1
    for proc, child, grouped in zip(procs, children, processes(run_dir, nodes, group)):
        assert grouped.nodes == child
        assert proc.kwargs["parameters"] == [str(run_dir / n.params_file) for n in child]
        if grouped.container:
            assert (proc.kwargs["package"], proc.kwargs["executable"]) == ("fleet_runtime", "container")
            assert "name" not in proc.kwargs and "namespace" not in proc.kwargs  # no remap of every node
            assert proc.kwargs["arguments"] == [a for n in child for a in ("--node", f"{n.executable}@{n.fqn}")]
        else:
            (n,) = child
            assert {k: proc.kwargs[k] for k in ("package", "executable", "namespace", "name")} == \
                {"package": n.package, "executable": n.executable, "namespace": n.namespace, "name": n.name}
    assert group != "node" or len(children) == len(nodes)
    assert group != "all" or len(children) == 1
    last = procs[-1].kwargs
    assert (last["executable"], last["name"]) == (lockstep.executable, lockstep.name)
    assert lockstep.executable == ("lockstep" if mode == "lockstep" else "fleet_clock")
    assert last["parameters"] == [str(run_dir / lockstep.params_file)]


def test_scenario_launch_options(tmp_path: Path, launch_file) -> None:  # type: ignore[no-untyped-def]
    """record, monitor and duration reach the run directory as run's --no-record, --no-monitor, --duration."""
    _run_cli_prepare(tmp_path / "cli", "--no-record", "--no-monitor", "--duration", "2.5")
    launch_file(scenario=str(SCENARIO), run_dir=str(tmp_path / "launch"), record="false", monitor="false",
                duration="2.5")
    assert _tree(tmp_path / "launch") == _tree(tmp_path / "cli")
    assert not any("recorder" in name or "monitor" in name for name in _tree(tmp_path / "launch"))


@pytest.mark.parametrize(("arguments", "named"), [
    ({"scenario": "no_such.yaml"}, "scenario:=no_such.yaml"),
    ({"scenario": str(ROOT / "README.md")}, "scenario:="),
    ({"mode": "fast"}, "mode: expected one of lockstep, free, got 'fast'"),
    ({"group": "fleet"}, "group: expected one of node, vessel, all"),
    ({"steps": "0"}, "steps: must be >= 1, got 0"),
    ({"steps": "ten"}, "steps: expected an integer, got 'ten'"),
    ({"rate": "-1"}, "rate: must lie in [0, 1e6]"),
    ({"record": "maybe"}, "record: expected true or false"),
    ({"publish": "every_step"}, "publish: only with mode:=free"),
    ({"mode": "free", "rate": "1"}, "rate: the free-running mode runs in real time"),
    ({"step_timeout": "0"}, "step_timeout: must lie in"),
    ({"mode": "free", "publish": "often"}, "publish: expected one of on_change, every_step"),
])
def test_bad_arguments_are_refused_naming_them(tmp_path: Path, launch_file, arguments: dict[str, str],  # type: ignore[no-untyped-def]
                                              named: str) -> None:
    from fleet_bringup.launch_plan import LaunchArgumentError

    arguments = {"scenario": str(SCENARIO), **arguments}
    with pytest.raises(LaunchArgumentError) as err:
        launch_file(run_dir=str(tmp_path / "run"), **arguments)
    assert named in str(err.value)
    assert not (tmp_path / "run").exists()  # nothing was written


def test_run_dir_arguments_are_refused_naming_them(tmp_path: Path, launch_file) -> None:  # type: ignore[no-untyped-def]
    from fleet_bringup.launch_plan import LaunchArgumentError

    with pytest.raises(LaunchArgumentError, match=r"give scenario:=<file> .* or run_dir:=<dir>"):
        launch_file()
    (tmp_path / "empty").mkdir()
    with pytest.raises(LaunchArgumentError, match=r"run_dir:=.*empty: holds no nodes.yaml"):
        launch_file(run_dir=str(tmp_path / "empty"))
    with pytest.raises(LaunchArgumentError, match=r"run_dir:=.*empty: exists already"):
        launch_file(scenario=str(SCENARIO), run_dir=str(tmp_path / "empty"))
    _run_cli_prepare(tmp_path / "prepared", "--steps", "10")
    with pytest.raises(LaunchArgumentError, match=r"^steps: only with scenario:="):
        launch_file(run_dir=str(tmp_path / "prepared"), steps="20")
    assert len(_check_shutdown(launch_file(run_dir=str(tmp_path / "prepared"), group="all"))) == 2


def test_a_scenario_with_a_policy_hands_every_node_its_rules(tmp_path: Path, launch_file) -> None:  # type: ignore[no-untyped-def]
    from fleet_core.communication import PRESETS
    from fleet_core.params import communication_from_parameters

    doc = yaml.safe_load(SCENARIO.read_text(encoding="utf-8"))
    doc["communication"] = {"preset": "lean"}
    lean = tmp_path / "lean.yaml"
    lean.write_text(yaml.safe_dump(doc), encoding="utf-8")
    launch_file(run_dir=str(tmp_path / "run"), scenario=str(lean))
    files = {p.name: yaml.safe_load(p.read_text(encoding="utf-8")) for p in (tmp_path / "run" / "params").iterdir()}
    for name in ("leader.leader.yaml", "vessel_1.quantizer.yaml", "vessel_2.controller.yaml"):
        params = _flat(next(iter(files[name].values()))["ros__parameters"])
        assert communication_from_parameters(params) == PRESETS["lean"], name


def _flat(tree: dict, prefix: str = "") -> dict:  # type: ignore[type-arg]
    """A ROS parameter file's nested mapping as dotted names."""
    out: dict = {}  # type: ignore[type-arg]
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def test_communication_and_publish_derived_reach_the_run_directory_as_run_s(tmp_path: Path,  # type: ignore[no-untyped-def]
                                                                              launch_file) -> None:
    _run_cli_prepare(tmp_path / "cli", "--mode", "free", "--communication", "lean", "--no-publish-derived")
    launch_file(scenario=str(SCENARIO), run_dir=str(tmp_path / "launch"), mode="free", communication="lean",
                publish_derived="false")
    assert _tree(tmp_path / "launch") == _tree(tmp_path / "cli")
    assert "preset: lean" in (tmp_path / "launch" / "scenario.yaml").read_text()


def test_one_prepare_step_for_run_and_launch() -> None:
    """The launch's planner prepares through fleet_bringup.bringup, never through the CLI module."""
    import ast

    src = ROOT / "ros_ws" / "src" / "fleet_bringup"
    for path in (src / "fleet_bringup" / "launch_plan.py", LAUNCH):
        imported = {node.module for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
                    if isinstance(node, ast.ImportFrom) and node.module}
        assert not {m for m in imported if m.endswith("run_cli")}, path
    from fleet_bringup import launch_plan

    assert "communication" in launch_plan.ARGUMENTS and "publish_derived" in launch_plan.ARGUMENTS


def test_host_launch_starts_the_host_s_share(tmp_path: Path, launch_file) -> None:  # type: ignore[no-untyped-def]
    """run_dir:= host:= starts run --host NAME --run-dir DIR (a run prepared for a hosts file), shutting down
    when it exits; an unknown host is refused naming it."""
    from fleet_bringup.launch_plan import LaunchArgumentError

    hosts = tmp_path / "hosts.yaml"
    hosts.write_text(yaml.safe_dump({"hosts": {"boat": ["vessel_1", "vessel_2", "vessel_3"], "shore": ["leader"]}}))
    _run_cli_prepare(tmp_path / "run", "--mode", "free", "--hosts", str(hosts), "--domain", "3")
    built = launch_file(run_dir=str(tmp_path / "run"), host="boat")
    share, handler = built
    assert (share.kwargs["package"], share.kwargs["executable"]) == ("fleet_bringup", "run")
    assert share.kwargs["arguments"] == ["--host", "boat", "--run-dir", str((tmp_path / "run").resolve())]
    assert handler.args[0].kwargs["target_action"] is share
    with pytest.raises(LaunchArgumentError, match="'boat_z' is no host of"):
        launch_file(run_dir=str(tmp_path / "run"), host="boat_z")
    with pytest.raises(LaunchArgumentError, match="host: only with run_dir:= alone"):
        launch_file(run_dir=str(tmp_path / "run"), host="boat", steps="3")
