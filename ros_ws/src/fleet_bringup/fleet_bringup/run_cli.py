"""run SCENARIO: the distributed fleet on ROS 2, in lockstep sim time or free-running, recorded to MCAP.

--mode lockstep (default): sim time, a step barrier, bit-identical to the
in-process simulator. --mode free: every node on its own clock in fleet
time, quantized states sent only when they change (README, "Free-running
mode"). Every node is its own process by default (--group vessel: one
process per vessel; --group all: one process). Each run gets a run directory with the
generated parameter files, one log per process and the bag. Exit status: 0
done, 1 a node failed or got stuck, 2 bad input (nothing was started),
130/143 interrupted (the bag holds every completed step).
"""

from __future__ import annotations

import argparse
import math
import datetime as _dt
import os
import shutil
import signal
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from fleet_ros.topics import LIVE_VIEW_HOST, LIVE_VIEW_PORT  # pure Python, no rclpy

if TYPE_CHECKING:
    from fleet_core.scenario import Scenario
    from fleet_bringup.domain_lock import DomainLock
    from fleet_bringup.multihost import HostsAndFaults
    from fleet_bringup.processes import Child
    from fleet_bringup.rundir import RunPlan

EXIT_BAD_INPUT = 2


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="run", description=__doc__.split("\n")[0])
    p.add_argument("scenario", type=Path, help="scenario YAML file")
    p.add_argument("--group", choices=("node", "vessel", "all"), default="node",
                   help="processes: one per node (default), one per vessel, or one for all nodes")
    p.add_argument("--mode", choices=("lockstep", "free"), default="lockstep",
                   help="lockstep (sim time, step barrier; default) or free (own clocks, fleet time; q(eta), "
                        "q(vbar) sent on change)")
    p.add_argument("--publish", choices=("on_change", "every_step"),
                   help="free mode: how quantizers publish (default: the scenario's free_running.publish, on_change)")
    p.add_argument("--heartbeat", type=float, metavar="S",
                   help="free mode: the heartbeat of the q(eta), q(vbar) rules sent on events "
                        "(free_running.heartbeat_period; default: the communication policy's)")
    p.add_argument("--max-input-age", type=float, metavar="S",
                   help="free mode: inputs older than this at use are reported stale (free_running.max_input_age)")
    p.add_argument("--duration", type=float, help="override the scenario duration [s]")
    p.add_argument("--steps", type=int, help="override the number of control steps")
    p.add_argument("--rate", type=float, default=0.0,
                   help="pace to this real-time factor (1.0 = real time; default 0 = as fast as possible)")
    p.add_argument("--run-dir", type=Path, help="run directory to create (default runs/<scenario>-<time>)")
    p.add_argument("--domain", type=int, help="ROS_DOMAIN_ID (default: a free one on this machine)")
    p.add_argument("--discovery", choices=("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT"), default="LOCALHOST",
                   help="ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST)")
    p.add_argument("--static-peers", default="", help="ROS_STATIC_PEERS, for runs across machines")
    p.add_argument("--no-record", action="store_true", help="do not record a bag")
    p.add_argument("--recording", choices=("subscriber", "parts"),
                   help="subscriber: the recorder node subscribes to every topic; parts: every process records "
                        "what it publishes, merged into the bag after the run (default: parts with --hosts, "
                        "so no recording crosses a link; subscriber otherwise)")
    p.add_argument("--publish-derived", action=argparse.BooleanOptionalAction, default=None,
                   help="publish (or not) the values nothing in the fleet reads: e1, e2, thetahat, v; without them "
                        "check and report derive them from the recorded inputs (default: the scenario's "
                        "publish_derived, true)")
    p.add_argument("--communication", metavar="NAME",
                   help="communication policy preset (fleet_core.communication.PRESETS: paper, lean), replacing "
                        "the scenario's communication: section, in lockstep and free-running")
    p.add_argument("--visualize", type=int, default=0, metavar="N",
                   help="publish pose and path topics every N steps (for RViz / Foxglove)")
    p.add_argument("--step-timeout", type=float, default=30.0, help="seconds without step progress before failing")
    p.add_argument("--prepare-only", action="store_true",
                   help="write the run directory (parameter files, nodes.yaml) and exit, to start it by hand "
                        "or with the launch file")
    p.add_argument("--hosts", metavar="per-vessel|FILE",
                   help="emulated hosts: one network namespace per host joined by a bridge (root only); "
                        "per-vessel or a hosts file (fleet_bringup/hosts.py)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND:key=value,...",
                   help="a fault, as in the scenario's faults: list (repeatable), e.g. loss:host=all,percent=5")
    p.add_argument("--respawn", action="store_true",
                   help="start a killed controller or quantizer again, resumed from its last published values")
    p.add_argument("--clock-correction", action=argparse.BooleanOptionalAction, default=True,
                   help="free mode with --hosts: correct every host's clock by its offset to the shore's, measured "
                        "in-band (default); --no-clock-correction measures and records it only (docs/running.md)")
    p.add_argument("--clock-bound", type=float, default=0.0, metavar="MS",
                   help="free mode with --hosts: the start waits until every host's clock offset is known within "
                        "MS milliseconds (half the best round trip; default 0: a quarter of the control period)")
    p.add_argument("--unlimited-shore", action="store_true",
                   help="with --hosts: no loss or rate limit on the supervisor's host (recorder, monitor) and on "
                        "the traffic to and from it (the recorder is a probe, not part of the fleet's network)")
    p.add_argument("--no-monitor", action="store_true", help="do not start the graph monitor (intruder check)")
    p.add_argument("--live", action="store_true",
                   help="serve the running fleet to the Foxglove app (Foxglove WebSocket protocol; "
                        "open ws://localhost:PORT, layout docs/foxglove_layout.json)")
    p.add_argument("--live-port", type=int, default=LIVE_VIEW_PORT, metavar="N",
                   help=f"--live: TCP port of the WebSocket server (default {LIVE_VIEW_PORT})")
    p.add_argument("--live-host", default=LIVE_VIEW_HOST, metavar="ADDR",
                   help=f"--live: address the server binds (default {LIVE_VIEW_HOST}: this machine only)")
    p.add_argument("--no-report", action="store_true", help="skip the offline check and figures after the run")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--allow-large", action="store_true",
                   help="run even if the bag or the series of the check would not fit this machine")
    return p.parse_args(argv)


