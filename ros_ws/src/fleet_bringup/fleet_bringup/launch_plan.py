"""What the launch file starts: a run directory prepared as the ``run`` command prepares it, or a prepared one.

ROS-free (the launch file turns the result into launch actions). Launch
arguments arrive as strings; :data:`ARGUMENTS` is their one table (name,
default, kind, description: the launch file declares them from it, ``ros2
launch fleet_bringup fleet.launch.py -s`` lists them), :func:`parse_arguments`
turns them into run's options (fleet_bringup.bringup.RunOptions), and
:func:`launch_plan` prepares the run directory through the one prepare step
that ``run`` uses (fleet_bringup.bringup.prepare) and groups the nodes into
processes exactly as the supervisor does. Every refusal is a
:class:`LaunchArgumentError` naming the launch argument.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import yaml

from .bringup import GROUPINGS, BringupError, RunOptions, prepare
from .fastdds import use_profile, user_profile
from .rundir import NodeEntry, RunPlan


@dataclass(frozen=True)
class Argument:
    """One launch argument: run's option of the same name (``_`` for ``-``), a RunOptions field.

    ``kind``: ``path``, ``str``, ``int``, ``float``, ``bool`` (true/false) or ``choice``
    (one of ``choices``); an empty value leaves the setting to the scenario (or run's default).
    """

    default: str
    kind: str
    description: str
    choices: tuple[str, ...] = ()
    #: shapes a new run directory (refused with only run_dir:=, a prepared directory keeps its own)
    shapes_run: bool = True


#: every launch argument, once
ARGUMENTS: dict[str, Argument] = {
    "scenario": Argument("", "path", "scenario YAML file: prepare a run directory from it and start it",
                         shapes_run=False),
    "run_dir": Argument("", "path", "with scenario:=, the run directory to create (default "
                        "runs/<scenario>-<time>, must not exist); alone, a prepared run directory (its nodes.yaml) "
                        "to start", shapes_run=False),
    "mode": Argument("lockstep", "choice", "lockstep (sim time, step barrier) or free (own clocks, publish on "
                     "change)", ("lockstep", "free")),
    "group": Argument("node", "choice", "processes: one per node, one per vessel (vessel) or one for all nodes "
                      "(all)", GROUPINGS, shapes_run=False),
    "duration": Argument("", "float", "override the scenario duration [s]"),
    "steps": Argument("", "int", "override the number of control steps"),
    "rate": Argument("0", "float", "lockstep: pace to this real-time factor (1.0 = real time; 0 = as fast as "
                     "possible)"),
    "record": Argument("true", "bool", "true: record the run to <run_dir>/bag; false: no bag"),
    "publish": Argument("", "choice", "free mode: how quantizers publish, on_change or every_step (default: the "
                        "scenario's)", ("on_change", "every_step")),
    "heartbeat": Argument("", "float", "free mode: seconds between re-publications of an unchanged q"),
    "max_input_age": Argument("", "float", "free mode: inputs older than this [s] at use are reported stale"),
    "communication": Argument("", "str", "communication policy preset (paper, lean) replacing the scenario's "
                              "communication: section (default: the scenario's)"),
    "publish_derived": Argument("", "bool", "true / false: publish e1, e2, thetahat, v or not (default: the "
                                "scenario's publish_derived)"),
    "visualize": Argument("0", "int", "publish pose and path topics every N steps (for RViz / Foxglove); 0 = none"),
    "step_timeout": Argument("30", "float", "lockstep: seconds without step progress before the lockstep node "
                             "fails"),
    "monitor": Argument("true", "bool", "true: start the graph monitor (an intruder fails a lockstep run)"),
    "host": Argument("", "str", "with only run_dir:= (a run prepared with run --prepare-only --hosts FILE): start "
                     "this host's share of it, as run --host NAME --run-dir DIR does", shapes_run=False),
    "allow_large": Argument("false", "bool", "true: prepare even if the bag or the offline check would not fit "
                            "this machine"),
}
#: the arguments that shape a new run directory (a prepared one keeps its own)
PREPARE_ONLY = tuple(k for k, a in ARGUMENTS.items() if a.shapes_run)


class LaunchArgumentError(ValueError):
    """Bad launch arguments (nothing was started); the message names each argument."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__("; ".join(self.problems))


@dataclass(frozen=True)
class Process:
    """One process of the launch: a node alone (``container`` False) or a container of several."""

    nodes: tuple[NodeEntry, ...]
    container: bool


@dataclass(frozen=True)
class LaunchPlan:
    run_dir: Path
    processes: tuple[Process, ...]
    #: the step master (lockstep) or the fleet clock (free mode): the launch ends when it exits
    lockstep: NodeEntry
    #: the Fast DDS profile variables every process gets (none if the user named a profile)
    env: dict[str, str]


@dataclass(frozen=True)
class HostLaunch:
    """``host:=NAME run_dir:=R``: the launch starts the one process of the host's share (run --host)."""

    run_dir: Path
    host: str

    @property
    def arguments(self) -> list[str]:
        return ["--host", self.host, "--run-dir", str(self.run_dir)]


@dataclass(frozen=True)
class LaunchArguments:
    """The launch arguments, typed: the RunOptions fields they set, and which of them were given."""

    values: dict[str, Any] = field(default_factory=dict)
    #: the arguments that shape a run directory and differ from their defaults
    given: tuple[str, ...] = ()

    @property
    def scenario(self) -> Path | None:
        return cast("Path | None", self.values.get("scenario"))

    @property
    def run_dir(self) -> Path | None:
        return cast("Path | None", self.values.get("run_dir"))

    @property
    def group(self) -> str:
        return cast(str, self.values["group"])

    def options(self) -> RunOptions:
        """The run these arguments ask for (the launch runs no offline check afterwards, as run --no-report,
        and applies no faults, hosts or outside plants: only the run command's supervisor does)."""
        values = {k: v for k, v in self.values.items() if k != "host"}
        return RunOptions(**values, check_after=False, supervised=False)


def _launch_name(text: str) -> str:
    """run's messages with its option names as launch argument names (``--steps:`` -> ``steps:``)."""
    return re.sub(r"--([a-z][a-z-]*)(:| )", lambda m: m.group(1).replace("-", "_") + (":" if m.group(2) == ":"
                                                                                        else ":="), text)


def _convert(name: str, arg: Argument, raw: str) -> tuple[Any, str | None]:
    """(value, problem) of one argument's string ('' -> None: the scenario's or run's default)."""
    if not raw:
        return None, None
    if arg.kind == "path":
        return Path(raw), None
    if arg.kind == "choice":
        return (raw, None) if raw in arg.choices else (
            None, f"{name}: expected one of {', '.join(arg.choices)}, got {raw!r}")
    if arg.kind == "bool":
        if raw.lower() not in ("true", "false"):
            return None, f"{name}: expected true or false, got {raw!r}"
        return raw.lower() == "true", None
    if arg.kind in ("int", "float"):
        try:
            return (int if arg.kind == "int" else float)(raw), None
        except ValueError:
            return None, f"{name}: expected {'an integer' if arg.kind == 'int' else 'a number'}, got {raw!r}"
    return raw, None


def parse_arguments(values: Mapping[str, str]) -> LaunchArguments:
    """The launch arguments from their strings (missing ones take their defaults); LaunchArgumentError."""
    raw = {k: str(values.get(k, a.default)).strip() for k, a in ARGUMENTS.items()}
    problems = []
    out: dict[str, Any] = {}
    for k, a in ARGUMENTS.items():
        value, problem = _convert(k, a, raw[k])
        if problem:
            problems.append(problem)
        elif value is not None:
            out[k] = value
    if problems:
        raise LaunchArgumentError(problems)
    out.setdefault("group", "node")
    return LaunchArguments(out, tuple(sorted(k for k in PREPARE_ONLY if raw[k] != ARGUMENTS[k].default)))


def prepare_launch(args: LaunchArguments) -> RunPlan:
    """The run directory of ``args.scenario``, prepared by the one prepare step (bringup.prepare) run uses."""
    options = args.options()
    try:
        return prepare(options).plan
    except BringupError as exc:
        raise LaunchArgumentError([_launch_problem(p, options) for p in exc.problems]) from exc


def _launch_problem(problem: str, o: RunOptions) -> str:
    """A refusal of the prepare step, naming the launch argument it is about."""
    if problem.startswith("this run does not fit"):
        return f"group:={o.group}: {problem}"
    if problem.startswith("run directory ") and problem.endswith("exists already"):
        return f"run_dir:={o.run_dir}: exists already (with scenario:= it is the run directory to create)"
    if problem.startswith("--"):
        return _launch_name(problem)
    problem = problem.removeprefix(f"{o.scenario}: ")
    if "--allow-large" in problem:
        problem = problem.replace("pass --allow-large to run it anyway", "allow_large:=true runs it anyway")
    return f"scenario:={o.scenario}: {_launch_name(problem)}"


def _host_launch(args: LaunchArguments, host: str) -> HostLaunch:
    from .host_run import HostRunError, load_share

    if args.scenario is not None or args.run_dir is None or args.given:
        raise LaunchArgumentError(["host: only with run_dir:= alone (a run prepared with run --prepare-only --hosts)"])
    try:
        load_share(args.run_dir, host)  # refused here, naming the argument, before anything starts
    except (HostRunError, OSError) as exc:
        raise LaunchArgumentError([_launch_name(str(exc)).replace("run_dir ", "run_dir:=")]) from exc
    return HostLaunch(args.run_dir.resolve(), host)


def _prepared(run_dir: Path) -> tuple[list[NodeEntry], NodeEntry]:
    doc = yaml.safe_load((run_dir / "nodes.yaml").read_text(encoding="utf-8"))
    if (doc.get("run") or {}).get("recording") == "parts":
        raise LaunchArgumentError([f"run_dir:={run_dir}: prepared with --recording parts, whose processes each "
                                   "record a part that run.py merges after the run; start it with run.py, or "
                                   "prepare it with the default recording"])
    nodes = [NodeEntry(**e) for e in doc["nodes"]]
    if any(n.command is not None for n in nodes):
        raise LaunchArgumentError([f"run_dir:={run_dir}: has an outside plant, which only run.py starts"])
    return nodes, NodeEntry(**doc["lockstep"])


@dataclass(frozen=True)
class _Nodes:
    """The part of a RunPlan that the supervisor's grouping reads."""

    run_dir: Path
    nodes: tuple[NodeEntry, ...]
    #: the launch file records by subscription (a run directory recorded by parts is refused)
    recorder_runs: bool = True


def processes(run_dir: Path, nodes: list[NodeEntry], group: str) -> tuple[Process, ...]:
    """The processes of ``nodes`` for ``group``, as the supervisor groups them (processes.plan_children)."""
    from .processes import plan_children

    children = plan_children(cast(RunPlan, _Nodes(run_dir, tuple(nodes))), group)
    return tuple(Process(c.nodes, container=c.argv[1:3] == ["-m", "fleet_runtime.container"]) for c in children)


def launch_plan(values: Mapping[str, str], environ: Mapping[str, str]) -> LaunchPlan | HostLaunch:
    """What the launch file starts for these launch arguments (``environ``: the launch's environment).

    With ``scenario:=`` it prepares a new run directory; with only
    ``run_dir:=`` it starts the prepared one there (its nodes.yaml); with
    ``run_dir:=`` and ``host:=`` that host's share of a run prepared for hosts.
    """
    args = parse_arguments(values)
    host = args.values.get("host")
    if host is not None:
        return _host_launch(args, str(host))
    if args.scenario is not None:
        plan = prepare_launch(args)
        run_dir, nodes, lockstep = plan.run_dir, list(plan.nodes), plan.clock_node
    elif args.run_dir is None:
        raise LaunchArgumentError(["scenario: give scenario:=<file> (a run to prepare) or "
                                   "run_dir:=<dir> (a prepared run directory)"])
    else:
        run_dir = args.run_dir.resolve()
        if not (run_dir / "nodes.yaml").is_file():
            raise LaunchArgumentError([f"run_dir:={args.run_dir}: holds no nodes.yaml (prepare it with "
                                       "run --prepare-only, or give scenario:= to prepare one)"])
        if args.given:
            raise LaunchArgumentError([f"{k}: only with scenario:= (a prepared run directory keeps its own)"
                                       for k in args.given])
        nodes, lockstep = _prepared(run_dir)
    env: dict[str, str] = {}
    if user_profile(environ) is None:
        use_profile(env, run_dir)
    return LaunchPlan(run_dir, processes(run_dir, nodes, args.group), lockstep, env)
