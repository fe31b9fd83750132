"""The processes of a run: will they fit this machine? Checked before anything starts.

Estimates, from the follower count and the grouping alone, what a run's
processes need (processes, DDS participants, their resident memory) and
compares it with what the machine offers (fleet_bringup.machine: MemAvailable,
RLIMIT_NPROC). fleet_core.budget is the other half: the size of the run's
data (series in memory, bag on disk) from its horizon; the run command checks
both in one pre-flight step (fleet_bringup.preflight). The per-process figure is the
resident memory measured for one rclpy node process on the reference machine
(71-85 MB, README "Speed of the distributed system"); the in-process figure
is the recorded series (float64 per value) plus the interpreter.
"""

from __future__ import annotations

from dataclasses import dataclass

from fleet_core.budget import series_bytes

from .machine import available_memory_mb, process_limit

#: distributed_need's default: read this machine's process limit
_READ = -1

#: Resident memory of one node process [MB] (the largest measured, README figures).
MB_PER_PROCESS = 85.0
#: Extra resident memory per node hosted in a shared process [MB] (all-in-one: 110 MB for 11 nodes).
MB_PER_HOSTED_NODE = 4.0
#: The interpreter with numpy, yaml and fleet_core loaded [MB].
MB_INTERPRETER = 60.0
#: Fast DDS picks a participant id per process and domain; the ROS 2 docs ("About
#: Domain ID", participant constraints) put the limit near 120 processes per domain and host.
MAX_PARTICIPANTS = 120
#: Fraction of MemAvailable a run may plan to use (the machine is shared).
MEMORY_SHARE = 0.8


@dataclass(frozen=True)
class Need:
    """What a run needs; ``problems`` says why it does not fit (empty: it fits)."""

    processes: int
    memory_mb: float
    available_mb: float
    problems: tuple[str, ...]

    @property
    def fits(self) -> bool:
        return not self.problems


def distributed_processes(followers: int, grouping: str, record: bool = True) -> tuple[int, int]:
    """(processes, nodes) of a run: 3 nodes per follower, the leader, the recorder, and the
    supervisor process (it hosts /lockstep, or the fleet clock in free-running mode)."""
    nodes = 3 * followers + 1 + (1 if record else 0)
    if grouping == "node":
        return nodes + 1, nodes
    if grouping == "vessel":
        return followers + 1 + (1 if record else 0) + 1, nodes
    if grouping == "all":
        return 2, nodes
    raise ValueError(f"grouping: expected node, vessel or all, got {grouping!r}")


def distributed_need(followers: int, grouping: str, record: bool = True,
                     available_mb: float | None = None, limit: int | None = _READ) -> Need:
    """What the processes of a distributed run need (``available_mb`` None, ``limit`` not given: read this
    machine's memory, process limit; ``limit`` None: unlimited)."""
    procs, nodes = distributed_processes(followers, grouping, record)
    memory = procs * MB_PER_PROCESS + nodes * MB_PER_HOSTED_NODE
    avail = available_memory_mb() if available_mb is None else available_mb
    problems: list[str] = []
    if procs - 1 > MAX_PARTICIPANTS:  # the supervisor's own participant counted in
        problems.append(f"{procs} processes ({grouping} grouping, {followers} followers) exceed the "
                        f"~{MAX_PARTICIPANTS} DDS participants one domain holds on one host; "
                        f"use --group vessel or --group all")
    soft = process_limit() if limit == _READ else limit
    if soft is not None and procs > soft:
        problems.append(f"{procs} processes exceed this user's process limit ({soft})")
    if memory > MEMORY_SHARE * avail:
        problems.append(f"needs about {memory:,.0f} MB of memory ({procs} processes of ~{MB_PER_PROCESS:.0f} MB), "
                        f"{avail:,.0f} MB are available")
    return Need(procs, memory, avail, tuple(problems))


def inprocess_need(followers: int, steps: int, record: str = "all",
                   available_mb: float | None = None) -> Need:
    """Memory of an in-process run: its series (fleet_core.budget.series_bytes) plus the interpreter."""
    memory = MB_INTERPRETER + series_bytes(followers, steps, record) / 2**20
    avail = available_memory_mb() if available_mb is None else available_mb
    problems: tuple[str, ...] = ()
    if memory > MEMORY_SHARE * avail:
        problems = (f"recording {followers} followers over {steps} steps needs about {memory:,.0f} MB, "
                    f"{avail:,.0f} MB are available",)
    return Need(1, memory, avail, problems)
