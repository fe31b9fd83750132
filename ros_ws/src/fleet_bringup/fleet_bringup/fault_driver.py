"""The fault driver: the supervisor's per-turn hook that applies the timed faults of a run.

A kill in lockstep is cut between two steps: the lockstep is held before
step k = ceil(at / T) (at least 1) until every node has finished step k - 1,
the recorder holds all of it and the resume values are in, then the node's
process gets SIGKILL. With ``--respawn`` a controller or quantizer is started
again at once, resumed from its last published values
(fleet_bringup.resume_tracker), so a lockstep run with a kill and a respawn
stays bit-identical to the in-process simulator. Free-running, a kill
happens at its fleet time (there is no barrier to cut at).

A window fault (a partition takes the host's link down and up again; the
leader's silence is SIGSTOP / SIGCONT of its process) is begun and ended by
the handler of its action (fleet_bringup.fault_actions). Free-running, the loss
and rate limits of the links (fleet_bringup.link_faults) are applied here
too, at fleet time 0.
"""

from __future__ import annotations

import math
import os
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from fleet_core.faults import Fault, KillProcess
from fleet_core.timing import RunMode

from .fault_actions import child_of, handler_of
from .processes import Child, activate_spare
from .link_faults import LinkSetup
from .netns import FleetNetwork, NetworkError
from .rundir import RunPlan, _write_params

if TYPE_CHECKING:
    from .resume_tracker import ResumeTracker
    from .supervisor import Supervisor


@dataclass
class _Window:
    fault: Fault
    ends_wall: float | None = None  # set when started
    done: bool = False


@dataclass
class _Kill:
    fault: Fault
    step: int
    done: bool = False
    spare: Child | None = None  # --respawn: the process started ahead that becomes the node (fleet_ros.spare)


