"""What a run of K steps will cost this machine, before it starts.

A scenario file is valid for any horizon, but ``duration: 1e9`` is 1e11 steps:
days of run time, terabytes of series and bag. :func:`estimate` computes, from
the scenario alone, the memory the in-process simulator (and the offline check)
holds for the series and the size of the bag a recorded run writes;
:func:`refusals` compares them with what the machine has. The commands refuse
such a run, printing the estimate, unless asked with ``--allow-large``.

The per-message bag size is calibrated on the paper example's full bag (31,416
steps, 1,138,784 messages, 128.0 MB: 112 bytes a message with the MCAP record,
its index entry and the chunk overhead).
"""

from __future__ import annotations

import math
import os
import shutil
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


def refusals(est: RunEstimate, *, memory: bool = True, bag_dir: Path | None = None) -> list[str]:
    """Why a run of this size is absurd for this machine ([] if it is not).

    ``memory``: the series are held in memory (the simulator; the check after a run);
    ``bag_dir``: a bag is written there (its free disk space counts).
    """
    out = []
    if est.steps > MAX_STEPS:
        out.append(f"{_count(est.steps)} steps is more than {MAX_STEPS:,}")
    if memory:
        avail = available_memory()
        need = est.series_bytes + (est.bag_bytes if bag_dir is not None else 0)
        if avail is not None and need > SHARE * avail:
            out.append(f"the series{' and the bag read back by the check' if bag_dir is not None else ''} "
                       f"need about {_size(need)}, more than half of the {_size(avail)} of memory available")
    if bag_dir is not None:
        free = free_disk(bag_dir)
        if free is not None and est.bag_bytes > SHARE * free:
            out.append(f"the bag needs about {_size(est.bag_bytes)}, more than half of the {_size(free)} free "
                       f"on the disk of {bag_dir}")
    return out


def available_memory() -> int | None:
    """MemAvailable of /proc/meminfo [bytes] (None where there is none)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        return None


def free_disk(path: Path) -> int | None:
    """Free bytes on the file system that will hold ``path`` (its nearest existing parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None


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