#: A signal that arrives before the supervisor takes over (during imports and
#: preparation) is remembered here and ends the run before any node starts.
EARLY_SIGNAL: list[int] = []


def _early_signal(signum: int, _frame: object) -> None:
    EARLY_SIGNAL.append(signum)


def check_options(args: argparse.Namespace) -> list[str]:
    """Problems with option values, checked before anything is written or started."""
    problems = []
    if args.steps is not None and args.steps < 1:
        problems.append(f"--steps: must be >= 1, got {args.steps}")
    if not 0 <= args.rate <= 1e6:
        problems.append(f"--rate: must lie in [0, 1e6], got {args.rate}")
    if args.domain is not None and not 0 <= args.domain <= 232:
        problems.append(f"--domain: must lie in 0..232 (Fast DDS port range), got {args.domain}")
    if not 0.1 <= args.step_timeout <= 1e6:
        problems.append(f"--step-timeout: must lie in [0.1, 1e6] s, got {args.step_timeout}")
    if not 0 <= args.visualize <= 1_000_000:
        problems.append(f"--visualize: must lie in 0..1000000, got {args.visualize}")
    if args.mode != "free":
        for flag, value in (("--publish", args.publish), ("--heartbeat", args.heartbeat),
                            ("--max-input-age", args.max_input_age)):
            if value is not None:
                problems.append(f"{flag}: only with --mode free")
    elif args.rate:
        problems.append("--rate: the free-running mode runs in real time (fleet time is wall-clock time)")
    if not (0 <= args.clock_bound <= 60_000 and math.isfinite(args.clock_bound)):
        problems.append(f"--clock-bound: must lie in [0, 60000] ms, got {args.clock_bound}")
    if (args.clock_bound or not args.clock_correction) and (args.mode != "free" or args.hosts is None):
        problems.append("--clock-bound, --no-clock-correction: only with --mode free and --hosts")
    if args.live:
        from fleet_bringup.plan_live import check_live

        problems += check_live(args.live_host, args.live_port)
    elif args.live_port != LIVE_VIEW_PORT or args.live_host != LIVE_VIEW_HOST:
        problems.append("--live-port, --live-host: only with --live")
    return problems


