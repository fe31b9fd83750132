"""The supervisor of a run: starts the node processes, drives the lockstep, stops cleanly.

It hosts the lockstep node itself (so it always knows the step), starts every
other node as a child process in its own process group (grouped one node, one
vessel or everything per process), and watches them. It ends the run

* normally, once the lockstep has finished and the recorder holds every step;
* on SIGINT/SIGTERM, after the recorder has caught up with the completed steps;
* with a failure, when a node process dies or no step progresses within the
  timeout, naming the node and showing the tail of its log.

In every case it stops all children (SIGINT, then SIGKILL after a grace
period), so the recorder closes its bag and no process is left behind, and it
then checks the bag: every message of every completed step must be there.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from fleet_ros.registry import PARENT_DEATH_SIGNAL_ENV, PARENT_PID_ENV, node_module

from .fastdds import PROFILE_ENV, use_profile
from .rundir import NodeEntry, RunPlan

GROUPINGS = ("node", "vessel", "all")
GRACE_S = 10.0
DOMAIN_LOCK_DIR = Path(os.environ.get("FLEET_DOMAIN_LOCK_DIR", "/tmp/fleet_domains"))


class RunError(RuntimeError):
    """The run failed; the message says which node and why."""


@dataclass
class Child:
    name: str
    nodes: tuple[NodeEntry, ...]
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    log: IO[bytes] | None = None

    def tail(self, lines: int = 20) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return "(no log)"
        return "\n".join(text.splitlines()[-lines:]) or "(empty log)"


@dataclass
class RunOutcome:
    status: int
    completed_steps: int
    wall_s: float
    message: str
    interrupted: bool = False
    stepping_s: float = 0.0
    bag_report: list[str] = field(default_factory=list)


class DomainLock:
    """Holds an flock on a ROS_DOMAIN_ID so concurrent runs on one machine never share one."""

    def __init__(self, domain: int | None) -> None:
        DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
        candidates = [domain] if domain is not None else list(range(120, 200))
        for d in candidates:
            f = open(DOMAIN_LOCK_DIR / f"{d}.lock", "w")  # noqa: SIM115 - held for the run
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                if domain is not None:
                    # an explicitly chosen domain is the user's call, even if busy here
                    self.domain, self._file = domain, None
                    return
                continue
            self.domain, self._file = d, f
            return
        raise RunError("no free ROS_DOMAIN_ID in 120..199 on this machine")

    def release(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def plan_children(plan: RunPlan, grouping: str) -> list[Child]:
    """The processes of a run for a grouping mode."""
    if grouping not in GROUPINGS:
        raise ValueError(f"grouping: expected one of {GROUPINGS}, got {grouping!r}")
    py = sys.executable
    logs = plan.run_dir / "logs"

    def single(n: NodeEntry) -> Child:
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

    if grouping == "node":
        return [single(n) for n in plan.nodes]
    if grouping == "all":
        return [container("all", list(plan.nodes))]
    groups: dict[str, list[NodeEntry]] = {}
    for n in plan.nodes:
        groups.setdefault(n.group, []).append(n)
    return [container(g, ns) if len(ns) > 1 else single(ns[0]) for g, ns in groups.items()]


class Supervisor:
    """Runs one plan; see the module docstring."""

    def __init__(self, plan: RunPlan, *, grouping: str = "node", env: dict[str, str],
                 progress: Callable[[str], None] | None = None,
                 monitor: Callable[["Supervisor"], None] | None = None,
                 early_signals: list[int] | None = None,
                 wrap: Callable[[Child], list[str]] | None = None,
                 on_poll: Callable[["Supervisor", Any, Any], str | None] | None = None) -> None:
        self.plan = plan
        # multi-host runs (fleet_bringup.netns): the argv prefix that starts a child on its host
        self.wrap = wrap
        # faults and respawns (fleet_bringup.faults): called on every turn of the run loop;
        # a returned string fails the run
        self.on_poll = on_poll
        self.children = plan_children(plan, grouping)
        self.env = dict(env)
        use_profile(self.env, plan.run_dir)  # the run's Fast DDS profile, unless the user named one
        self.progress = progress or (lambda line: print(line, file=sys.stderr, flush=True))
        self.stop_signal: int | None = None
        self.monitor = monitor
        # signals caught by the caller before run() installed its own handlers
        self.early_signals = early_signals if early_signals is not None else []
        self.recorded_steps = 0
        #: lockstep: the step the run is at, as of the last progress line
        self.current_step = 0

    # --- processes ----------------------------------------------------------------

    def _start_children(self) -> None:
        for c in self.children:
            self.start_child(c)

    def start_child(self, c: Child, extra_args: list[str] | None = None) -> None:
        """Start (or restart, appending to its log) one child; ``extra_args`` follow its argv."""
        if c.log is not None:
            c.log.close()
        c.log = open(c.log_path, "ab" if c.proc is not None else "wb")  # noqa: SIM115 - closed in _stop_children
        # own process group (killpg); the child itself asks for SIGINT (not SIGKILL, so
        # a recorder still closes its bag) when this process dies, even by SIGKILL
        # (fleet_ros.node_main.die_with_parent): no preexec_fn in a parent with DDS threads
        env = dict(self.env, **{PARENT_DEATH_SIGNAL_ENV: "SIGINT", PARENT_PID_ENV: str(os.getpid())})
        # multi-host runs: the prefix starts it on its host (ip netns exec execs it: same PID)
        prefix = self.wrap(c) if self.wrap is not None else []
        c.proc = subprocess.Popen(
            [*prefix, *c.argv, *(extra_args or [])], stdin=subprocess.DEVNULL, stdout=c.log,
            stderr=subprocess.STDOUT, env=env, process_group=0, cwd=self.plan.run_dir,
        )

    def pids(self) -> dict[str, int]:
        """PIDs of the running child processes by process name."""
        return {c.name: c.proc.pid for c in self.children if c.proc is not None and c.proc.poll() is None}

    def _dead_child(self) -> Child | None:
        for c in self.children:
            if c.proc is not None and c.proc.poll() is not None:
                return c
        return None

    def _stop_children(self) -> list[str]:
        """SIGINT every child, the recorder once the others are gone; SIGKILL what outlives its grace period.

        The recorder goes last, with a grace period of its own, so that it
        receives whatever the other nodes published up to their exit and closes
        its bag even when another node was slow to stop.
        """
        notes: list[str] = []
        recorders = [c for c in self.children if any(n.executable == "recorder" for n in c.nodes)]
        others = [c for c in self.children if c not in recorders]
        for group in (others, recorders):
            self._signal_all(group, signal.SIGINT)
            self._signal_all(group, signal.SIGCONT)  # a stopped process (a silenced leader) must see it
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

    @staticmethod
    def _signal_all(children: list[Child], sig: int) -> None:
        for c in children:
            if c.proc is not None and c.proc.poll() is None:
                try:
                    os.killpg(c.proc.pid, sig)
                except ProcessLookupError:
                    pass

    # --- the run ------------------------------------------------------------------

    def run(self) -> RunOutcome:
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        from fleet_ros.node_main import make_executor, spin_for

        if self.plan.mode == "free":
            from fleet_runtime.fleet_clock import FleetClockNode as MasterNode
        else:
            from fleet_runtime.lockstep import LockstepNode as MasterNode

        old_handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def on_signal(signum: int, _frame: Any) -> None:
            self.stop_signal = signum

        for s in old_handlers:
            signal.signal(s, on_signal)
        if self.early_signals:
            self.stop_signal = self.early_signals[0]
        lock_params = str(self.plan.run_dir / self.plan.lockstep.params_file)
        # this process's own participant (the step master) with the children's Fast DDS profile;
        # the caller's environment is back as it was after the run
        saved_env = {k: os.environ.get(k) for k in PROFILE_ENV}
        os.environ.update({k: self.env[k] for k in PROFILE_ENV if k in self.env})
        try:
            rclpy.init(args=["supervisor", "--ros-args", "--params-file", lock_params],
                       signal_handler_options=SignalHandlerOptions.NO)
        except BaseException:
            self._restore_env(saved_env)
            for s, h in old_handlers.items():
                signal.signal(s, h)
            raise
        start = time.monotonic()
        lockstep = None
        executor = None
        failure: str | None = None
        stepping = 0.0
        completed = 0
        try:
            lockstep = MasterNode(node_name=self.plan.lockstep.name, namespace="/")
            executor = make_executor()
            executor.add_node(lockstep)
            if self.stop_signal is None:  # interrupted before anything started: start nothing
                self._start_children()
            if self.plan.mode == "free":
                failure = self._drive_free(lockstep, executor, start, spin_for)
                stop_ns = lockstep.stop_ns or 0
                completed = recorded = stop_ns // self.plan.scenario.period_ns
                stepping = (time.monotonic() - lockstep.started_wall) if lockstep.started_wall else 0.0
            else:
                failure = self._drive(lockstep, executor, start, spin_for)
                completed = lockstep.completed_steps
                recorded = lockstep.recorded + 1
                stepping = (time.monotonic() - lockstep.started_wall) if lockstep.started_wall else 0.0
            if (self.plan.mode != "free" and self.stop_signal is not None and self.plan.bag_dir is not None
                    and failure is None):
                # let the recorder catch up with the steps that did complete
                deadline = time.monotonic() + 10.0
                while lockstep.recorded + 1 < completed and time.monotonic() < deadline:
                    spin_for(executor, 0.05)
                recorded = lockstep.recorded + 1
        finally:
            notes = self._stop_children()
            if executor is not None and lockstep is not None:
                executor.remove_node(lockstep)
                lockstep.destroy_node()
            rclpy.try_shutdown()
            for s, h in old_handlers.items():
                signal.signal(s, h)
            self._restore_env(saved_env)
        wall = time.monotonic() - start
        interrupted = self.stop_signal is not None and failure is None
        if failure is not None:
            status = 1
            message = failure
        elif interrupted:
            status = 128 + int(self.stop_signal or 0)
            message = f"interrupted by {signal.Signals(self.stop_signal).name} after {completed} complete steps"  # type: ignore[arg-type]
        elif self.plan.mode == "free":
            status = 0
            message = (f"finished: free-running for {completed * self.plan.scenario.control_period:.2f} s of fleet "
                       f"time in {wall:.1f} s wall ({stepping:.2f} s after the start)")
        else:
            status = 0
            sim = completed * self.plan.scenario.control_period
            message = (f"finished {completed} steps in {wall:.1f} s ({stepping:.2f} s stepping after start-up: "
                       f"{completed / stepping if stepping else 0:.0f} steps/s, "
                       f"{sim / stepping if stepping else 0:.1f}x real time)")
        outcome = RunOutcome(status, completed, wall, message, interrupted, stepping_s=stepping)
        outcome.bag_report = notes
        self.recorded_steps = recorded
        return outcome

    @staticmethod
    def _restore_env(saved: dict[str, str | None]) -> None:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v

    def _dead_child_failure(self, when: str) -> str | None:
        dead = self._dead_child()
        if dead is None:
            return None
        code = dead.proc.returncode if dead.proc else None
        nodes = ", ".join(n.fqn for n in dead.nodes)
        return (f"node process {dead.name} ({nodes}) exited with status {code} {when}; "
                f"last lines of {dead.log_path}:\n{dead.tail()}")

    def _drive_free(self, clock: Any, executor: Any, start: float,
                    spin_for: Callable[[Any, float], None]) -> str | None:
        """Spin until the fleet clock has ended the run, a child dies, or a signal arrives."""
        last_print = 0.0
        horizon = self.plan.steps * self.plan.scenario.control_period
        while not clock.finished:
            spin_for(executor, 0.05)
            if self.stop_signal is not None and clock.stop_ns is None:
                clock.request_stop()  # the nodes stop ticking; the drain delivers the rest
            failed = self.on_poll(self, clock, executor) if self.on_poll is not None else None
            if failed:
                clock.finished = True
                return failed
            failure = self._dead_child_failure(
                f"at fleet time {clock.fleet_now() / 1e9:.2f} s" if clock.started else "before the start")
            if failure is not None:
                clock.finished = True
                return failure
            now = time.monotonic()
            if now - last_print >= 1.0:
                last_print = now
                if self.monitor is not None:
                    self.monitor(self)
                if clock.started and clock.fleet_now() >= 0:
                    t = clock.fleet_now() / 1e9
                    stale = "; ".join(f"{k}: {v}" for k, v in sorted(clock.stale.items()))
                    self.progress(f"fleet t = {t:9.2f} / {horizon:.2f} s   free-running"
                                  + (f"   STALE {stale}" if stale else ""))
                elif not clock.started:
                    self.progress(f"waiting for the nodes: {clock.waiting_for()}")
        if clock.failure:
            named = clock.failure.partition("waiting for")[2]
            hint = [f"last lines of {c.log_path}:\n{c.tail()}" for c in self.children
                    if any(n.fqn in named for n in c.nodes)]
            return "\n".join([clock.failure, *hint])
        return None

    def _drive(self, lockstep: Any, executor: Any, start: float, spin_for: Callable[[Any, float], None]) -> str | None:
        """Spin until the lockstep finishes, a child dies, or a signal arrives."""
        last_print = 0.0
        window: list[tuple[float, int]] = [(start, 0)]
        K = self.plan.steps
        T = self.plan.scenario.control_period
        while not lockstep.finished:
            spin_for(executor, 0.05)
            if self.stop_signal is not None:
                lockstep.finished = True
                return None
            failed = self.on_poll(self, lockstep, executor) if self.on_poll is not None else None
            if failed:
                lockstep.finished = True
                return failed
            dead = self._dead_child()
            if dead is not None:
                lockstep.finished = True
                code = dead.proc.returncode if dead.proc else None
                nodes = ", ".join(n.fqn for n in dead.nodes)
                return (f"node process {dead.name} ({nodes}) exited with status {code} at step "
                        f"{lockstep.next_tick}; last lines of {dead.log_path}:\n{dead.tail()}")
            now = time.monotonic()
            if now - last_print >= 1.0:
                last_print = now
                done = lockstep.next_tick
                self.current_step = done  # for the monitor (benchmarks: CPU per step while stepping)
                if self.monitor is not None:
                    self.monitor(self)
                # real-time factor over the last few seconds, so a new --rate shows at once
                window.append((now, done))
                while len(window) > 2 and now - window[0][0] > 5.0:
                    window.pop(0)
                (t_old, k_old) = window[0]
                rtf = (done - k_old) * T / (now - t_old) if now > t_old else 0.0
                left = (K - done) * T / rtf if rtf > 0 else float("inf")
                self.progress(f"sim t = {done * T:9.2f} / {K * T:.2f} s   step {done:6d} / {K}   "
                              f"{rtf:6.1f}x real time   about {left:5.0f} s left")
        if lockstep.failure:
            stuck = lockstep.failure
            named = stuck.partition("waiting for")[2]
            hint = [f"last lines of {c.log_path}:\n{c.tail()}" for c in self.children
                    if any(n.fqn in named for n in c.nodes)]
            return "\n".join([stuck, *hint])
        return None
