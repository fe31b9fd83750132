"""The run command's pre-flight: every reason this machine refuses a run, found before anything is written.

Two checks, in this order, on figures read once from this machine before
either (fleet_bringup.machine.Machine): the run's processes (fleet_bringup.capacity: processes, DDS participants,
their memory) and the size of its data (fleet_core.budget: series in memory
for the check after the run, the bag on disk).
"""

from __future__ import annotations

from pathlib import Path

from fleet_core.budget import estimate, refusal_message, refusals
from fleet_core.scenario import Scenario

from .capacity import distributed_need
from .machine import Machine


def preflight(scenario: Scenario, steps: int, *, source: str, grouping: str, record: bool, check_after: bool,
              run_dir: Path, processes: bool = True, size: bool = True) -> list[str]:
    """Every refusal of this run, as error messages ([]: it may start).

    ``record``: a bag is written into ``run_dir``; ``check_after``: the offline check reads the
    series back after the run; ``processes`` / ``size``: check the processes (not for
    --prepare-only) / the size of the data (not with --allow-large); ``source`` names the
    scenario in the message.
    """
    out: list[str] = []
    bag_dir = run_dir if record else None
    machine = Machine.read(bag_dir if size else None)
    if processes:
        need = distributed_need(scenario.N, grouping, record=record, available_mb=machine.memory_mb,
                                limit=machine.processes)
        out += [f"this run does not fit this machine: {problem}" for problem in need.problems]
    if size:
        est = estimate(scenario, steps)
        why = refusals(est, available_memory=machine.memory if check_after else None, bag_dir=bag_dir,
                       free_disk=machine.disk)
        if why:
            out.append(refusal_message(source, est, why))
    return out
