"""run's --hosts, --fault, --respawn and --unlimited-shore options, bundled so run only calls four methods.

``HostsAndFaults.check()`` (before anything starts: problems are bad input,
exit 2), ``start()`` (namespaces, links, metadata; the supervisor joins its
host; returns the environment the hosts' processes need), ``wrap`` /
``driver`` (the supervisor's hooks) and ``close()`` (always: every namespace,
link and rule goes).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from fleet_core.faults import Fault
from fleet_ros.host_namespace import MACHINE_NETNS_ENV, NETNS_ENV

from . import hosts as hosts_mod
from .fastdds import PROFILE_ENV, link_profile, write_profile
from .clock_setup import ClockSetup, check_clock_faults, plan_clocks
from .fault_driver import FaultDriver
from .fault_plan import check_faults, faults_metadata, record_in_metadata
from .link_faults import LinkSetup, apply_link_faults, measure_links
from .netns import DDS_ENV, FleetNetwork, NotPermittedError, check_permitted
from .processes import Child
from .rundir import RunPlan


#: Node kinds whose process joins its host itself (NETNS_ENV) instead of starting inside it (ip netns exec).
JOINS_ITS_HOST = ("live_view",)


class HostsAndFaults:
    """The emulated hosts, the faults and the respawn of one run; see the module docstring.

    ``children``: the run's processes (fleet_bringup.processes.plan_children,
    planned once by the caller and given to the supervisor too); ``grouping``
    names their grouping in the problems.
    """

    def __init__(self, plan: RunPlan, *, children: Sequence[Child], grouping: str, hosts_spec: str | None,
                 faults: Sequence[Fault], respawn: bool, unlimited_shore: bool = False,
                 clock_correction: bool = True, clock_bound: float = 0.0, emulate: bool = True) -> None:
        self.plan = plan
        #: the hosts are emulated here (namespaces: root needed); False for a run prepared for real machines
        self.emulate = emulate
        self.children = tuple(children)
        self.grouping = grouping
        self.hosts_spec = hosts_spec
        self.faults = tuple(faults)
        self.respawn = respawn
        self.unlimited_shore = unlimited_shore
        self.clock_correction = clock_correction
        self.clock_bound = clock_bound
        #: free-running across hosts: the time-sync roles and the emulated clock faults (fleet_bringup.clock_setup)
        self.clocks: ClockSetup | None = None
        self.host_of: dict[str, str] | None = None
        self.net: FleetNetwork | None = None
        self.link: LinkSetup | None = None
        self.driver: FaultDriver | None = None
        #: what the links did, as lines (links_message fills it at the end of the run)
        self.measured: list[str] = []

    @property
    def all_nodes(self) -> list[tuple[str, str]]:
        return [(n.fqn, n.group) for n in (*self.plan.nodes, self.plan.clock_node)]

    def check(self) -> list[str]:
        """Every problem of the options for this plan (nothing is created)."""
        problems: list[str] = []
        children = self.children
        host_names: list[str] | None = None
        if self.hosts_spec is not None:
            try:
                if self.emulate:
                    check_permitted()
                self.host_of = hosts_mod.resolve(self.hosts_spec, self.all_nodes)
            except NotPermittedError as exc:
                return [f"--hosts: {exc}"]
            except hosts_mod.HostsError as exc:
                return [str(exc)]
            host_names = hosts_mod.host_names(self.host_of)
            for c in children:
                on = {self.host_of[n.fqn] for n in c.nodes}
                if len(on) > 1:
                    problems.append(f"--group {self.grouping}: process {c.name} holds nodes on hosts "
                                    f"{', '.join(sorted(on))}; use --group node (one process per node)")
        if self.unlimited_shore and self.hosts_spec is None:
            problems.append("--unlimited-shore: only with --hosts")
        problems += check_faults(self.faults, self.plan, children, hosts=host_names, respawn=self.respawn)
        if self.host_of is not None:
            problems += check_clock_faults(self.faults, self.plan, self.host_of)
        return problems

    def start(self, log: Callable[[str], None] | None = None) -> dict[str, str]:
        """Create the hosts and links, record what was set up, and put this process on its host.

        Returns the environment variables the run's processes need for the hosts (none without
        --hosts): UDPv4 only, discovery on the subnet, the lossy-link Fast DDS profile.
        """
        env: dict[str, str] = {}
        if self.host_of is not None:
            self.net = FleetNetwork(hosts_mod.host_names(self.host_of))
            self.net.create()
            exempt = self.host_of[self.plan.clock_node.fqn] if self.unlimited_shore else None
            self.link = apply_link_faults(self.net, self.faults, exempt_host=exempt)
            env.update(DDS_ENV)
            profile = write_profile(self.plan.run_dir,
                                    link_profile(self.plan.mode, self.plan.scenario.communication.reliability))
            for k in PROFILE_ENV:
                env[k] = str(profile)
        if self.host_of is not None and self.plan.mode == "free":
            self.clocks = plan_clocks(self.plan, self.host_of, self.children, self.faults,
                                      correct=self.clock_correction, bound_s=self.clock_bound)
            self.clocks.configure(self.plan)
        record_in_metadata(self.plan, {**faults_metadata(self.faults, self.host_of, self.link, self.respawn),
                                       **(self.clocks.metadata(self.plan) if self.clocks is not None else {})})
        if self.link is not None and self.plan.mode != "free":
            self.link.apply()  # lockstep: the links are bad from the first packet on
        if self.faults:
            self.driver = FaultDriver(self.plan, self.faults, net=self.net, respawn=self.respawn,
                                      log=log or (lambda line: print(line, file=sys.stderr, flush=True)),
                                      link=self.link)
        if self.net is not None and self.host_of is not None:
            self.net.enter(self.host_of[self.plan.clock_node.fqn])
        return env

    def wrap(self, child: Child) -> list[str]:
        if self.net is None or self.host_of is None:
            return []
        host = self.host_of[child.nodes[0].fqn]
        extra = dict(self.link.env.get(host, {}) if self.link is not None else {})
        if self.clocks is not None:
            extra.update(self.clocks.env_for(host, child))
        if any(n.executable in JOINS_ITS_HOST for n in child.nodes):
            # started on the machine, it joins its host itself once its WebSocket server listens on the
            # machine's side (fleet_ros.host_namespace), so a client on the machine reaches it
            extra[NETNS_ENV] = self.net.netns_path(host)
            home = self.net.home_path()  # this process is on its own host already; the child starts there too
            if home is not None:
                extra[MACHINE_NETNS_ENV] = home
            return ["env", *(f"{k}={v}" for k, v in extra.items())]
        return [*self.net.exec_prefix(host), *(["env", *(f"{k}={v}" for k, v in extra.items())] if extra else [])]

    def watch_prefix(self) -> str:
        """``ip netns exec <ns>`` of the supervisor's host ('' without --hosts)."""
        if self.net is None or self.host_of is None:
            return ""
        return " ".join(self.net.exec_prefix(self.host_of[self.plan.clock_node.fqn]))

    def describe(self) -> list[str]:
        """Lines for the terminal: where everything runs, what the links do."""
        if self.net is None or self.host_of is None:
            return []
        lines = [f"hosts (network namespaces {self.net.switch.rsplit('-', 1)[0]}-*, bridge in {self.net.switch}):"]
        by_host: dict[str, list[str]] = {}
        for fqn, h in self.host_of.items():
            by_host.setdefault(h, []).append(fqn)
        for h, nodes in by_host.items():
            lines.append(f"  {h} {self.net.host(h).address}: {', '.join(nodes)}")
        lines += [f"  link {x}" for x in (self.link.lines if self.link else [])]
        return lines

    def links_message(self) -> Any:
        """What every faulty link did, as the /fleet/links DiagnosticArray (None without link rules).

        Read from the kernel's counters now: the supervisor asks once the fleet
        has stopped, while the namespaces exist. ``measured`` keeps the lines.
        """
        if self.net is None or self.link is None or self.link.applied_at is None:
            return None
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        counts, problems = measure_links(self.net, self.link)
        self.measured = [line for c in counts for line in c.lines()] + [f"warning: {p}" for p in problems]
        msg = DiagnosticArray()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        msg.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name=f"link {c.host}", hardware_id=c.host,
                                       message="; ".join(c.lines()),
                                       values=[KeyValue(key=k, value=v) for k, v in c.values().items()])
                      for c in counts]
        return msg

    def close(self) -> list[str]:
        """Remove every namespace (and with them every link, qdisc and rule); problems as lines."""
        if self.net is None:
            return []
        net, self.net = self.net, None
        return net.close()
