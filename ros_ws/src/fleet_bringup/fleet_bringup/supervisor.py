"""The supervisor of a run: hosts the step master, runs the loop that drives the run, stops cleanly.

It hosts the lockstep node itself (or, free-running, the fleet clock: so it
always knows the step), starts every other node as a child process
(fleet_bringup.processes: planned once per run, grouped one node, one vessel
or everything per process), and watches them. It ends the run

* normally, once the lockstep has finished and the recorder holds every step;
* on SIGINT/SIGTERM, after the recorder has caught up with the completed steps;
* with a failure, when a node process dies or no step progresses within the
  timeout, naming the node and showing the tail of its log.

In every case it stops all children (SIGINT, then SIGKILL after a grace
period), so the recorder closes its bag and no process is left behind; the
caller then checks the bag (fleet_bringup.verify): every message of every
completed step must be there.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .fastdds import PROFILE_ENV, use_profile
from .parts import SUPERVISOR_PART, part_env
from .processes import Child, dead_child, loop_nice, plan_children, start_child, start_spare, stop_children
from .rundir import RunPlan

#: The variables of the children's environment that this process's own DDS participant (the step
#: master) takes over for the run: the Fast DDS profile and transports, and the ROS domain and discovery.
PARTICIPANT_ENV = (*PROFILE_ENV, "FASTDDS_BUILTIN_TRANSPORTS", "ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                   "ROS_STATIC_PEERS")


@dataclass
class RunOutcome:
    status: int
    completed_steps: int
    wall_s: float
    message: str
    interrupted: bool = False
    stepping_s: float = 0.0
    bag_report: list[str] = field(default_factory=list)


class Supervisor:
    """Runs one plan; see the module docstring."""

    def __init__(self, plan: RunPlan, *, grouping: str = "node", children: Sequence[Child] | None = None,
                 env: dict[str, str],
                 progress: Callable[[str], None] | None = None,
                 monitor: Callable[["Supervisor"], None] | None = None,
                 early_signals: list[int] | None = None,
                 wrap: Callable[[Child], list[str]] | None = None,
                 on_poll: Callable[["Supervisor", Any, Any], str | None] | None = None,
                 link_report: Callable[[], Any] | None = None) -> None:
        self.plan = plan
        # multi-host runs (fleet_bringup.netns): the argv prefix that starts a child on its host
        self.wrap = wrap
        # faults and respawns (fleet_bringup.fault_driver): called on every turn of the run loop;
        # a returned string fails the run
        self.on_poll = on_poll
        # multi-host runs with link faults: the /fleet/links message (DiagnosticArray, or None), asked for once
        # the fleet has stopped and published before the recorder stops
        self.link_report = link_report
        # the processes, as the caller planned them (run_cli: once, for its checks too), or for ``grouping``
        self.children = list(children) if children is not None else plan_children(
            plan, grouping, nice=loop_nice(plan))
        #: spares still waiting to become a killed node (fleet_ros.spare; started by the fault driver): not
        #: watched (one that died only means a respawn starts afresh), stopped with the children
        self.spares: list[Child] = []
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

    def _how_to_start(self, c: Child) -> dict[str, Any]:
        """The environment, working directory and host prefix of child ``c``'s process."""
        # an outside plant runs where the run was started (relative paths of its command line mean what they
        # meant there); the fleet's nodes in the run directory
        cwd = Path(c.nodes[0].cwd) if c.nodes[0].cwd else self.plan.run_dir
        return {"env": {**self.env, **part_env(self.plan, c.name)}, "cwd": cwd, "wrap": self.wrap}

    def start_child(self, c: Child, extra_args: list[str] | None = None) -> None:
        """Start (or restart, appending to its log) one child; ``extra_args`` follow its argv."""
        start_child(c, **self._how_to_start(c), extra_args=extra_args)

    def start_spare(self, c: Child) -> Child:
        """Start a spare of child ``c`` (same command line, environment and host; fleet_ros.spare)."""
        spare = start_spare(c, **self._how_to_start(c))
        self.spares.append(spare)
        return spare

    def pids(self) -> dict[str, int]:
        """PIDs of the running child processes by process name."""
        return {c.name: c.proc.pid for c in self.children if c.proc is not None and c.proc.poll() is None}

    # --- the run ------------------------------------------------------------------

    def run(self) -> RunOutcome:
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        from rclpy.utilities import try_shutdown

        from fleet_ros.node_main import make_executor, spin_for
        from fleet_ros.recording import close_part, open_part

        # the step master: the lockstep node, or free-running the fleet clock (duck-typed alike)
        MasterNode: Any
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
        lock_params = str(self.plan.run_dir / self.plan.clock_node.params_file)
        # this process's own participant (the step master) in the children's domain, with their Fast DDS
        # profile and transports; the caller's environment is back as it was after the run
        saved_env = {k: os.environ.get(k) for k in (*PARTICIPANT_ENV, "ROS_LOCALHOST_ONLY")}
        os.environ.update({k: self.env[k] for k in PARTICIPANT_ENV if k in self.env})
        if "ROS_LOCALHOST_ONLY" not in self.env:  # deprecated; it would override the discovery range
            os.environ.pop("ROS_LOCALHOST_ONLY", None)
        try:
            rclpy.init(args=["supervisor", "--ros-args", "--params-file", lock_params],
                       signal_handler_options=SignalHandlerOptions.NO)
        except BaseException:
            self._restore_env(saved_env)
            for s, h in old_handlers.items():
                signal.signal(s, h)
            raise
        start = time.monotonic()
        lockstep: Any = None
        executor: Any = None
        links_pub: Any = None
        failure: str | None = None
        stepping = 0.0
        completed = 0
        try:
            # recording by parts: the step master's topics go into the supervisor's own part
            open_part(part_env(self.plan, SUPERVISOR_PART))
            lockstep = MasterNode(node_name=self.plan.clock_node.name, namespace="/")
            links_pub = self._links_publisher(lockstep)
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
                # recording by parts: each process recorded its messages as it published them
                recorded = lockstep.recorded + 1 if self.plan.recorder_runs else completed
                stepping = (time.monotonic() - lockstep.started_wall) if lockstep.started_wall else 0.0
            if (self.plan.mode != "free" and self.stop_signal is not None and self.plan.recorder_runs
                    and failure is None):
                # let the recorder catch up with the steps that did complete
                deadline = time.monotonic() + 10.0
                while lockstep.recorded + 1 < completed and time.monotonic() < deadline:
                    spin_for(executor, 0.05)
                recorded = lockstep.recorded + 1
        finally:
            notes = stop_children([*self.children, *self.spares],
                                  before_recorder=lambda: self._publish_links(links_pub))
            if executor is not None and lockstep is not None:
                executor.remove_node(lockstep)
                lockstep.destroy_node()
            close_part()
            try_shutdown()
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
    def _links_publisher(master: Any) -> Any:
        """The /fleet/links publisher, on the step master from the start (the recorder matches it early)."""
        from diagnostic_msgs.msg import DiagnosticArray

        from fleet_ros.qos import LATCHED_QOS
        from fleet_ros.recording import recorded_publisher
        from fleet_ros.topics import LINKS_TOPIC

        return recorded_publisher(master, DiagnosticArray, LINKS_TOPIC, LATCHED_QOS)

    def _publish_links(self, publisher: Any) -> list[str]:
        """Publish what the links did, and wait (bounded) until the recorder has it; problems as notes."""
        if self.link_report is None or publisher is None:
            return []
        from rclpy.duration import Duration

        try:
            msg = self.link_report()
            if msg is None:
                return []
            publisher.publish(msg)
            if not publisher.wait_for_all_acked(Duration(seconds=5)):
                return ["the links' counters (/fleet/links) were not acknowledged within 5 s: the bag may lack them"]
        except Exception as exc:  # noqa: BLE001 - the children must be stopped whatever happens here
            return [f"the links' counters could not be published: {exc}"]
        return []

    @staticmethod
    def _restore_env(saved: dict[str, str | None]) -> None:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v

    def _dead_child_failure(self, when: str) -> str | None:
        dead = dead_child(self.children)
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
            dead = dead_child(self.children)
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
