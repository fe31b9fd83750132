"""The node processes of a run: which nodes share a process (the grouping), and starting and stopping them.

Every node runs as a child process in its own process group, one node, one
vessel or everything per process (:data:`GROUPINGS`); a process of several
nodes is a fleet_runtime.container. :func:`plan_children` plans the processes
once per run; the supervisor (fleet_bringup.supervisor) starts them, watches
them and stops them: SIGINT, then SIGKILL after a grace period, the recorder
last, so it closes its bag and no process is left behind.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from fleet_ros.priority import set_process_nice
from fleet_ros.registry import LOOP_KINDS, PARENT_DEATH_SIGNAL_ENV, PARENT_PID_ENV, SPARE_ENV, node_module

from .rundir import NodeEntry, RunPlan

GROUPINGS = ("node", "vessel", "all")
#: Node kinds that always run as a process of their own, whatever the grouping: the live view's WebSocket
#: server and its conversions must not take time from a fleet process.
ALONE_KINDS = ("live_view",)
GRACE_S = 10.0


@dataclass
class Child:
    """One node process: its nodes, its command line, its log, and (once started) the process."""

    name: str
    nodes: tuple[NodeEntry, ...]
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    log: IO[bytes] | None = None
    #: free-running, a loop process (an outside plant included): the nice value it runs at, in a session of its
    #: own (not only a process group), whose scheduling group (autogrouping) is then its own to raise
    #: (fleet_ros.priority); 0: neither
    nice: int = 0

    @property
    def own_session(self) -> bool:
        return self.nice != 0

    def tail(self, lines: int = 20) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return "(no log)"
        return "\n".join(text.splitlines()[-lines:]) or "(empty log)"


def loop_nice(plan: RunPlan) -> int:
    """The nice value of the run's loop processes (free-running: free_running.nice; else 0, left alone)."""
    return plan.scenario.free_running.nice if plan.mode == "free" else 0


def plan_children(plan: RunPlan, grouping: str, *, nice: int = 0) -> list[Child]:
    """The processes of a run for a grouping mode; ``nice``: the loop's processes (leader, plants, quantizers,
    controllers, an outside plant) run at it, each in a session of its own (:func:`loop_nice` of the plan)."""
    if grouping not in GROUPINGS:
        raise ValueError(f"grouping: expected one of {GROUPINGS}, got {grouping!r}")
    py = sys.executable
    logs = plan.run_dir / "logs"

    def single(n: NodeEntry) -> Child:
        if n.command is not None:  # an outside plant: its own command line, in the follower's namespace
            argv = [*n.command, "--ros-args", "-r", f"__ns:={n.namespace}"]
        else:
            argv = [py, "-m", node_module(n.executable), "--ros-args", "-r", f"__ns:={n.namespace}",
                    "-r", f"__node:={n.name}", "--params-file", str(plan.run_dir / n.params_file)]
        label = n.fqn.strip("/").replace("/", ".")
        return Child(label, (n,), argv, logs / f"{label}.log")

    def container(label: str, nodes: list[NodeEntry]) -> Child:
        argv = [py, "-m", "fleet_runtime.container"]
        for n in nodes:
            argv += ["--node", f"{n.executable}@{n.fqn}"]
        argv.append("--ros-args")
        for n in nodes:
            argv += ["--params-file", str(plan.run_dir / n.params_file)]
        return Child(label, tuple(nodes), argv, logs / f"{label}.log")

    # recording by parts: the recorder node's params file holds the bag's metadata, but it does not run
    nodes = [n for n in plan.nodes if plan.recorder_runs or n.executable != "recorder"]
    # a process of its own in every grouping: ALONE_KINDS, and an outside plant (it cannot join a container)
    by_itself = [n.executable in ALONE_KINDS or n.command is not None for n in nodes]
    alone = [single(n) for n, own in zip(nodes, by_itself) if own]
    nodes = [n for n, own in zip(nodes, by_itself) if not own]
    if grouping == "node":
        children = [single(n) for n in nodes] + alone
    elif grouping == "all":
        children = [container("all", nodes)] + alone
    else:
        groups: dict[str, list[NodeEntry]] = {}
        for n in nodes:
            groups.setdefault(n.group, []).append(n)
        children = [container(g, ns) if len(ns) > 1 else single(ns[0]) for g, ns in groups.items()] + alone
    for c in children:
        if any(n.executable in LOOP_KINDS or n.command is not None for n in c.nodes):
            c.nice = nice
    return children


def start_child(c: Child, *, env: Mapping[str, str], cwd: Path, wrap: Callable[[Child], list[str]] | None = None,
                extra_args: list[str] | None = None) -> None:
    """Start (or restart, appending to its log) one child; ``extra_args`` follow its argv."""
    if c.log is not None:
        c.log.close()
    c.log = open(c.log_path, "ab" if c.proc is not None else "wb")  # noqa: SIM115 - closed in stop_children
    c.proc = _popen(c, [*c.argv, *(extra_args or [])], env, cwd, wrap, c.log, spare=False)


