"""How well the in-band exchange measures each host's clock offset, and what it costs on the link.

Runs the paper example free-running over emulated hosts (``run.py --hosts per-vessel``, network namespaces on
one machine: every host's true offset is its injected ``clock`` fault, else 0) for each link condition asked
for, reads the estimates back from the bag (fleet_analysis.clocks) and prints per host:

* the estimate's error against the true offset while the fleet ran (max and median |error|) and at the end;
* its uncertainty (half the best round trip) and the drift estimate;
* the exchange's traffic on the host's link while the fleet ran: requests and answers (their serialized size
  plus the UDP / RTPS overhead, as the client counts them, between the first and the last estimate of the
  run), in bit/s; and that of the burst before the start.

    python benchmarks/bench_clock_sync.py                       # unconstrained, 5 % loss, 5 % loss + 64 kbit/s
    python benchmarks/bench_clock_sync.py --links none --duration 60
    python benchmarks/bench_clock_sync.py --fault clock:host=vessel_1,offset_ms=-50 --links loss5
    python benchmarks/bench_clock_sync.py --read R          # a finished run (a per-host one, collected), no run

Needs root (network namespaces); run it under the machine's ROS-test lock.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LINKS = {
    "none": [],
    "loss5": ["--fault", "loss:host=all,percent=5"],
    "loss5_64k": ["--fault", "loss:host=all,percent=5", "--fault", "rate:host=all,kbit=64",
                  "--communication", "lean"],
}


def one(links: str, args: argparse.Namespace, work: Path) -> None:
    run_dir = work / links
    cmd = [sys.executable, str(ROOT / "scripts" / "run.py"), str(ROOT / "scenarios" / "paper_example.yaml"),
           "--mode", "free", "--duration", f"{args.duration:g}", "--hosts", "per-vessel", "--group", args.group,
           "--run-dir", str(run_dir), "--no-report", "--quiet", *LINKS[links],
           *(a for f in args.fault for a in ("--fault", f)), *args.extra]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=work)
    if done.returncode != 0:
        print(f"[{links}] run failed ({done.returncode}):\n{done.stderr[-3000:]}")
        return
    report(run_dir, f"[{links}] {' '.join(LINKS[links] + args.fault) or 'unconstrained'}, {args.duration:g} s, "
                    f"--group {args.group}")


def report(run_dir: Path, title: str) -> None:
    """Print the figures of the run recorded in ``run_dir`` (its bag: the estimates as the clients published them)."""
    from fleet_analysis.clocks import host_clocks
    from fleet_bag import open_bag
    from fleet_core.clock_sync import ESTIMATE_TOPIC_PREFIX
    from fleet_ros.time_sync import BURST_PERIOD_S

    bag = open_bag(run_dir / "bag")
    print(f"\n{title}")
    print("  host        |error| max / p50 while running   at the end   uncertainty   drift       exchange traffic"
          " running / burst")
    for rec in host_clocks(bag):
        err = rec.errors_ms()
        running = rec.stamps_s > 0
        counted = []  # (fleet time, bytes out + in so far) of every estimate, as the client counted them
        for _, _, msg in bag.messages([ESTIMATE_TOPIC_PREFIX + rec.host]):
            v = {kv.key: kv.value for s in msg.status for kv in s.values}
            counted.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
                            int(v["bytes_out"]) + int(v["bytes_in"]), int(v["exchanges"])))
        runs = [c for c in counted if c[0] > 0]
        if err is None or len(runs) < 2:
            print(f"  {rec.host:10s} too few estimates while running ({len(runs)})")
            continue
        (t_a, b_a, _), (t_b, b_b, _) = runs[0], runs[-1]
        running_bps = (b_b - b_a) * 8 / (t_b - t_a)
        pre = [c for c in counted if c[0] <= 0]
        burst_bps = pre[-1][1] * 8 / max(1, pre[-1][2]) / BURST_PERIOD_S if pre else float("nan")
        e = np.abs(err[running])
        print(f"  {rec.host:10s}  {e.max():7.3f} / {np.median(e):6.3f} ms ({e.size:3d} estimates)  "
              f"{err[-1]:+7.3f} ms   {rec.uncertainty_ms[-1]:7.3f} ms  {rec.drift_ppm[-1]:+7.1f} ppm  "
              f"{running_bps:6.0f} b/s / {burst_bps / 1e3:.1f} kb/s")
    print("  (the estimates themselves stay on the host's side of the link while the fleet runs: its other "
          "processes and its part of the bag; recorded by subscription they cross it once more)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--links", nargs="+", choices=tuple(LINKS), default=list(LINKS))
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--group", choices=("node", "vessel"), default="vessel")
    p.add_argument("--fault", action="append", default=[], help="extra faults (e.g. clock:...)")
    p.add_argument("--read", type=Path, nargs="+", metavar="RUN_DIR",
                   help="only read these finished runs (e.g. a per-host run collected by check R --parts ...: "
                        "docs/running.md) instead of running any")
    p.add_argument("extra", nargs="*", help="more run.py options (after --)")
    args = p.parse_args()
    if args.read:
        for run_dir in args.read:
            report(run_dir, str(run_dir))
        return 0
    with tempfile.TemporaryDirectory(prefix="bench_clock_") as tmp:
        for links in args.links:
            one(links, args, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
