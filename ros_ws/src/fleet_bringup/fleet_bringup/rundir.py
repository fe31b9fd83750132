"""The run directory: everything a run needs to be started, restarted by hand or relaunched.

ROS-free: it only writes files. Layout::

    <run>/scenario.yaml        the validated scenario (as parsed)
    <run>/graph.yaml           A, b, follower names, derived topology
    <run>/params/<ns>.<node>.yaml   one parameter file per node (``<fqn>: ros__parameters:``)
    <run>/nodes.yaml           every node: package, executable, namespace, name, params file
    <run>/logs/<process>.log   one log per process (written by the supervisor)
    <run>/bag/                 the rosbag2 recording (metadata.yaml + bag_0.mcap)

``nodes.yaml`` is what the launch file reads on a full ROS install, so
``ros2 launch fleet_bringup fleet.launch.py run_dir:=<run>`` starts the same
graph as ``scripts/run.py``.
"""

from __future__ import annotations

import subprocess
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import yaml

from fleet_core import __version__
from fleet_core.layouts import SAMPLE_LEAVES
from fleet_core.communication import KINDS, free_running_policy
from fleet_core.params import (communication_parameters, controller_parameters, leader_parameters, plant_parameters,
                               quantizer_parameters)
from fleet_core.scenario import Scenario
from fleet_core.timing import DRAIN, RUN_MODES, graph_levels
from fleet_ros.topics import (
    ADAPTER_NODE, CONTROLLER_NODE, FLEET_CLOCK_NODE, LEADER_NODE, LOCKSTEP_NODE, OUTSIDE_PLANT, PLANT_NODE,
    QUANTIZER_NODE, RECORDER_NODE, STEP_DEPTH, SWEEP_DEPTH, Topology, topology_of,
)

from fleet_ros.edges import run_edges

from .fastdds import SAME_HOST_PROFILE, write_profile
from .outside_plant import OUTSIDE_PLANT_MODE, OutsidePlantError, plant_command


#: How a run records its bag (RunPlan.recording).
RECORDINGS = ("subscriber", "parts")


@dataclass(frozen=True)
class NodeEntry:
    """One node of the run."""

    package: str
    executable: str
    namespace: str
    name: str
    params_file: str
    group: str  # the vessel it belongs to, or its own name for singletons
    #: an outside plant (docs/plant_contract.md): its command line ('--ros-args -r __ns:=...' follows it) and
    #: working directory (where the run was started); a fleet node has none (None, '')
    command: list[str] | None = None
    cwd: str = ""

    @property
    def fqn(self) -> str:
        return f"{self.namespace.rstrip('/')}/{self.name}"


@dataclass(frozen=True)
class RunPlan:
    run_dir: Path
    scenario: Scenario
    steps: int
    topology: Topology
    nodes: tuple[NodeEntry, ...]
    #: the node the supervisor hosts: the step master (lockstep) or the fleet clock (free mode);
    #: nodes.yaml keeps it under ``lockstep`` (the launch file reads that key)
    clock_node: NodeEntry
    bag_dir: Path | None
    alpha_sweeps: int
    mode: str = "lockstep"
    #: how the bag is recorded: "subscriber" (the recorder node subscribes to every topic) or "parts" (every
    #: process records what it publishes, merged after the run: fleet_ros.recording, fleet_bringup.parts)
    recording: str = "subscriber"

    @property
    def recorder_runs(self) -> bool:
        """Does the recorder node run? (Recording, and by subscription; its params file exists either way.)"""
        return self.bag_dir is not None and self.recording == "subscriber"

    def expected_counts(self, completed_steps: int) -> dict[str, int]:
        """Messages each per-step topic must hold after ``completed_steps`` steps (none in free mode)."""
        k = completed_steps
        out: dict[str, int] = {}
        for name in self.topology.per_step_topics():
            # samples (state, q) at t_0 come before step 0, t_(k+1) at the end of step k
            out[name] = k + 1 if name.rsplit("/", 1)[-1] in SAMPLE_LEAVES else k
        if self.topology.cyclic:
            for ns in self.topology.followers:
                out[f"/{ns}/alpha_sweep"] = k * (self.alpha_sweeps - 1)
                out[f"/{ns}/alpha_dot_sweep"] = k * (self.alpha_sweeps - 1)
        return out


