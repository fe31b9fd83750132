"""The clocks of a free-running run across hosts: who measures against whom, emulated clock faults, correction.

The shore (the host of ``/fleet_clock``) is the reference: its responder
(fleet_runtime.time_sync_responder) answers every other host's time-sync
requests. On each other host, the host's first process is its time-sync
client (fleet_ros.time_sync) and its other processes follow the client's
estimate: the roles, the host's name, its emulated clock fault and whether
to correct go to each process in its environment (fleet_ros.time_source).
The fleet clock is told which hosts must have an estimate within the bound
before it starts the run, and a recorder that subscribes records the
estimates. The setup is written into the run directory (``clock.yaml``), so
a bring-up that starts one host's processes (on its own machine) gives each
the same environment: ``load_clock_setup(run_dir).env_for(host, child)``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fleet_core.clock_sync import CLOCK_DRIFT_PPM, CLOCK_OFFSET_MS, CLOCK_SETTINGS, ClockShift
from fleet_core.faults import ALL_HOSTS, Fault, host_settings
from fleet_ros.time_source import CORRECTION_ENV, DRIFT_ENV, HOST_ENV, OFFSET_ENV, SYNC_ROLE_ENV, T_REF_ENV
from fleet_ros.time_sync import estimate_topic
from fleet_ros.topics import DIAGNOSTICS

from .processes import Child
from .rundir import RunPlan


#: The clock setup of a prepared run, in its run directory (read by :func:`load_clock_setup`).
CLOCK_FILE = "clock.yaml"


def load_clock_setup(run_dir: Path) -> ClockSetup | None:
    """The clock setup a run directory holds (None: the run has no hosts, or is not free-running)."""
    path = run_dir / CLOCK_FILE
    if not path.is_file():
        return None
    return ClockSetup.from_document(yaml.safe_load(path.read_text(encoding="utf-8")))


@dataclass(frozen=True)
class ClockSetup:
    """The clock roles of one run (see the module docstring)."""

    reference: str
    #: every host but the reference, in the hosts' order
    hosts: tuple[str, ...]
    #: the process that runs each host's time-sync client
    clients: Mapping[str, str]
    shifts: Mapping[str, ClockShift] = field(default_factory=dict)
    correct: bool = True
    #: seconds; 0: a quarter of the control period
    bound_s: float = 0.0
    #: the system time the emulated drifts count from
    t_ref: int = 0
    #: every host on this one machine (network namespaces): each host's true offset is its emulated fault
    emulated: bool = True

    def env_for(self, host: str, child: Child) -> dict[str, str]:
        """The environment of one process on ``host``."""
        role = "reference" if host == self.reference else ("client" if self.clients.get(host) == child.name
                                                           else "follow")
        env = {HOST_ENV: host, SYNC_ROLE_ENV: role, CORRECTION_ENV: "on" if self.correct else "off",
               T_REF_ENV: str(self.t_ref)}
        if host in self.shifts:
            env[OFFSET_ENV] = f"{self.shifts[host].offset_ns / 1e6!r}"
            env[DRIFT_ENV] = f"{self.shifts[host].drift_ppm!r}"
        return env

    def metadata(self, plan: RunPlan) -> dict[str, str]:
        """The bag metadata entries: the bound the check applies, whether the run corrected, the reference."""
        bound_ms = self.bound_s * 1e3 or plan.scenario.control_period * 1e3 / 4
        # emulated hosts share one machine's clock: what each host's clock is off by is known exactly (its
        # emulated fault, else 0), so the check can say how far each estimate is from the truth
        shifts = "; ".join(f"{h}={self.shifts[h].encode() if h in self.shifts else ClockShift().encode()}"
                           for h in self.hosts)
        out = {"clock_bound_ms": f"{bound_ms:g}", "clock_correction": "on" if self.correct else "off",
               "clock_reference": self.reference}
        return {**out, "clock_emulated": shifts} if self.emulated else out

    def to_document(self) -> dict[str, Any]:
        """As written into the run directory (CLOCK_FILE), so a per-host bring-up gives each process its part."""
        return {"reference": self.reference, "hosts": list(self.hosts), "clients": dict(self.clients),
                "shifts": {h: sh.encode() for h, sh in self.shifts.items()}, "correct": self.correct,
                "bound_s": self.bound_s, "t_ref": self.t_ref, "emulated": self.emulated}

    @classmethod
    def from_document(cls, doc: Mapping[str, Any]) -> ClockSetup:
        return cls(str(doc["reference"]), tuple(doc["hosts"]), dict(doc["clients"]),
                   {h: ClockShift.decode(str(t)) for h, t in doc["shifts"].items()}, bool(doc["correct"]),
                   float(doc["bound_s"]), int(doc["t_ref"]), bool(doc["emulated"]))

    def configure(self, plan: RunPlan) -> None:
        """The fleet clock's sync hosts and bound, and the recorder's estimate topics, into their params files;
        the setup itself into CLOCK_FILE."""
        (plan.run_dir / CLOCK_FILE).write_text(yaml.safe_dump(self.to_document(), sort_keys=False), encoding="utf-8")
        _update_params(plan, plan.clock_node.fqn, plan.clock_node.params_file,
                       lambda p: p.update(clock_sync_hosts=list(self.hosts) or [""], clock_bound=float(self.bound_s)))
        rec = next((n for n in plan.nodes if n.executable == "recorder"), None)
        if rec is not None and plan.recorder_runs:
            def add_topics(p: dict[str, Any]) -> None:
                topics = [t for t in p["topics"] if t]
                new = [estimate_topic(h) for h in self.hosts if estimate_topic(h) not in topics]
                p["topics"] = topics + new
                p["types"] = [t for t in p["types"] if t] + [DIAGNOSTICS] * len(new)
            _update_params(plan, rec.fqn, rec.params_file, add_topics)


def _update_params(plan: RunPlan, fqn: str, params_file: str, change: object) -> None:
    path = plan.run_dir / params_file
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    change(doc[fqn]["ros__parameters"])  # type: ignore[operator]
    path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None), encoding="utf-8")


def clock_faults(faults: Sequence[Fault], host_of: Mapping[str, str]) -> dict[str, tuple[float, float]]:
    """host -> (offset ms, drift ppm) of the faults that set its clock (HostSettings of group CLOCK_SETTINGS)."""
    hosts = list(dict.fromkeys(host_of.values()))
    known = [f for f in faults if f.host in hosts or f.host == ALL_HOSTS]  # (an unknown host is named elsewhere)
    return {h: (float(v.get(CLOCK_OFFSET_MS, 0.0)), float(v.get(CLOCK_DRIFT_PPM, 0.0)))
            for h, v in host_settings(known, hosts, CLOCK_SETTINGS).items() if v}


def check_clock_faults(faults: Sequence[Fault], plan: RunPlan, host_of: Mapping[str, str]) -> list[str]:
    """Problems of the run's emulated clock faults: free-running only, and not on the reference host."""
    problems = []
    reference = host_of[plan.clock_node.fqn]
    for host in clock_faults(faults, host_of):
        if plan.mode != "free":
            problems.append(f"a clock fault on host {host}: only with --mode free (lockstep stamps are sim time)")
        if host == reference:
            problems.append(f"a clock fault on host {host}: it holds /fleet_clock, the fleet's reference clock; "
                            "shift the other hosts' clocks instead")
    return problems


def plan_clocks(plan: RunPlan, host_of: Mapping[str, str], children: Sequence[Child], faults: Sequence[Fault], *,
                correct: bool = True, bound_s: float = 0.0) -> ClockSetup:
    """The clock setup of a free-running run on ``host_of``, with the emulated clock faults of ``faults``."""
    reference = host_of[plan.clock_node.fqn]
    hosts = tuple(dict.fromkeys(h for h in host_of.values() if h != reference))
    clients: dict[str, str] = {}
    for c in children:
        clients.setdefault(host_of[c.nodes[0].fqn], c.name)
    now = time.time_ns()
    shifts = {h: ClockShift(round(ms * 1e6), ppm, now) for h, (ms, ppm) in clock_faults(faults, host_of).items()}
    return ClockSetup(reference, hosts, clients, shifts, correct, bound_s, now)
