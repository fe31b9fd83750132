"""What the launch file starts: a run directory prepared as the ``run`` command prepares it, or a prepared one.

ROS-free (the launch file turns the result into launch actions). Launch
arguments arrive as strings; :func:`parse_arguments` turns them into the
options of ``run`` (run_cli.parse_args), :func:`prepare` does what
``run_cli.main`` does before it supervises (load the scenario, apply the
duration, steps and free-running overrides, refuse what does not fit,
prepare the run directory, add the graph monitor), and :func:`processes`
groups the nodes into processes exactly as the supervisor does. Every
refusal is a :class:`LaunchArgumentError` naming the launch argument.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import yaml

from .fastdds import use_profile, user_profile
from .rundir import NodeEntry, RunPlan

#: launch argument -> (default, what it is); run_cli's option of the same name (``-`` for ``_``)
ARGUMENTS: dict[str, tuple[str, str]] = {
    "scenario": ("", "scenario YAML file: prepare a run directory from it and start it"),
    "run_dir": ("", "with scenario:=, the run directory to create (default runs/<scenario>-<time>); "
                    "alone, a prepared run directory (its nodes.yaml) to start"),
    "mode": ("lockstep", "lockstep (sim time, step barrier) or free (own clocks, publish on change)"),
    "group": ("node", "processes: one per node, one per vessel (vessel) or one for all nodes (all)"),
    "duration": ("", "override the scenario duration [s]"),
    "steps": ("", "override the number of control steps"),
    "rate": ("0", "lockstep: pace to this real-time factor (1.0 = real time; 0 = as fast as possible)"),
    "record": ("true", "true: record the run to <run_dir>/bag; false: no bag"),
    "publish": ("", "free mode: how quantizers publish, on_change or every_step (default: the scenario's)"),
    "heartbeat": ("", "free mode: seconds between re-publications of an unchanged q"),
    "max_input_age": ("", "free mode: inputs older than this [s] at use are reported stale"),
    "visualize": ("0", "publish pose and path topics every N steps (for RViz / Foxglove); 0 = none"),
    "step_timeout": ("30", "lockstep: seconds without step progress before the lockstep node fails"),
    "monitor": ("true", "true: start the graph monitor (an intruder fails a lockstep run)"),
    "allow_large": ("false", "true: prepare even if the bag or the offline check would not fit this machine"),
}
#: the arguments that shape a new run directory (a prepared one keeps its own)
PREPARE_ONLY = tuple(k for k in ARGUMENTS if k not in ("scenario", "run_dir", "group"))
_CHOICES = {"mode": ("lockstep", "free"), "group": ("node", "vessel", "all"),
            "publish": ("on_change", "every_step")}
_FLOATS = ("duration", "rate", "heartbeat", "max_input_age", "step_timeout")
_INTS = ("steps", "visualize")
_BOOLS = ("record", "monitor", "allow_large")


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


def _launch_name(text: str) -> str:
    """run_cli's messages with its option names as launch argument names (``--steps:`` -> ``steps:``)."""
    return re.sub(r"--([a-z][a-z-]*)(:| )", lambda m: m.group(1).replace("-", "_") + (":" if m.group(2) == ":"
                                                                                        else ":="), text)