def run_scenario(args: argparse.Namespace) -> tuple[Scenario, int]:
    """The scenario of a run with the options' overrides (duration, steps, free-running), and its steps.

    Raises OSError or ValueError (ScenarioError, overrides that do not fit together); shared by the
    launch file's planner (fleet_bringup.launch_plan)."""
    from fleet_core.scenario import load_scenario, steps_for

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        scenario = scenario.with_duration(args.duration)
    if getattr(args, "communication", None) is not None:
        scenario = scenario.with_communication(args.communication)
    if getattr(args, "publish_derived", None) is not None and args.publish_derived != scenario.publish_derived:
        scenario = scenario.with_publish_derived(args.publish_derived)
    steps = args.steps if args.steps is not None else steps_for(scenario.duration, scenario.control_period)
    if args.mode == "free":
        fr = scenario.free_running.with_overrides(
            publish=args.publish, heartbeat_period=args.heartbeat, max_input_age=args.max_input_age)
        scenario = scenario.with_free_running(fr)
    return scenario, steps


def main(argv: list[str] | None = None) -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _early_signal)
    args = parse_args(argv)
    problems = check_options(args)
    if problems:
        for problem in problems:
            print(f"error: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from fleet_core.faults import parse_cli_fault, parse_faults

    try:
        scenario, steps = run_scenario(args)
        faults = parse_faults(scenario.document.get("faults")) + parse_faults(
            [parse_cli_fault(f) for f in args.fault], "--fault")
    except ValueError as exc:  # ScenarioError, FaultError, or free_running overrides that do not fit together
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.respawn and not scenario.publish_derived:
        print("error: --respawn: a respawned controller resumes from its last published thetahat, which "
              "publish_derived false (--no-publish-derived) does not publish", file=sys.stderr)
        return EXIT_BAD_INPUT
    policy = scenario.communication
    if args.respawn and not (policy.holds_current(scenario.control_period) and policy.reliability == "reliable"):
        print(f"error: --respawn: the {policy.preset} communication policy holds values back or sends best effort; "
              "a respawned node would start its rules afresh and resume from what it heard, so --respawn runs "
              "only under a policy whose receivers hold the current values, sent reliably (as paper)",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    from fleet_bringup.outside_plant import outside_plant_problems

    problems = outside_plant_problems(scenario, args.mode)  # followers[i].plant: the mode, the programs
    if problems:
        for problem in problems:
            print(f"error: {args.scenario}: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT

    from fleet_bringup.domain_lock import DomainBusyError, DomainLock
    from fleet_bringup.preflight import preflight
    from fleet_bringup.processes import plan_children
    from fleet_bringup.rundir import prepare_run

    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    run_dir = args.run_dir or Path("runs") / f"{scenario.name}-{stamp}"
    refused = preflight(scenario, steps, source=str(args.scenario), grouping=args.group, record=not args.no_record,
                        check_after=not (args.no_report or args.no_record), run_dir=run_dir,
                        processes=not args.prepare_only, size=not args.allow_large)
    if refused:
        for problem in refused:
            print(f"error: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if run_dir.exists():
        print(f"error: run directory {run_dir} exists already", file=sys.stderr)
        return EXIT_BAD_INPUT
    plan = prepare_run(scenario, run_dir, steps=steps, rate=args.rate, record=not args.no_record,
                       visualization_period=args.visualize, step_timeout=args.step_timeout, mode=args.mode,
                       recording=args.recording or ("parts" if args.hosts else "subscriber"))
    if not args.no_monitor:
        from fleet_bringup.plan_monitor import add_monitor

        # an intruder fails a lockstep run; a free-running one is reported and goes on
        plan = add_monitor(plan, fail_on_intruder=args.mode == "lockstep")
    if not (0 <= args.clock_bound <= 60_000 and math.isfinite(args.clock_bound)):
        problems.append(f"--clock-bound: must lie in [0, 60000] ms, got {args.clock_bound}")
    if (args.clock_bound or not args.clock_correction) and (args.mode != "free" or args.hosts is None):
        problems.append("--clock-bound, --no-clock-correction: only with --mode free and --hosts")
    if args.live:
        from fleet_bringup.plan_live import add_live_view

        plan = add_live_view(plan, host=args.live_host, port=args.live_port)
    from fleet_bringup.multihost import HostsAndFaults

    children = plan_children(plan, args.group)  # the processes, planned once: checked here, started by the supervisor
    setup = HostsAndFaults(plan, children=children, grouping=args.group, hosts_spec=args.hosts, faults=faults,
                           respawn=args.respawn, unlimited_shore=args.unlimited_shore,
                           clock_correction=args.clock_correction, clock_bound=args.clock_bound / 1e3)
    problems = setup.check()
    if problems:
        shutil.rmtree(plan.run_dir)  # made a moment ago by prepare_run: nothing is left half-started
        for problem in problems:
            print(f"error: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"run directory: {run_dir}", file=sys.stderr)
    if args.prepare_only:
        print(f"prepared {len(plan.nodes)} nodes; start them with\n"
              f"  ros2 launch fleet_bringup fleet.launch.py run_dir:={run_dir.resolve()}", file=sys.stderr)
        return 0

    try:
        lock = DomainLock(args.domain)
    except DomainBusyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    try:
        return _run(args, plan, children, setup, lock)
    finally:
        for problem in setup.close():
            print(f"error: {problem}", file=sys.stderr)
        lock.release()


def run_environment(base: Mapping[str, str], hosts_env: Mapping[str, str], *, domain: int, discovery: str,
                    static_peers: str) -> dict[str, str]:
    """The environment of the run's processes, set in one place: ``base`` (this process's), what the
    hosts need (fleet_bringup.multihost), the ROS domain and discovery. The supervisor's own
    participant takes the DDS and ROS variables over for the run (supervisor.PARTICIPANT_ENV)."""
    env = dict(base)
    env.update(hosts_env)
    env.update({"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": discovery, "PYTHONUNBUFFERED": "1"})
    if static_peers:
        env["ROS_STATIC_PEERS"] = static_peers
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated; it would override the discovery range
    return env


def _run(args: argparse.Namespace, plan: RunPlan, children: list[Child], setup: HostsAndFaults,
         lock: DomainLock) -> int:
    """Start the hosts (if any), the supervisor and the nodes; check the bag; the caller cleans up."""
    from fleet_bringup.netns import NetworkError, NotPermittedError
    from fleet_bringup.parts import merge_parts, recorded_by_parts
    from fleet_bringup.supervisor import Supervisor
    from fleet_bringup.verify import verify_bag

    if args.hosts is not None:
        args.discovery = "SUBNET"
    try:
        hosts_env = setup.start()
    except NotPermittedError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except NetworkError as exc:
        print(f"error: setting up the hosts failed: {exc}", file=sys.stderr)
        return 1
    for line in setup.describe():
        print(line, file=sys.stderr)
    env = run_environment(os.environ, hosts_env, domain=lock.domain, discovery=args.discovery,
                          static_peers=args.static_peers)
    inside = setup.watch_prefix()  # multi-host: a shell on the supervisor's host
    print("to watch it from another terminal:\n" + (f"  {inside} bash\n" if inside else "")
          + f"  export ROS_DOMAIN_ID={lock.domain} ROS_AUTOMATIC_DISCOVERY_RANGE={args.discovery}"
          + (" FASTDDS_BUILTIN_TRANSPORTS=UDPv4" if inside else "")
          + (f" ROS_STATIC_PEERS={args.static_peers}" if args.static_peers else "")
          + "\n  ros2 topic list", file=sys.stderr, flush=True)
    sup = Supervisor(plan, children=children, env=env,
                     progress=(lambda line: None) if args.quiet else None, early_signals=EARLY_SIGNAL,
                     wrap=setup.wrap, on_poll=setup.driver, link_report=setup.links_message)
    outcome = sup.run()
    for line in setup.measured:
        print(f"link {line}", file=sys.stderr)
    for note in outcome.bag_report:
        print(f"warning: {note}", file=sys.stderr)
    print(("error: " if outcome.status == 1 else "") + outcome.message, file=sys.stderr)
    ok = True
    if recorded_by_parts(plan):
        merged, lines = merge_parts(plan)
        for line in lines:
            print(line, file=sys.stderr)
        ok = merged
    if plan.bag_dir is not None and (plan.bag_dir.exists() or not outcome.interrupted):
        steps_in_bag = min(outcome.completed_steps, getattr(sup, "recorded_steps", outcome.completed_steps))
        ok, lines = verify_bag(plan, steps_in_bag, plan.bag_dir, exact=outcome.status == 0)
        for line in lines:
            print(line, file=sys.stderr)
        if outcome.status == 0 and not args.no_report:
            from fleet_analysis.report import write_report  # the offline check and the figures

            write_report(plan.run_dir)
    if outcome.status == 0 and not ok:
        return 1
    return outcome.status


if __name__ == "__main__":
    sys.exit(main())
