"""A prepared run started on this machine under the supervisor: hosts, processes, bag verified, run checked.

ROS-free until the supervisor starts. :func:`run_supervised` is what ``run``
does after the one prepare step (fleet_bringup.bringup.prepare): it creates
the emulated hosts (``--hosts``), sets the processes' environment (one place:
:func:`run_environment`), runs the supervisor, merges a recording by parts,
verifies the bag, and runs the offline check and report (fleet_analysis).
Its status is the run's: the supervisor's (1 a node failed, 128+N a signal),
else the bag's verification (1: incomplete), else the check's own status (0
every invariant holds on the whole run, 1 one fails, 3 part of the run was not
checked). The caller prints the lines it hands to ``say`` and always closes
``prepared.setup`` afterwards.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .bringup import Prepared

EXIT_BAD_INPUT = 2
#: the check's status when the bag cannot be checked at all (fleet_analysis: bad input), as the run's
EXIT_UNCHECKABLE = 1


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


def check_run(run_dir: os.PathLike[str] | str) -> int:
    """The offline check and report of a finished run (fleet_analysis.report: report.md, check.json,
    figures); its exit status, 0, 1 or 3 (a bag it cannot read: EXIT_UNCHECKABLE)."""
    from fleet_analysis.report import main as report_main

    status = report_main([str(run_dir)])
    return EXIT_UNCHECKABLE if status == EXIT_BAD_INPUT else status


def run_supervised(prepared: Prepared, *, domain: int, say: Callable[[str], None], quiet: bool = False,
                   early_signals: list[int] | None = None, report: bool = True) -> int:
    """Start the hosts (if any), the supervisor and the nodes; verify and check the bag; the run's status."""
    from .netns import NetworkError, NotPermittedError
    from .parts import merge_parts, recorded_by_parts
    from .supervisor import Supervisor
    from .verify import verify_bag

    plan, children, setup, o = prepared.plan, prepared.children, prepared.setup, prepared.options
    discovery = "SUBNET" if o.hosts is not None else o.discovery
    try:
        hosts_env = setup.start()
    except NotPermittedError as exc:
        say(f"error: {exc}")
        return EXIT_BAD_INPUT
    except NetworkError as exc:
        say(f"error: setting up the hosts failed: {exc}")
        return 1
    for line in setup.describe():
        say(line)
    env = run_environment(os.environ, hosts_env, domain=domain, discovery=discovery, static_peers=o.static_peers)
    inside = setup.watch_prefix()  # multi-host: a shell on the supervisor's host
    say("to watch it from another terminal:\n" + (f"  {inside} bash\n" if inside else "")
        + f"  export ROS_DOMAIN_ID={domain} ROS_AUTOMATIC_DISCOVERY_RANGE={discovery}"
        + (" FASTDDS_BUILTIN_TRANSPORTS=UDPv4" if inside else "")
        + (f" ROS_STATIC_PEERS={o.static_peers}" if o.static_peers else "")
        + "\n  ros2 topic list")
    sup = Supervisor(plan, children=children, env=env,
                     progress=(lambda line: None) if quiet else None, early_signals=early_signals,
                     wrap=setup.wrap, on_poll=setup.driver, link_report=setup.links_message)
    outcome = sup.run()
    for line in setup.measured:
        say(f"link {line}")
    for note in outcome.bag_report:
        say(f"warning: {note}")
    say(("error: " if outcome.status == 1 else "") + outcome.message)
    ok = True
    if recorded_by_parts(plan):
        merged, lines = merge_parts(plan)
        for line in lines:
            say(line)
        ok = merged
    checked = None
    if plan.bag_dir is not None and (plan.bag_dir.exists() or not outcome.interrupted):
        steps_in_bag = min(outcome.completed_steps, sup.recorded_steps)
        ok, lines = verify_bag(plan, steps_in_bag, plan.bag_dir, exact=outcome.status == 0)
        for line in lines:
            say(line)
        if outcome.status == 0 and report:
            checked = check_run(plan.run_dir)  # the offline check and the figures
    if outcome.status != 0:
        return outcome.status
    if not ok:
        return 1
    return checked if checked is not None else 0
