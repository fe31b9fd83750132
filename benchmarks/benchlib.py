"""What the benchmarks share: CPU time, resident memory and per-thread CPU of processes.

Read from /proc (Linux), the one source every benchmark of this folder reports
its CPU and memory figures from; no benchmark imports another.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any


def add_domain_argument(parser: argparse.ArgumentParser) -> None:
    """``--domain``: the ROS_DOMAIN_ID of the benchmark's runs (default: a free one, as run.py picks)."""
    parser.add_argument("--domain", type=int, default=None,
                        help="ROS_DOMAIN_ID of the runs (default: a free one in 120..199, locked machine-wide "
                             "for the benchmark's life, as scripts/run.py picks one)")


def hold_domain(args: argparse.Namespace) -> Any:
    """Lock ``args.domain`` machine-wide (a free one when None; it is set) so no test or run of this machine
    shares it; keep the returned lock open while the benchmark runs."""
    from fleet_bringup.domain_lock import DomainLock

    lock = DomainLock(args.domain)
    args.domain = lock.domain
    return lock


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def cpu_s(pid: int) -> float:
    """utime + stime of a process and its reaped children [s]."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds (utime + stime) of each kind of thread of a process: python (the main thread and
    any other Python thread), dds.shm, dds.ev, dds.udp (Fast DDS's receive and event threads)."""
    ticks = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            comm = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            fields = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kind = comm.rsplit(".", 1)[0] if comm.startswith("dds.") else "python"
        out[kind] = out.get(kind, 0.0) + (int(fields[11]) + int(fields[12])) / ticks
    return out


class ProcessMonitor:
    """Called by the supervisor once a second: peak RSS and CPU per process, and CPU samples
    (step, CPU by process and thread kind, this process included) for the CPU per step while stepping."""

    def __init__(self) -> None:
        self.peak: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.samples: list[tuple[int, dict[tuple[str, str], float]]] = []

    def __call__(self, sup: Any) -> None:
        sample: dict[tuple[str, str], float] = {}
        for name, pid in [("supervisor", os.getpid()), *sup.pids().items()]:
            if name != "supervisor":
                self.peak[name] = max(self.peak.get(name, 0.0), rss_mb(pid))
                self.cpu[name] = cpu_s(pid)
            for kind, seconds in thread_cpu_s(pid).items():
                sample[(name, kind)] = seconds
        self.samples.append((int(sup.current_step), sample))

    def cpu_per_step(self, steps: int) -> tuple[float, dict[str, float], dict[str, float]] | None:
        """(total, by process, by thread kind) CPU [s] per step between 15 % and 85 % of the run
        (start-up and shut-down excluded); None when the run was too short for two samples there."""
        inside = [(k, s) for k, s in self.samples if 0.15 * steps <= k <= 0.85 * steps]
        if len(inside) < 2 or inside[-1][0] == inside[0][0]:
            return None
        (k0, a), (k1, b) = inside[0], inside[-1]
        n = k1 - k0
        by_proc: dict[str, float] = {}
        by_kind: dict[str, float] = {}
        for key, seconds in b.items():
            d = (seconds - a.get(key, 0.0)) / n
            by_proc[key[0]] = by_proc.get(key[0], 0.0) + d
            by_kind[key[1]] = by_kind.get(key[1], 0.0) + d
        return sum(by_proc.values()), by_proc, by_kind
