"""What each fault action does in a run: one handler per action type of fleet_core.faults, in one table.

A fault kind (fleet_core.faults.FAULT_KINDS) names a declarative action; the
run dispatches on the action's type through :data:`HANDLERS`, never on the
kind's name, so a new kind with an existing action needs nothing here. A
handler checks a fault against the run before anything starts
(:meth:`Handler.check`, fleet_bringup.fault_plan) and, for a window action,
begins and ends it (:meth:`Handler.begin`, :meth:`Handler.end`, called by
fleet_bringup.fault_driver at the run's time). Host settings are read
before the start by the part of the bring-up their group names
(fleet_bringup.link_faults: ``link`` and ``environment``); a kill is cut
between steps by the fault driver.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fleet_core.faults import ALL_HOSTS, Action, Fault, HostSettings, KillProcess, LinkDown, StopProcess
from fleet_ros.topics import CONTROLLER_NODE, QUANTIZER_NODE

from .processes import Child
from .rundir import RunPlan

if TYPE_CHECKING:
    from .netns import FleetNetwork
    from .supervisor import Supervisor

#: The nodes --respawn can resume (fleet_bringup.resume_tracker).
RESPAWNABLE = (CONTROLLER_NODE, QUANTIZER_NODE)


@dataclass(frozen=True)
class RunContext:
    """What a fault is checked against: the plan, its processes, the emulated hosts (None: none), --respawn."""

    plan: RunPlan
    children: Sequence[Child]
    hosts: Sequence[str] | None
    respawn: bool


def child_of(children: Sequence[Child], fqn: str) -> Child | None:
    """The process that holds node ``fqn`` (None: no such node)."""
    for c in children:
        if any(n.fqn == fqn for n in c.nodes):
            return c
    return None


class Handler:
    """One action's part in a run (the base: needs nothing, does nothing at the run's time)."""

    def check(self, f: Fault, ctx: RunContext) -> list[str]:
        return []

    def begin(self, f: Fault, sup: Supervisor, net: FleetNetwork | None) -> str:
        """Start a window fault; returns what happened (for the log)."""
        raise NotImplementedError(f"{type(f.action).__name__} is not a window")  # pragma: no cover

    def end(self, f: Fault, sup: Supervisor, net: FleetNetwork | None) -> str:
        raise NotImplementedError(f"{type(f.action).__name__} is not a window")  # pragma: no cover


class _OnHost(Handler):
    """An action on a host's link or processes: the run needs --hosts, and the host must be one of them."""

    def check(self, f: Fault, ctx: RunContext) -> list[str]:
        if ctx.hosts is None:
            return [f"fault '{f.describe()}' needs --hosts (links and hosts exist only between emulated hosts)"]
        if f.host == ALL_HOSTS:
            return [] if f.record.all_hosts else [f"fault '{f.describe()}': a {f.kind} names one host"]
        if f.host not in ctx.hosts:
            return [f"fault '{f.describe()}': no host {f.host!r} (hosts: {', '.join(ctx.hosts)})"]
        return []


class _LinkDown(_OnHost):
    def begin(self, f: Fault, sup: Supervisor, net: FleetNetwork | None) -> str:
        assert net is not None
        net.set_link(f.host, up=False)
        return f"host {f.host} link down ({f.kind})"

    def end(self, f: Fault, sup: Supervisor, net: FleetNetwork | None) -> str:
        assert net is not None
        net.set_link(f.host, up=True)
        return f"host {f.host} link up ({f.kind})"


class _StopProcess(Handler):
    @staticmethod
    def _action(f: Fault) -> StopProcess:
        action = f.action
        assert isinstance(action, StopProcess)
        return action

    def _node(self, f: Fault) -> str:
        return self._action(f).node

    def check(self, f: Fault, ctx: RunContext) -> list[str]:
        child = child_of(ctx.children, self._node(f))
        if child is None or len(child.nodes) > 1:
            return [f"fault '{f.describe()}': the {self._action(f).who} must have its own process (--group node "
                    "or vessel)"]
        return []

    def _signal(self, f: Fault, sup: Supervisor, sig: signal.Signals) -> None:
        child = child_of(sup.children, self._node(f))
        if child is not None and child.proc is not None and child.proc.poll() is None:
            os.killpg(child.proc.pid, sig)

    def begin(self, f: Fault, sup: Supervisor, net: FleetNetwork | None) -> str:
        self._signal(f, sup, signal.SIGSTOP)
        return f"{self._action(f).who} silent (SIGSTOP)"

    def end(self, f: Fault, sup: Supervisor, net: FleetNetwork | None) -> str:
        self._signal(f, sup, signal.SIGCONT)
        return f"{self._action(f).who} resumed (SIGCONT)"


def _quantizer_resumable(plan: RunPlan, fqn: str) -> bool:
    """Whether the quantizer node ``fqn``'s kinds can resume from its last outputs (QuantizerKind.resumable)."""
    ns = fqn.strip("/").rpartition("/")[0]
    return all(s.kind_record.resumable for f in plan.scenario.followers if f.name == ns for s in f.quantizer)


class _KillProcess(Handler):
    def check(self, f: Fault, ctx: RunContext) -> list[str]:
        if f.node not in {n.fqn for n in ctx.plan.nodes}:
            return [f"fault '{f.describe()}': no node {f.node} in this run"]
        problems = []
        child = child_of(ctx.children, f.node)
        name = f.node.rsplit("/", 1)[-1]
        if ctx.respawn and name not in RESPAWNABLE:
            problems.append(f"fault '{f.describe()}': --respawn resumes only controller and quantizer nodes")
        if ctx.respawn and name == QUANTIZER_NODE and not _quantizer_resumable(ctx.plan, f.node):
            problems.append(f"fault '{f.describe()}': --respawn cannot resume this quantizer: its kind's memory "
                            "does not follow from its last published values")
        if ctx.respawn and child is not None and len(child.nodes) > 1:
            problems.append(f"fault '{f.describe()}': the node shares process {child.name} with others; "
                            "use --group node to kill and respawn it alone")
        return problems


#: The handler of each action type of fleet_core.faults (a test checks that every action has one).
HANDLERS: dict[type[Action], Handler] = {
    HostSettings: _OnHost(),
    LinkDown: _LinkDown(),
    StopProcess: _StopProcess(),
    KillProcess: _KillProcess(),
}


def handler_of(f: Fault) -> Handler:
    """The handler of ``f``'s action."""
    return HANDLERS[type(f.action)]