def parse_arguments(values: Mapping[str, str]) -> argparse.Namespace:
    """run_cli's options from launch argument strings (missing ones take their defaults)."""
    from .run_cli import parse_args

    raw = {k: str(values.get(k, default)).strip() for k, (default, _) in ARGUMENTS.items()}
    problems = []
    for k, choices in _CHOICES.items():
        if raw[k] and raw[k] not in choices:
            problems.append(f"{k}: expected one of {', '.join(choices)}, got {raw[k]!r}")
    out: dict[str, object] = {}
    for k in _FLOATS + _INTS:
        if raw[k]:
            try:
                out[k] = (int if k in _INTS else float)(raw[k])
            except ValueError:
                problems.append(f"{k}: expected {'an integer' if k in _INTS else 'a number'}, got {raw[k]!r}")
    for k in _BOOLS:
        if raw[k].lower() not in ("true", "false"):
            problems.append(f"{k}: expected true or false, got {raw[k]!r}")
        out[k] = raw[k].lower() == "true"
    if problems:
        raise LaunchArgumentError(problems)
    args = parse_args([raw["scenario"] or "-"])  # run's defaults for everything launch does not set
    args.scenario = Path(raw["scenario"]) if raw["scenario"] else None
    args.run_dir = Path(raw["run_dir"]) if raw["run_dir"] else None
    args.mode, args.group = raw["mode"] or "lockstep", raw["group"] or "node"
    args.publish = raw["publish"] or None
    args.duration, args.steps = out.get("duration"), out.get("steps")
    args.heartbeat, args.max_input_age = out.get("heartbeat"), out.get("max_input_age")
    args.rate = out.get("rate", 0.0)
    args.visualize = out.get("visualize", 0)
    args.step_timeout = out.get("step_timeout", 30.0)
    args.no_record, args.no_monitor = not out["record"], not out["monitor"]
    args.allow_large = out["allow_large"]
    args.given = sorted(k for k in PREPARE_ONLY if raw[k] != ARGUMENTS[k][0])
    return args


def prepare(args: argparse.Namespace) -> RunPlan:
    """The run directory of ``args.scenario``, prepared as ``run`` prepares it before it supervises."""
    from fleet_core.faults import parse_faults

    from .run_cli import check_options, run_scenario

    problems = [_launch_name(p) for p in check_options(args)]
    if problems:
        raise LaunchArgumentError(problems)
    try:
        scenario, steps = run_scenario(args)
        faults = parse_faults(scenario.document.get("faults"))
    except (OSError, ValueError) as exc:  # ScenarioError, FaultError, overrides that do not fit together
        raise LaunchArgumentError([f"scenario:={args.scenario}: {_launch_name(str(exc))}"]) from exc
    if faults:
        raise LaunchArgumentError([f"scenario:={args.scenario}: has faults, which only the run command's "
                                   "supervisor applies (run it with the run command)"])
    outside = [spec.path for spec in scenario.outside_plants()]
    if outside:
        raise LaunchArgumentError([f"scenario:={args.scenario}: {', '.join(outside)}: outside plants are started "
                                   "by the run command only (run it with run --mode free)"])
    from .preflight import preflight

    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = args.run_dir or Path("runs") / f"{scenario.name}-{stamp}"
    # the run command's one pre-flight step; the launch runs no offline check afterwards (as run --no-report)
    refused = preflight(scenario, steps, source=str(args.scenario), grouping=args.group, record=not args.no_record,
                        check_after=False, run_dir=run_dir, size=not args.allow_large)
    if refused:
        raise LaunchArgumentError([f"group:={args.group}: {p}" if p.startswith("this run does not fit")
                                   else f"scenario:={args.scenario}: {p} (allow_large:=true runs it anyway)"
                                   for p in refused])
    if run_dir.exists():
        raise LaunchArgumentError([f"run_dir:={run_dir}: exists already (with scenario:= it is the run "
                                   "directory to create)"])
    from .rundir import prepare_run

    plan = prepare_run(scenario, run_dir, steps=steps, rate=args.rate, record=not args.no_record,
                       visualization_period=args.visualize, step_timeout=args.step_timeout, mode=args.mode)
    if not args.no_monitor:
        from .plan_monitor import add_monitor

        plan = add_monitor(plan, fail_on_intruder=args.mode == "lockstep")
    return plan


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


def launch_plan(values: Mapping[str, str], environ: Mapping[str, str]) -> LaunchPlan:
    """What the launch file starts for these launch arguments (``environ``: the launch's environment).

    With ``scenario:=`` it prepares a new run directory; with only
    ``run_dir:=`` it starts the prepared one there (its nodes.yaml).
    """
    args = parse_arguments(values)
    if args.scenario is not None:
        plan = prepare(args)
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
