#!/usr/bin/env python3
"""Benchmark of a study on the paper example: points one at a time against side by side.

Writes a study of ``--grid`` x ``--grid`` points (default 10 x 10 = 100) on
scenarios/paper_example.yaml, full horizon (31,416 steps), scaling the gains
C1 and C2 of every follower, and runs it twice in ``--workers`` local
processes (default 2) through ``scripts/study.py``: once with ``--batch 1``
(one point per task) and once with the default batches (points side by side
as NumPy lanes, fleet_analysis.study.run_points). Prints the wall time of
each (and the CPU time of all their processes: the steadier figure on a
loaded machine) and whether the two tables are the same but for ``wall_s``.

    python3 benchmarks/bench_study.py                     # 100 points, 2 processes
    python3 benchmarks/bench_study.py --grid 4 --duration 20   # a quick look
"""

from __future__ import annotations

import argparse
import csv
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]


def _table(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(fh)]


def _children_cpu_s() -> float:
    """User + system CPU of the finished child processes (the study and its workers)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--grid", type=int, default=10, help="values per gain (default 10: 100 points)")
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds per point (default: the scenario's, 100 pi)")
    parser.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    args = parser.parse_args(argv)
    scales = [round(0.5 + 0.25 * i, 4) for i in range(args.grid)]
    study = {
        "name": "gains", "base": str(REPO / "scenarios" / "paper_example.yaml"),
        "set": {} if args.duration is None else {"duration": args.duration},
        "grid": {
            "c1": {"scale": ["followers[*].gains.C1"], "values": scales},
            "c2": {"scale": ["followers[*].gains.C2"], "values": scales},
        },
    }
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "gains.yaml"
        path.write_text(yaml.safe_dump(study), encoding="utf-8")
        print(f"{args.grid * args.grid} points of the paper example, duration "
              f"{'100 pi' if args.duration is None else args.duration} s, {args.workers} processes")
        tables = []
        for label, extra in (("one point at a time (--batch 1)", ["--batch", "1"]),
                             ("side by side (default batches)", [])):
            out = Path(tmp) / ("one" if extra else "batched")
            cmd = [sys.executable, str(REPO / "scripts" / "study.py"), str(path), "--out", str(out),
                   "--workers", str(args.workers), "--quiet", *extra]
            t0, c0 = time.perf_counter(), _children_cpu_s()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            wall, cpu = time.perf_counter() - t0, _children_cpu_s() - c0
            print(f"  {label}: {wall:.1f} s wall, {cpu:.1f} s CPU of all its processes")
            tables.append(_table(out / "gains.csv"))
        print("  tables equal but for wall_s: " + ("yes" if tables[0] == tables[1] else "NO"))
    return 0 if tables[0] == tables[1] else 1


if __name__ == "__main__":
    sys.exit(main())
