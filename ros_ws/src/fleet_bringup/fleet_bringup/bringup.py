"""The one prepare step of a run: options checked, scenario and overrides, faults, outside plants, pre-flight, plan.

ROS-free. ``run`` (fleet_bringup.run_cli), the launch file
(fleet_bringup.launch_plan) and the per-host bring-up (fleet_bringup.host_run)
all prepare a run through :func:`prepare`, in one order:

1. the option values (:func:`check_options`: ranges, lists such as ``--fault``
   entries and ``--static-peers`` addresses);
2. the scenario with the overrides (duration, communication, publish_derived,
   free-running) and its faults (the scenario's and the command line's);
3. what a respawn needs, the outside plants resolved to their command lines
   (once: the plan is written with them);
4. the pre-flight (fleet_bringup.preflight: this machine's figures read once,
   then the processes, then the size of the data) and the run directory, which
   must not exist;
5. the plan, written once with its guards (the graph monitor, the live view),
   its processes planned, the hosts and faults checked against them.

Every refusal is a :class:`BringupError` listing the problems (the callers exit
2, or name launch arguments); nothing is left behind: a run directory written in
step 5 is removed again when the hosts or faults are refused.
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import math
import re
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

from fleet_bringup.domain_lock import MAX_DOMAIN
from fleet_ros.topics import LIVE_VIEW_HOST, LIVE_VIEW_PORT  # pure Python, no rclpy

if TYPE_CHECKING:
    from fleet_core.faults import Fault
    from fleet_core.scenario import Scenario

    from .multihost import HostsAndFaults
    from .processes import Child
    from .rundir import Guard, RunPlan

GROUPINGS = ("node", "vessel", "all")
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT")
#: a host name (RFC 1123 label) of ROS_STATIC_PEERS
_HOST_LABEL = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?$")


class BringupError(ValueError):
    """The run cannot be prepared (nothing was started, nothing is left behind); one line per problem."""

    def __init__(self, problems: Sequence[str]) -> None:
        self.problems = list(problems)
        super().__init__("; ".join(self.problems))


@dataclass(frozen=True)
class RunOptions:
    """What a run is asked to be: run's options (the launch arguments map onto them).

    ``None`` leaves a setting to the scenario. ``supervised``: the run command
    supervises the run (faults, respawns and outside plants need it; the
    launch file's run is not). ``start``: processes start on this machine (not
    for ``--prepare-only``), so their number and memory are checked.
    """

    scenario: Path
    run_dir: Path | None = None
    mode: str = "lockstep"
    group: str = "node"
    duration: float | None = None
    steps: int | None = None
    rate: float = 0.0
    publish: str | None = None
    heartbeat: float | None = None
    max_input_age: float | None = None
    #: free mode: the nice value of the loop's processes (None: the scenario's free_running.nice)
    nice: int | None = None
    communication: str | None = None
    publish_derived: bool | None = None
    visualize: int = 0
    step_timeout: float = 30.0
    record: bool = True
    recording: str | None = None
    monitor: bool = True
    live: bool = False
    live_host: str = LIVE_VIEW_HOST
    live_port: int = LIVE_VIEW_PORT
    faults: tuple[str, ...] = ()
    hosts: str | None = None
    respawn: bool = False
    unlimited_shore: bool = False
    #: free-running with hosts: correct each host's clock by its measured offset; the bound on the
    #: estimate's uncertainty [ms] the start waits for (0: a quarter of the control period)
    clock_correction: bool = True
    clock_bound: float = 0.0
    domain: int | None = None
    discovery: str = "LOCALHOST"
    static_peers: str = ""
    allow_large: bool = False
    check_after: bool = True
    start: bool = True
    supervised: bool = True


@dataclass(frozen=True)
class Prepared:
    """A run ready to start: its plan (written), its processes, its hosts and faults (checked)."""

    options: RunOptions
    scenario: Scenario
    plan: RunPlan
    children: list[Child]
    setup: HostsAndFaults
    faults: tuple[Fault, ...] = field(default=())


def static_peer_problems(text: str, flag: str = "--static-peers") -> list[str]:
    """Problems of a ROS_STATIC_PEERS list (``;``-separated IP addresses or host names; '' is none)."""
    if not text:
        return []
    problems = []
    for i, entry in enumerate(text.split(";")):
        peer = entry.strip()
        if not peer:
            problems.append(f"{flag}: entry {i + 1} of {text!r} is empty (peers are separated by ';')")
            continue
        try:
            ipaddress.ip_address(peer)
            continue
        except ValueError:
            pass
        if any(c.isdigit() for c in peer.split(".")[-1][:1]) or not all(
                _HOST_LABEL.match(label) for label in peer.split(".")):
            problems.append(f"{flag}: {peer!r} is neither an IP address nor a host name")
    return problems


def check_options(o: RunOptions) -> list[str]:
    """Problems with option values, checked before anything is written or started (run's option names)."""
    problems = []
    if o.mode not in ("lockstep", "free"):
        problems.append(f"--mode: expected lockstep or free, got {o.mode!r}")
    if o.group not in GROUPINGS:
        problems.append(f"--group: expected one of {', '.join(GROUPINGS)}, got {o.group!r}")
    if o.steps is not None and o.steps < 1:
        problems.append(f"--steps: must be >= 1, got {o.steps}")
    if not 0 <= o.rate <= 1e6:
        problems.append(f"--rate: must lie in [0, 1e6], got {o.rate}")
    if o.domain is not None and not 0 <= o.domain <= MAX_DOMAIN:
        problems.append(f"--domain: must lie in 0..{MAX_DOMAIN} (Fast DDS port range), got {o.domain}")
    if o.discovery not in DISCOVERY_RANGES:
        problems.append(f"--discovery: expected one of {', '.join(DISCOVERY_RANGES)}, got {o.discovery!r}")
    if not 0.1 <= o.step_timeout <= 1e6:
        problems.append(f"--step-timeout: must lie in [0.1, 1e6] s, got {o.step_timeout}")
    if not 0 <= o.visualize <= 1_000_000:
        problems.append(f"--visualize: must lie in 0..1000000, got {o.visualize}")
    if o.mode != "free":
        for flag, value in (("--publish", o.publish), ("--heartbeat", o.heartbeat),
                            ("--max-input-age", o.max_input_age), ("--nice", o.nice)):
            if value is not None:
                problems.append(f"{flag}: only with --mode free")
    elif o.rate:
        problems.append("--rate: the free-running mode runs in real time (fleet time is wall-clock time)")
    if not (0 <= o.clock_bound <= 60_000 and math.isfinite(o.clock_bound)):
        problems.append(f"--clock-bound: must lie in [0, 60000] ms, got {o.clock_bound}")
    if (o.clock_bound or not o.clock_correction) and (o.mode != "free" or o.hosts is None):
        problems.append("--clock-bound, --no-clock-correction: only with --mode free and --hosts")
    if o.live:
        from .plan_live import check_live

        problems += check_live(o.live_host, o.live_port)
    elif o.live_port != LIVE_VIEW_PORT or o.live_host != LIVE_VIEW_HOST:
        problems.append("--live-port, --live-host: only with --live")
    for i, text in enumerate(o.faults):
        if not text.strip():
            problems.append(f"--fault: entry {i + 1} is empty (expected KIND:key=value,...)")
    if o.hosts is not None and not o.hosts.strip():
        problems.append("--hosts: empty (expected per-vessel or a hosts file)")
    problems += static_peer_problems(o.static_peers)
    if not o.supervised:
        if o.faults or o.respawn or o.hosts is not None:
            problems.append("--fault, --respawn, --hosts: only the run command's supervisor applies them")
    return problems


def scenario_of(o: RunOptions) -> tuple[Scenario, int]:
    """The scenario with the options' overrides (duration, communication, publish_derived, free-running)
    and its number of steps. Raises OSError or ValueError (ScenarioError, overrides that do not fit)."""
    from fleet_core.scenario import load_scenario, steps_for

    scenario = load_scenario(o.scenario)
    if o.duration is not None:
        scenario = scenario.with_duration(o.duration)
    if o.communication is not None:
        scenario = scenario.with_communication(o.communication)
    if o.publish_derived is not None and o.publish_derived != scenario.publish_derived:
        scenario = scenario.with_publish_derived(o.publish_derived)
    steps = o.steps if o.steps is not None else steps_for(scenario.duration, scenario.control_period)
    if o.mode == "free":
        fr = scenario.free_running.with_overrides(
            publish=o.publish, heartbeat_period=o.heartbeat, max_input_age=o.max_input_age, nice=o.nice)
        scenario = scenario.with_free_running(fr)
    return scenario, steps


def _respawn_problems(scenario: Scenario) -> list[str]:
    if not scenario.publish_derived:
        return ["--respawn: a respawned controller resumes from its last published thetahat, which "
                "publish_derived false (--no-publish-derived) does not publish"]
    policy = scenario.communication
    if not (policy.holds_current(scenario.control_period) and policy.reliability == "reliable"):
        return [f"--respawn: the {policy.preset} communication policy holds values back or sends best effort; "
                "a respawned node would start its rules afresh and resume from what it heard, so --respawn runs "
                "only under a policy whose receivers hold the current values, sent reliably (as paper)"]
    return []


def default_run_dir(scenario: Scenario) -> Path:
    return Path("runs") / f"{scenario.name}-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"


def prepare(o: RunOptions) -> Prepared:
    """Prepare the run ``o`` asks for (see the module docstring); raises BringupError."""
    problems = check_options(o)
    if problems:
        raise BringupError(problems)
    from fleet_core.faults import parse_cli_fault, parse_faults

    try:
        scenario, steps = scenario_of(o)
        faults = parse_faults(scenario.document.get("faults")) + parse_faults(
            [parse_cli_fault(f) for f in o.faults], "--fault")
    except (OSError, ValueError) as exc:  # ScenarioError, FaultError, overrides that do not fit together
        raise BringupError([f"{o.scenario}: {exc}" if isinstance(exc, OSError) else str(exc)]) from exc
    if faults and not o.supervised:
        raise BringupError([f"{o.scenario}: has faults, which only the run command's supervisor applies "
                            "(run it with the run command)"])
    if o.respawn:
        problems = _respawn_problems(scenario)
        if problems:
            raise BringupError(problems)
    from .outside_plant import resolve_outside_plants

    if scenario.outside_plants() and not o.supervised:
        raise BringupError([f"{o.scenario}: {', '.join(s.path for s in scenario.outside_plants())}: outside "
                            "plants are started by the run command only (run it with run --mode free)"])
    commands, problems = resolve_outside_plants(scenario, o.mode)  # the mode, the programs: resolved once
    if problems:
        raise BringupError([f"{o.scenario}: {p}" for p in problems])
    from .preflight import preflight

    run_dir = o.run_dir or default_run_dir(scenario)
    refused = preflight(scenario, steps, source=str(o.scenario), grouping=o.group, record=o.record,
                        check_after=o.check_after and o.record, run_dir=run_dir, processes=o.start,
                        size=not o.allow_large)
    if refused:
        raise BringupError(refused)
    if run_dir.exists():
        raise BringupError([f"run directory {run_dir} exists already"])
    from .multihost import HostsAndFaults
    from .processes import loop_nice, plan_children
    from .rundir import prepare_run

    plan = prepare_run(scenario, run_dir, steps=steps, rate=o.rate, record=o.record,
                       visualization_period=o.visualize, step_timeout=o.step_timeout, mode=o.mode,
                       recording=o.recording or ("parts" if o.hosts else "subscriber"),
                       plant_commands=commands, guards=_guards(o))
    # the processes, planned once: checked here, started by the caller
    children = plan_children(plan, o.group, nice=loop_nice(plan))
    setup = HostsAndFaults(plan, children=children, grouping=o.group, hosts_spec=o.hosts, faults=faults,
                           respawn=o.respawn, unlimited_shore=o.unlimited_shore,
                           clock_correction=o.clock_correction, clock_bound=o.clock_bound / 1e3,
                           emulate=o.start)
    problems = setup.check()
    if not problems and o.hosts is not None and not o.start:
        problems = _per_host(o, plan, children, setup, faults)  # prepared for real machines: hosts.yaml
    if problems:
        shutil.rmtree(plan.run_dir)  # written a moment ago: nothing is left half-prepared
        raise BringupError(problems)
    return Prepared(o, scenario, plan, children, setup, faults)


def _per_host(o: RunOptions, plan: RunPlan, children: list[Child], setup: HostsAndFaults,
              faults: tuple[Fault, ...]) -> list[str]:
    """``--prepare-only --hosts``: the run directory for the per-host bring-up (fleet_bringup.host_run)."""
    if o.mode != "free":
        return ["--prepare-only --hosts: the per-host bring-up runs free-running only (--mode free)"]
    from fleet_core.clock_sync import CLOCK_SETTINGS
    from fleet_core.faults import HostSettings

    # a clock fault is emulated by the host's own processes (fleet_ros.time_source), so each host's command
    # applies it; every other fault (links, kills, a silent leader) needs the supervisor
    other = [f for f in faults if not (isinstance(f.action, HostSettings) and f.action.group == CLOCK_SETTINGS)]
    if other or o.respawn:
        return ["--prepare-only --hosts: faults and respawns are the supervisor's, clock faults excepted (run "
                "without --prepare-only" + (f"; {', '.join(f.describe() for f in other)})" if other else ")")]
    import os

    from .clock_setup import clock_faults, plan_clocks
    from .fastdds import link_profile, write_profile
    from .host_run import write_hosts
    from .parts import bag_metadata

    assert setup.host_of is not None
    # UDP across machines, the links' settings
    write_profile(plan.run_dir, link_profile(plan.mode, plan.scenario.communication.reliability))
    # real machines: each host's clock is what it is, measured in-band against the shore's. Emulated clock
    # faults are a test on one machine (hosts as network namespaces that share its clock): then each host's
    # true offset is its fault, and the check compares the estimates with it
    clocks = replace(plan_clocks(plan, setup.host_of, children, faults, correct=o.clock_correction,
                                 bound_s=o.clock_bound / 1e3), emulated=bool(clock_faults(faults, setup.host_of)))
    clocks.configure(plan)  # the fleet clock's sync hosts, and clock.yaml: each host's processes' roles
    metadata, attachments = bag_metadata(plan)
    metadata.update(clocks.metadata(plan))
    domain = o.domain if o.domain is not None else int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    # across machines discovery must reach the other hosts: the subnet unless a range was asked for
    discovery = "SUBNET" if o.discovery == "LOCALHOST" else o.discovery
    write_hosts(plan, setup.host_of, children, domain=domain, discovery=discovery, static_peers=o.static_peers,
                group=o.group, clocks=clocks, bag_metadata={"metadata": metadata, "attachments": sorted(attachments)})
    return []


def _guards(o: RunOptions) -> list[Guard]:
    """The run's own nodes beside the fleet: the graph monitor (default) and the live view (--live)."""
    from .plan_live import LiveView
    from .plan_monitor import Monitor

    guards: list[Guard] = []
    if o.monitor:
        # an intruder fails a lockstep run; a free-running one is reported and goes on
        guards.append(Monitor(fail_on_intruder=o.mode == "lockstep"))
    if o.live:
        guards.append(LiveView(host=o.live_host, port=o.live_port))
    return guards
