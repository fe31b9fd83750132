"""What this machine offers a run: available memory, free disk, the process limit (read, never changed).

The estimates themselves are pure arithmetic elsewhere (fleet_core.budget:
the size of a run; fleet_bringup.capacity: the processes of a distributed
run); the commands read the machine here and pass the figures in.
"""

from __future__ import annotations

import os
import resource
import shutil
from dataclasses import dataclass
from pathlib import Path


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


def available_memory_mb() -> float:
    """MemAvailable of /proc/meminfo [MB] (inf where there is none)."""
    avail = available_memory()
    return float("inf") if avail is None else avail / 2**20


def free_disk(path: Path) -> int | None:
    """Free bytes on the file system that will hold ``path`` (its nearest existing parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return shutil.disk_usage(p).free
    except OSError:
        return None


def process_limit() -> int | None:
    """This user's soft limit on processes (RLIMIT_NPROC; None: unlimited)."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NPROC)
    return None if soft == resource.RLIM_INFINITY else soft


@dataclass(frozen=True)
class Machine:
    """This machine's figures for one run, read once (fleet_bringup.preflight checks against them)."""

    #: MemAvailable [bytes] (None: not known)
    memory: int | None
    #: free bytes where the run directory goes (None: not asked, or not known)
    disk: int | None
    #: the soft process limit (None: unlimited)
    processes: int | None

    @classmethod
    def read(cls, run_dir: Path | None) -> "Machine":
        return cls(available_memory(), free_disk(run_dir) if run_dir is not None else None, process_limit())

    @property
    def memory_mb(self) -> float:
        return float("inf") if self.memory is None else self.memory / 2**20
