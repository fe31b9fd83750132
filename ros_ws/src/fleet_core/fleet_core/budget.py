"""The size of a run of K steps (series in memory, bag on disk), before it starts: pure arithmetic.

A scenario file is valid for any horizon, but ``duration: 1e9`` is 1e11 steps:
days of run time, terabytes of series and bag. :func:`estimate` computes, from
the scenario alone, the memory the in-process simulator (and the offline check)
holds for the series and the size of the bag a recorded run writes;
:func:`refusals` compares them with what the machine has, figures the caller
reads (fleet_bringup.machine) and passes in. The commands refuse such a run,
printing the estimate, unless asked with ``--allow-large``.

This is about the run's data, for any kind of run. What a distributed run
needs besides (processes, DDS participants, their resident memory) is
fleet_bringup.capacity; the run command checks both in one pre-flight step
(fleet_bringup.preflight).

The per-message bag size is calibrated on the paper example's full bag (31,416
steps, 1,138,784 messages, 128.0 MB: 112 bytes a message with the MCAP record,
its index entry and the chunk overhead).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from .scenario import Scenario

#: Bytes a recorded message takes in the MCAP file (paper example: 128.0 MB / 1,138,784).
BAG_BYTES_PER_MESSAGE = 112
#: float64 values the simulator keeps per step and follower (10 vector series x 3, 2 scalars)
VALUES_PER_FOLLOWER = 10 * 3 + 2
#: Per-step topics per follower: eta, vbar, v, q_eta, q_vbar, alpha, alpha_dot, tau, e1, e2, thetahat.
TOPICS_PER_FOLLOWER = 11
#: No run needs more steps than this (about 1e5 s of sim time at 1 kHz; days of wall time distributed).
MAX_STEPS = 100_000_000
#: Share of the available memory / free disk a run may plan to use.
SHARE = 0.5


@dataclass(frozen=True)
class RunEstimate:
    """The size of a run of ``steps`` steps."""

    steps: int
    series_bytes: int
    bag_bytes: int
    messages: int

    def describe(self) -> str:
        return (f"{_count(self.steps)} steps: about {_size(self.series_bytes)} of memory for the series, "
                f"{_count(self.messages)} messages, a bag of about {_size(self.bag_bytes)}")


#: float64 values per step and follower when the simulator keeps only what the figures need
#: (``simulate(record="metrics")``: eta, tau, q_eta, q_vbar and thetahat).
METRICS_VALUES_PER_FOLLOWER = 4 * 3 + 1


def series_bytes(followers: int, steps: int, record: str = "all") -> int:
    """Memory of the series an in-process run keeps: float64 per value, plus the leader's 6 per step."""
    per = VALUES_PER_FOLLOWER if record == "all" else METRICS_VALUES_PER_FOLLOWER
    return steps * (followers * per + 6) * 8


def estimate(scenario: Scenario, steps: int | None = None) -> RunEstimate:
    """Memory for the series and bag size of a run of ``steps`` (default: the scenario's K)."""
    K = scenario.steps if steps is None else int(steps)
    n = len(scenario.followers)
    sweeps = scenario.graph.jacobi_sweeps()
    per_step_msgs = n * TOPICS_PER_FOLLOWER + 3  # + p0, p0_dot, tick (clock and progress are sparse)
    if not scenario.graph.is_acyclic:
        per_step_msgs += 2 * n * (sweeps - 1)
    series = series_bytes(n, K)
    messages = K * per_step_msgs
    return RunEstimate(K, series, messages * BAG_BYTES_PER_MESSAGE, messages)


def refusals(est: RunEstimate, *, available_memory: int | None = None, bag_dir: Path | None = None,
             free_disk: int | None = None) -> list[str]:
    """Why a run of this size is absurd for this machine ([] if it is not).

    ``available_memory`` [bytes]: the series are held in memory (the simulator; the check
    after a run) and this much is available (None: not held, or not known);
    ``bag_dir``: a bag is written there, on a disk with ``free_disk`` bytes free (None: not known).
    """
    out = []
    if est.steps > MAX_STEPS:
        out.append(f"{_count(est.steps)} steps is more than {MAX_STEPS:,}")
    if available_memory is not None:
        avail = available_memory
        need = est.series_bytes + (est.bag_bytes if bag_dir is not None else 0)
        if need > SHARE * avail:
            out.append(f"the series{' and the bag read back by the check' if bag_dir is not None else ''} "
                       f"need about {_size(need)}, more than half of the {_size(avail)} of memory available")
    if bag_dir is not None:
        free = free_disk
        if free is not None and est.bag_bytes > SHARE * free:
            out.append(f"the bag needs about {_size(est.bag_bytes)}, more than half of the {_size(free)} free "
                       f"on the disk of {bag_dir}")
    return out


def _count(n: int) -> str:
    return f"{n:,}" if n < 10**15 else f"about 10^{len(str(int(n))) - 1}"


def _size(n: int) -> str:
    if n >= 10**21:  # beyond any disk (and, for absurd horizons, beyond a float)
        return f"10^{len(str(int(n))) - 1} B"
    units = ("B", "kB", "MB", "GB", "TB", "PB", "EB")
    e = min(int(math.log(n, 1000)), len(units) - 1) if n >= 1 else 0
    return f"{n / 1000 ** e:.3g} {units[e]}"


def refusal_message(source: str, est: RunEstimate, why: list[str]) -> str:
    """The error a command prints when it refuses a run (exit status 2)."""
    return (f"{source}: a run of this size is absurd for this machine: {est.describe()}\n"
            + "".join(f"  {w}\n" for w in why)
            + "  pass --allow-large to run it anyway")