class FaultDriver:
    """Supervisor hook (``on_poll``) that runs the timed faults; see the module docstring.

    It is called with the supervisor, its step master (the lockstep node, or the fleet clock
    free-running) and the executor; a returned string fails the run."""

    def __init__(self, plan: RunPlan, faults: Sequence[Fault], *, net: FleetNetwork | None, respawn: bool,
                 log: Callable[[str], None] | None = None, link: LinkSetup | None = None) -> None:
        self.plan = plan
        self.link = link  # free-running: loss and rate still to apply at fleet time 0
        self.T = plan.scenario.control_period
        self.net = net
        self.respawn = respawn
        self.windows = [_Window(f) for f in faults if f.action.window]
        self.kills = sorted((_Kill(f, max(1, math.ceil(f.at / self.T - 1e-9))) for f in faults
                             if isinstance(f.action, KillProcess)), key=lambda k: k.step)
        self.events: list[str] = []
        self.log: Callable[[str], None] = log or (lambda line: None)
        self.tracker: ResumeTracker | None = None
        self.respawns = 0
        self._t0 = time.monotonic()

    def note(self, text: str) -> None:
        line = f"fault [{time.monotonic() - self._t0:6.1f} s]: {text}"
        self.events.append(line)
        self.log(line)

    @property
    def free(self) -> bool:
        return self.plan.mode == RunMode.FREE

    def run_time(self, master: Any) -> float:
        """The run's time [s]: sim time of the step about to start, or fleet time (-1 before the start)."""
        if self.free:
            return master.fleet_now() / 1e9 if master.started else -1.0
        return float(master.next_tick * self.T)

    def where(self, master: Any) -> str:
        return f"at fleet time {self.run_time(master):.2f} s" if self.free else f"at step {master.next_tick}"

    def __call__(self, sup: Supervisor, lockstep: Any, executor: Any) -> str | None:
        if self.tracker is None and self.kills and self.respawn:
            from .resume_tracker import ResumeTracker  # rclpy: only once the run is on

            self.tracker = ResumeTracker(self.plan, [k.fault.node for k in self.kills])
            executor.add_node(self.tracker)
            # one spare per kill, started with the run (before the fleet's start: the imports cost the run no
            # sample): the respawn then costs no interpreter start and no imports (fleet_ros.spare)
            for k in self.kills:
                victim = child_of(sup.children, k.fault.node)
                if victim is not None:
                    k.spare = sup.start_spare(victim)
        pending = [k for k in self.kills if not k.done]
        if not self.free:
            lockstep.hold_at = pending[0].step if pending else None
        now_t = self.run_time(lockstep)
        # free-running: once /fleet/start is out (every node discovered, first samples exchanged), before
        # fleet time 0, so that changing the qdiscs costs no sample of the run
        if self.link is not None and self.link.pending and (not self.free or lockstep.started):
            try:
                self.link.apply()
            except NetworkError as exc:
                return f"fault: setting the link faults failed: {exc}"
            self.note(f"loss and rate limits on the links from now on ({self.where(lockstep)})")
        wall = time.monotonic()
        for w in self.windows:
            if w.done:
                continue
            if w.ends_wall is None and now_t >= w.fault.start:
                w.ends_wall = wall + (w.fault.end - w.fault.start)
                self._window(sup, lockstep, w.fault, begin=True)
            elif w.ends_wall is not None and wall >= w.ends_wall:
                w.done = True
                self._window(sup, lockstep, w.fault, begin=False)
        if pending and self.free:
            k = pending[0]
            if now_t >= k.fault.at:  # free-running: no barrier to cut at; the sea does not wait
                return self._kill(sup, k, lockstep)
        elif pending:
            k = pending[0]
            # the cut: every node is done with step k - 1 and the recorder holds it all (what the
            # victim published but the recorder has not received yet would die with it); recorded by
            # parts, the victim's part holds all it published already
            if (lockstep.next_tick == k.step and lockstep.step_complete(k.step - 1)
                    and (not self.plan.recorder_runs or lockstep.recorded >= k.step - 1)):
                return self._kill(sup, k, lockstep)
        return None

    def _window(self, sup: Supervisor, lockstep: Any, f: Fault, *, begin: bool) -> None:
        handler = handler_of(f)  # by the fault's action (fleet_bringup.fault_actions)
        what = handler.begin(f, sup, self.net) if begin else handler.end(f, sup, self.net)
        self.note(f"{what} {self.where(lockstep)}")

    def _kill(self, sup: Supervisor, k: _Kill, master: Any) -> str | None:
        resume: dict[str, Any] | None = None
        if self.respawn:
            assert self.tracker is not None
            resume = self.tracker.resume_parameters(k.fault.node, None if self.free else k.step)
            if resume is None:
                return None  # its last values are not in yet: (stay held and) ask again next turn
        child = child_of(sup.children, k.fault.node)
        k.done = True
        if child is None or child.proc is None or child.proc.poll() is not None:
            return f"fault: cannot kill {k.fault.node}: its process is not running"
        os.killpg(child.proc.pid, signal.SIGKILL)
        child.proc.wait(timeout=30)
        if self.free and self.tracker is not None:  # into the bag: the check shows the node down from here
            self.tracker.killed(k.fault.node, master.fleet_now())
        self.note(f"killed {k.fault.node} (process {child.name}, pid {child.proc.pid}) "
                  + (self.where(master) if self.free else f"before step {k.step}"))
        if resume is not None:
            self.respawns += 1
            path = self.plan.run_dir / "params" / "resume" / f"{child.name}.{self.respawns}.yaml"
            path.parent.mkdir(exist_ok=True)
            _write_params(path, k.fault.node, resume)
            args = ["--params-file", str(path)]
            spare = k.spare
            how = "its spare"
            if spare is not None and activate_spare(child, spare, args):
                sup.spares.remove(spare)
            else:  # no spare, or it died: a new process
                how = "a new process"
                sup.start_child(child, args)
            self.note(f"respawned {k.fault.node} (pid {child.proc.pid}, {how}) resumed with "
                      + ", ".join(f"{n} = {v}" for n, v in resume.items()))
        return None
