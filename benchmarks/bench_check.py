#!/usr/bin/env python3
"""bench_check [RUN_OR_BAG]: wall time of ``check`` on a full recorded run (target: <= 5 s).

Measures ``python scripts/check.py RUN`` end to end (interpreter start,
imports, reading the bag, every invariant, the metrics), median and best of
``--repeat`` runs, and prints the in-process breakdown of one run. Without a
path, or with ``--record``, it first records the full paper example::

    python scripts/run.py scenarios/paper_example.yaml --group all --run-dir /tmp/full --domain 161 --no-report
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

from benchlib import add_domain_argument, hold_domain
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
TARGET_S = 5.0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_check", description=__doc__.split("\n")[0])
    p.add_argument("path", nargs="?", type=Path, default=Path("/tmp/full"), help="run directory or bag (default /tmp/full)")
    p.add_argument("--repeat", type=int, default=3, help="end-to-end runs (default 3)")
    p.add_argument("--record", action="store_true", help="record the full paper example into PATH first if missing")
    add_domain_argument(p)
    args = p.parse_args(argv)
    domain_lock = hold_domain(args)  # noqa: F841 - held while the benchmark runs
    if not args.path.exists():
        if not args.record:
            print(f"bench_check: {args.path} does not exist; record it with --record or:\n  python scripts/run.py "
                  f"scenarios/paper_example.yaml --group all --run-dir {args.path} --domain {args.domain} --no-report",
                  file=sys.stderr)
            return 2
        cmd = [sys.executable, str(ROOT / "scripts" / "run.py"), str(ROOT / "scenarios" / "paper_example.yaml"),
               "--group", "all", "--run-dir", str(args.path), "--domain", str(args.domain), "--no-report", "--quiet"]
        print("recording:", " ".join(cmd), file=sys.stderr, flush=True)
        subprocess.run(cmd, check=True, timeout=3600)

    from fleet_analysis.check import analyse

    rep = analyse(args.path)
    run = rep.run
    print(f"bag {run.bag_path}: {run.steps} steps, {run.bag.message_count} messages, "
          f"{sum(t.bytes for t in rep.topics) / 1e6:.1f} MB serialized; invariants "
          + rep.verdict.headline)
    print("in-process breakdown: " + ", ".join(f"{k} {v:.2f} s" for k, v in rep.timings.items())
          + f"; total {sum(rep.timings.values()):.2f} s")
    walls = []
    for _ in range(max(1, args.repeat)):
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "check.py"), str(args.path)],
                              capture_output=True, text=True, timeout=600)
        walls.append(time.perf_counter() - t0)
        if proc.returncode != 0:
            print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
            return proc.returncode
    med = statistics.median(walls)
    print(f"check wall time (python scripts/check.py {args.path}, end to end): median {med:.2f} s, best "
          f"{min(walls):.2f} s over {len(walls)} runs (target <= {TARGET_S:g} s)")
    return 0 if med <= TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
