"""run SCENARIO: the distributed fleet on ROS 2, in lockstep sim time or free-running, recorded to MCAP.

--mode lockstep (default): sim time, a step barrier, bit-identical to the
in-process simulator. --mode free: every node on its own clock in fleet
time, quantized states sent only when they change (README, "Free-running
mode"). Every node is its own process by default (--group vessel: one
process per vessel; --group all: one process). Each run gets a run directory with the
generated parameter files, one log per process and the bag, then the
offline check and report (fleet_analysis; not with --no-report). This module
only parses and prints: the run is prepared by fleet_bringup.bringup and
supervised by fleet_bringup.session. Exit status: the check's whenever it
checks (0 every invariant holds on the whole run, 1 one fails, 3 part of the
run was not checked); 0 done (unchecked), 1 a node failed or got stuck or the
bag is incomplete, 2 bad input (nothing was started, nothing left behind),
130/143 interrupted (the bag holds every completed step).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from fleet_ros.topics import LIVE_VIEW_HOST, LIVE_VIEW_PORT  # pure Python, no rclpy

from fleet_bringup.bringup import BringupError, RunOptions, prepare

EXIT_BAD_INPUT = 2


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="run", description=__doc__.split("\n")[0],
        epilog="exit status: the offline check's whenever the run is checked (0 every invariant holds on the whole "
               "run, 1 an invariant fails, 3 part of the run was not checked); otherwise 0 done, 1 a node failed or "
               "the bag is incomplete; 2 bad input (nothing started, no run directory left); 130/143 interrupted")
    p.add_argument("scenario", type=Path, nargs="?",
                   help="scenario YAML file (not with --host: the run directory holds the run)")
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
    p.add_argument("--nice", type=int, metavar="N",
                   help="free mode: the nice value of the control loop's processes (leader, plants, quantizers, "
                        "controllers; free_running.nice, default -10: ahead of the machine's ordinary work; 0: "
                        "left as it is)")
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
                        "per-vessel or a hosts file (fleet_bringup/hosts.py); with --prepare-only (and --mode "
                        "free): a run directory for real machines, each started by run --host (no namespaces)")
    p.add_argument("--host", metavar="NAME",
                   help="start only host NAME's share of the run prepared in --run-dir by --prepare-only --hosts, "
                        "in the network this machine is in (no supervisor elsewhere; docs/running.md)")
    p.add_argument("--start-timeout", type=float, metavar="S",
                   help="with --host: seconds to wait for the fleet's start (default: the fleet clock's startup "
                        "timeout + 30 s)")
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


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def options_of(args: argparse.Namespace) -> RunOptions:
    """The run the command line asks for, as the one prepare step (fleet_bringup.bringup) takes it."""
    return RunOptions(
        scenario=args.scenario, run_dir=args.run_dir, mode=args.mode, group=args.group, duration=args.duration,
        steps=args.steps, rate=args.rate, publish=args.publish, heartbeat=args.heartbeat,
        max_input_age=args.max_input_age, nice=args.nice, communication=args.communication, publish_derived=args.publish_derived,
        visualize=args.visualize, step_timeout=args.step_timeout, record=not args.no_record,
        recording=args.recording, monitor=not args.no_monitor, live=args.live, live_host=args.live_host,
        live_port=args.live_port, faults=tuple(args.fault), hosts=args.hosts, respawn=args.respawn,
        unlimited_shore=args.unlimited_shore, clock_correction=args.clock_correction,
        clock_bound=args.clock_bound, domain=args.domain, discovery=args.discovery,
        static_peers=args.static_peers, allow_large=args.allow_large,
        check_after=not (args.no_report or args.no_record), start=not args.prepare_only)


def main(argv: list[str] | None = None) -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _early_signal)
    args = parse_args(argv)
    if args.host is not None or args.scenario is None:
        return _host(args)
    try:
        prepared = prepare(options_of(args))
    except BringupError as exc:
        for problem in exc.problems:
            print(f"error: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    plan = prepared.plan
    print(f"run directory: {plan.run_dir}", file=sys.stderr)
    if args.prepare_only:
        if args.hosts is not None:
            from fleet_bringup.hosts import host_names

            names = host_names(prepared.setup.host_of or {})
            print(f"prepared {len(plan.nodes)} nodes on hosts {', '.join(names)}; copy {plan.run_dir} to every "
                  "machine and start each host's share there with\n"
                  + "".join(f"  run --host {h} --run-dir {plan.run_dir}\n" for h in names)
                  + f"then collect and check: check {plan.run_dir} --parts <each machine's copy>", file=sys.stderr)
            return 0
        print(f"prepared {len(plan.nodes)} nodes; start them with\n"
              f"  ros2 launch fleet_bringup fleet.launch.py run_dir:={plan.run_dir}", file=sys.stderr)
        return 0
    from fleet_bringup.domain_lock import DomainBusyError, DomainLock

    try:
        lock = DomainLock(args.domain)
    except DomainBusyError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    from fleet_bringup.session import run_supervised

    try:
        return run_supervised(prepared, domain=lock.domain, say=_say, quiet=args.quiet, early_signals=EARLY_SIGNAL,
                              report=not args.no_report)
    finally:
        for problem in prepared.setup.close():
            print(f"error: {problem}", file=sys.stderr)
        lock.release()


def _host(args: argparse.Namespace) -> int:
    """run --host NAME --run-dir R: this host's share of a run prepared for a hosts file."""
    from fleet_bringup.host_run import HostRunError, load_share, run_host

    if args.host is None or args.run_dir is None or args.scenario is not None:
        print("error: give a scenario, or --host NAME --run-dir R (a run prepared with --prepare-only --hosts) "
              "without one", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.start_timeout is not None and not 1 <= args.start_timeout <= 1e6:
        print(f"error: --start-timeout: must lie in [1, 1e6] s, got {args.start_timeout}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        share = load_share(args.run_dir, args.host)
    except (HostRunError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return run_host(share, say=_say, start_timeout=args.start_timeout)


if __name__ == "__main__":
    sys.exit(main())