def _popen(c: Child, argv: list[str], env: Mapping[str, str], cwd: Path, wrap: Callable[[Child], list[str]] | None,
           log: IO[bytes], *, spare: bool) -> subprocess.Popen[bytes]:
    # own process group (killpg; a loop process its own session: Child.own_session); the child itself asks for SIGINT (not SIGKILL, so
    # a recorder still closes its bag) when this process dies, even by SIGKILL
    # (fleet_ros.node_main.die_with_parent): no preexec_fn in a parent with DDS threads
    child_env = dict(env, **{PARENT_DEATH_SIGNAL_ENV: "SIGINT", PARENT_PID_ENV: str(os.getpid())})
    if spare:
        child_env[SPARE_ENV] = "1"
    # multi-host runs: the prefix starts it on its host (ip netns exec execs it: same PID)
    prefix = wrap(c) if wrap is not None else []
    proc = subprocess.Popen(
        [*prefix, *argv], stdin=subprocess.PIPE if spare else subprocess.DEVNULL, stdout=log,
        stderr=subprocess.STDOUT, env=child_env, cwd=cwd,
        start_new_session=c.own_session, process_group=None if c.own_session else 0,
    )
    if c.nice:  # from its first instant (its imports, its discovery), an outside plant's too; a fleet node sets
        # every thread of its own again once it runs (fleet_ros.priority); without the privilege the node says so
        set_process_nice(proc.pid, c.nice)
    return proc


def start_spare(c: Child, *, env: Mapping[str, str], cwd: Path,
                wrap: Callable[[Child], list[str]] | None = None) -> Child:
    """A spare of the running child ``c`` (fleet_ros.spare): its command line, host and log (appended to), started
    now and waiting until :func:`activate_spare` makes it the node."""
    spare = Child(c.name, c.nodes, c.argv, c.log_path, nice=c.nice)
    spare.log = open(c.log_path, "ab")  # noqa: SIM115 - closed in stop_children (by c, once it is the node)
    spare.proc = _popen(c, c.argv, env, cwd, wrap, spare.log, spare=True)
    return spare


def activate_spare(c: Child, spare: Child, extra_args: list[str]) -> bool:
    """Make ``spare`` the process of ``c`` (whose process was killed), its argv followed by ``extra_args``.
    False when the spare is not running (then nothing changed)."""
    if spare.proc is None or spare.proc.poll() is not None or spare.proc.stdin is None:
        return False
    try:
        spare.proc.stdin.write((shlex.join(extra_args) + "\n").encode())
        spare.proc.stdin.close()
    except OSError:  # it died just now
        return False
    if c.log is not None:
        c.log.close()
    c.proc, c.log = spare.proc, spare.log
    spare.proc = spare.log = None
    return True


def dead_child(children: Sequence[Child]) -> Child | None:
    """The first started child that has exited (None: all are running)."""
    for c in children:
        if c.proc is not None and c.proc.poll() is not None:
            return c
    return None


def stop_children(children: Sequence[Child], before_recorder: Callable[[], list[str]] | None = None) -> list[str]:
    """SIGINT every child, the recorder once the others are gone; SIGKILL what outlives its grace period.

    The recorder goes last, with a grace period of its own, so that it
    receives whatever the other nodes published up to their exit and closes
    its bag even when another node was slow to stop. ``before_recorder`` runs
    in between (the links' counters go out then, so the bag holds them);
    its lines join the notes.
    """
    notes: list[str] = []
    recorders = [c for c in children if any(n.executable == "recorder" for n in c.nodes)]
    others = [c for c in children if c not in recorders]
    for group in (others, recorders):
        if group is recorders and before_recorder is not None:
            notes += before_recorder()  # the fleet is down, the recorder still takes messages
        signal_all(group, signal.SIGINT)
        signal_all(group, signal.SIGCONT)  # a stopped process (a silenced leader) must see it
        deadline = time.monotonic() + GRACE_S
        for c in group:
            if c.proc is None:
                continue
            try:
                c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                notes.append(f"{c.name} did not stop within {GRACE_S:g} s of SIGINT: killed")
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                c.proc.wait(timeout=10)
            if c.log is not None:
                c.log.close()
    return notes


def signal_all(children: Sequence[Child], sig: int) -> None:
    """Send ``sig`` to the process group of every running child."""
    for c in children:
        if c.proc is not None and c.proc.poll() is None:
            try:
                os.killpg(c.proc.pid, sig)
            except ProcessLookupError:
                pass