def software_version() -> str:
    """fleet_core version plus the git commit of the checkout, when there is one."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
            cwd=Path(__file__).resolve().parent,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return f"{__version__}+{commit}" if commit else __version__


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    """Dotted parameter names as nested YAML mappings (how ROS parameter files nest)."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return out


def _write_params(path: Path, fqn: str, params: dict[str, Any]) -> None:
    doc = {fqn: {"ros__parameters": _nest(params)}}
    path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None), encoding="utf-8")


class Guard(Protocol):
    """A node of the run's own beside the fleet (graph monitor, live view): its entry and parameters,
    from the plan's topology; prepare_run writes it with the plan."""

    def node(self, topology: Topology) -> tuple[NodeEntry, dict[str, Any]]: ...


def _nonempty(values: list[str]) -> list[str]:
    """A ROS string-array parameter cannot be empty in a parameter file: [''] stands for none."""
    return values or [""]


def prepare_run(
    scenario: Scenario, run_dir: Path, *, steps: int | None = None, rate: float = 0.0, record: bool = True,
    visualization_period: int = 0, step_timeout: float = 30.0, recorder_window: int = 50, mode: str = "lockstep",
    recording: str = "subscriber", plant_commands: Mapping[str, list[str]] | None = None,
    guards: Sequence[Guard] = (),
) -> RunPlan:
    """Write the run directory of ``scenario`` and return the plan.

    ``run_dir`` is made absolute: node processes run with the run directory as
    their working directory, and parameter files are named by absolute paths.
    ``mode`` is ``lockstep`` (sim time, the step handshake) or ``free`` (every
    node on its own clock; the settings are ``scenario.free_running``).
    ``plant_commands``: the outside plants' command lines by follower, as
    outside_plant.resolve_outside_plants resolved them (None: resolved here);
    ``guards``: the run's own nodes (graph monitor, live view), written with it.
    """
    if mode not in RUN_MODES:
        raise ValueError(f"mode: expected one of {RUN_MODES}, got {mode!r}")
    if recording not in RECORDINGS:
        raise ValueError(f"recording: expected one of {RECORDINGS}, got {recording!r}")
    outside = {f.name: f.outside_plant for f in scenario.followers if f.outside_plant is not None}
    if outside and mode != OUTSIDE_PLANT_MODE:  # the run command refuses it before (outside_plant.resolve_outside_plants)
        raise OutsidePlantError(f"{next(iter(outside.values())).path}: an outside plant runs only in the "
                                "free-running mode")
    subscribed = record and recording == "subscriber"
    free = mode == "free"
    run_dir = Path(run_dir).resolve()
    run_dir.mkdir(parents=True, exist_ok=False)
    (run_dir / "params").mkdir()
    (run_dir / "logs").mkdir()
    write_profile(run_dir, SAME_HOST_PROFILE)  # --hosts replaces it with the lossy-link one
    K = scenario.steps if steps is None else int(steps)
    names = [f.name for f in scenario.followers]
    g = scenario.graph
    neighbours = [[names[k] for k, _ in g.in_neighbours(i)] for i in range(g.N)]
    cyclic = not g.is_acyclic
    sweeps = g.jacobi_sweeps() if cyclic else 1
    # the recorder's lag must stay inside every publisher's history depth
    recorder_window = max(1, min(recorder_window, STEP_DEPTH // 2 - 2, SWEEP_DEPTH // (2 * sweeps) - 2))
    # one policy for every node (free-running: with the --publish / --heartbeat overrides of the q rules)
    policy = free_running_policy(scenario.communication, scenario.free_running.publish,
                                 scenario.free_running.heartbeat_period) if free else scenario.communication
    topo = topology_of(names, neighbours, [bool(b > 0) for b in g.b], cyclic=cyclic,
                       visualization=visualization_period > 0, mode=mode, derived=scenario.publish_derived,
                       outside_plants=list(outside), local_q=free and policy.own_q == "current")
    (run_dir / "scenario.yaml").write_text(scenario.to_yaml(), encoding="utf-8")
    graph_doc = {
        "followers": names, "adjacency": g.A.tolist(), "leader_weights": g.b.tolist(),
        "in_neighbours": dict(zip(names, neighbours)), "acyclic": not cyclic, "alpha_sweeps": sweeps,
        "topological_order": [names[i] for i in (g.topological_order() or [])],
        "mode": mode,
    }
    (run_dir / "graph.yaml").write_text(yaml.safe_dump(graph_doc, sort_keys=False), encoding="utf-8")
    version = software_version()
    (run_dir / "version.txt").write_text(version + "\n", encoding="utf-8")

    common = {"use_sim_time": not free}
    nodes: list[NodeEntry] = []
    fr = scenario.free_running
    T = scenario.control_period
    comm = communication_parameters(policy)
    levels = graph_levels([[k for k, _ in g.in_neighbours(i)] for i in range(g.N)], g.topological_order())

    def timing(node: str | None, level: int = 0) -> dict[str, Any]:
        """The timing.* parameters of a node (node: its clock's name in free_running.clocks)."""
        if not free:
            return {}
        out: dict[str, Any] = {"timing.mode": "free", "timing.duration": K * T, "timing.nice": fr.nice}
        if node is not None:
            clock = fr.clock_of(node, T, level)
            out.update({"timing.period": clock.period_ns / 1e9, "timing.phase": clock.phase_ns / 1e9})
            if node.endswith("/controller"):
                out["timing.deadline"] = fr.deadline_of(clock.period_ns / 1e9, level) / 1e9
        return out

    def add(package: str, exe: str, ns: str, name: str, group: str, params: dict[str, Any]) -> NodeEntry:
        fqn = f"{ns.rstrip('/')}/{name}"
        fname = f"{ns.strip('/') or 'root'}.{name}.yaml"
        _write_params(run_dir / "params" / fname, fqn, {**common, **params})
        entry = NodeEntry(package, exe, ns, name, str(Path("params") / fname), group)
        return entry

    nodes.append(add("leader_node", "leader_node", "/leader", LEADER_NODE, "leader",
                     {**leader_parameters(scenario), "visualization_period": visualization_period, **comm,
                      **timing("leader")}))
    for i, ns in enumerate(names):
        spec = outside.get(ns)
        if spec is None:
            nodes.append(add("vessel_sim", "vessel_sim", f"/{ns}", PLANT_NODE, ns,
                             {**plant_parameters(scenario, i), "visualization_period": visualization_period,
                              **timing(f"{ns}/{PLANT_NODE}"), **({"tau_timeout": fr.tau_timeout} if free else {})}))
        else:  # the outside program, in the follower's namespace, and the adapter of its odometry
            command = plant_commands[ns] if plant_commands is not None else plant_command(spec)
            nodes.append(NodeEntry(spec.package, spec.executable or OUTSIDE_PLANT, f"/{ns}", OUTSIDE_PLANT,
                                   params_file="", group=ns, command=command, cwd=str(Path.cwd())))
            nodes.append(add("vessel_sim", ADAPTER_NODE, f"/{ns}", ADAPTER_NODE, ns,
                             {"control_period": scenario.control_period, "odom_topic": spec.odom_topic,
                              "stamps": spec.stamps, "frame_id": spec.frame_id,
                              "child_frame_id": spec.child_frame_id, "publish_derived": scenario.publish_derived,
                              **timing(None)}))
        qparams = {**quantizer_parameters(scenario, i), **comm}
        if free:
            qparams.update(timing(None))
        nodes.append(add("quantizer_node", "quantizer_node", f"/{ns}", QUANTIZER_NODE, ns, qparams))
        cparams = {**controller_parameters(scenario, i), "steps": K, **comm}
        if free:
            cparams.update({"max_input_age": fr.max_input_age, **timing(f"{ns}/{CONTROLLER_NODE}", levels[i])})
        nodes.append(add("vessel_controller", "vessel_controller", f"/{ns}", CONTROLLER_NODE, ns, cparams))
    bag_dir = None
    if record:
        bag_dir = run_dir / "bag"
        topics = topo.topics()
        metadata = [f"scenario={scenario.name}", f"software_version={version}",
                    f"graph={yaml.safe_dump(graph_doc, default_flow_style=True).strip()}",
                    f"steps={K}", f"control_period={scenario.control_period!r}", f"mode={mode}"]
        ready = ([t for t, _ in topics if t.rsplit("/", 1)[-1] in SAMPLE_LEAVES + ("p0", "p0_dot")]
                 if free else [])
        nodes.append(add("fleet_runtime", "recorder", "/", RECORDER_NODE, "recorder", {
            "control_period": scenario.control_period,
            "output": str(bag_dir.resolve()),
            "topics": [t for t, _ in topics], "types": [ty for _, ty in topics],
            "steps": K,
            "progress_every": max(1, min(10, recorder_window // 2)),
            "per_step_topics": _nonempty(topo.per_step_topics()),
            "result_topics": _nonempty([t for t in topo.per_step_topics() if t.rsplit("/", 1)[-1] in SAMPLE_LEAVES]),
            "metadata": metadata,
            "attachments": [str((run_dir / "scenario.yaml").resolve()), str((run_dir / "graph.yaml").resolve())],
            "ready_topics": _nonempty(ready),
            # free-running under reliability best_effort: the recorder reads the event topics best effort
            "best_effort_topics": _nonempty([t for t, _ in topics if t.rsplit("/", 1)[-1] in KINDS]
                                            if free and policy.reliability == "best_effort" else []),
        }))
    if free:
        clock_node = add("fleet_runtime", "fleet_clock", "/", FLEET_CLOCK_NODE, "fleet_clock", {
            "use_sim_time": False, "control_period": scenario.control_period, "duration": K * T,
            "controllers": [f"/{ns}/{CONTROLLER_NODE}" for ns in names],
            "recorder": f"/{RECORDER_NODE}" if subscribed else "", "start_lead": fr.start_lead,
            # every edge of the graph, matched both ways before the start (fleet_ros.edges): every node counts
            # fleet time from /fleet/start; the recorder records /fleet/start and /fleet/stop
            "edges": _nonempty([str(e) for e in run_edges(
                topo, recorded=[t for t, _ in topo.topics()] if subscribed else [],
                timed=[n.fqn for n in nodes if (subscribed or n.name != RECORDER_NODE) and n.command is None],
                odom_topics={ns: spec.odom_topic if spec.odom_topic.startswith("/") else f"/{ns}/{spec.odom_topic}"
                             for ns, spec in outside.items()})]),
            "connect_timeout": fr.connect_timeout,
            DRAIN.name: max(float(DRAIN.default or 0.0), 2 * fr.controller_offset * T),
        })
    else:
        clock_node = add("fleet_runtime", "lockstep", "/", LOCKSTEP_NODE, "lockstep", {
            "use_sim_time": False, "control_period": scenario.control_period, "steps": K, "followers": names,
            "rate": float(rate), "record": subscribed, "recorder_window": recorder_window,
            "step_timeout": float(step_timeout),
        })
    for guard in guards:  # after the clock node: the fleet clock does not time the run's guards
        entry, params = guard.node(topo)
        _write_params(run_dir / entry.params_file, entry.fqn, params)
        nodes.append(entry)
    doc = {"run": {"scenario": scenario.name, "steps": K, "software_version": version, "mode": mode,
                   "recording": recording if record else "none", **({"nice": fr.nice} if free else {})},
           "nodes": [asdict(n) for n in nodes], "lockstep": asdict(clock_node)}
    (run_dir / "nodes.yaml").write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return RunPlan(run_dir, scenario, K, topo, tuple(nodes), clock_node, bag_dir, sweeps, mode, recording)
