#!/usr/bin/env python3
"""Benchmark of the free-running mode (issue figures; not a test).

For each grouping it runs the scenario free-running in real time with
recording on, samples the CPU time and memory of every process once a second,
checks the bag (scripts/check.py) and prints: tracking RMS / max after the
transient against the lockstep run, each node's period jitter and deadline
misses, the age of every input kind at use, q messages and bytes actually
sent, CPU per process, and the issue's targets (met or not).

    python benchmarks/bench_free.py                           # full paper horizon, per node and per vessel
    python benchmarks/bench_free.py --duration 60 --groups vessel --publish every_step
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from benchlib import ProcessMonitor

#: The issue's targets, per vessel grouping.
TARGET_P99_AGE_MS = 5.0
TARGET_MISSES = 0.001
TARGET_RMS_RATIO = 1.5
TARGET_Q_ETA_SHARE = 0.10


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", type=Path, default=Path(__file__).parent.parent / "scenarios" / "paper_example.yaml")
    ap.add_argument("--duration", type=float, help="fleet time [s] (default: the scenario's, 100 pi for the paper)")
    ap.add_argument("--groups", nargs="+", default=["node", "vessel"], choices=("node", "vessel", "all"))
    ap.add_argument("--publish", choices=("on_change", "every_step"), default="on_change")
    ap.add_argument("--recording", choices=("subscriber", "parts"), default="subscriber",
                    help="how the bag is recorded (run.py --recording)")
    ap.add_argument("--derived", choices=("on", "off"), default="on",
                    help="publish the derived values e1, e2, thetahat, v (run.py --[no-]publish-derived)")
    ap.add_argument("--domain", type=int, default=230)
    ap.add_argument("--window-start", type=float, default=50.0)
    args = ap.parse_args()

    from fleet_analysis.check import analyse_free_run
    from fleet_analysis.free_measures import percentiles
    from fleet_analysis.free_report import format_free
    from fleet_core.scenario import load_scenario
    from fleet_bringup.parts import merge_parts
    from fleet_bringup.rundir import prepare_run
    from fleet_bringup.supervisor import Supervisor

    scenario = load_scenario(args.scenario)
    if args.duration:
        scenario = scenario.with_duration(args.duration)
    scenario = scenario.with_free_running(scenario.free_running.with_overrides(publish=args.publish))
    scenario = scenario.with_publish_derived(args.derived == "on")
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    os.environ.update(ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    status = 0
    with tempfile.TemporaryDirectory(prefix="fleet-bench-free-") as tmp:
        for group in args.groups:
            plan = prepare_run(scenario, Path(tmp) / group, mode="free", record=True, recording=args.recording)
            monitor = ProcessMonitor()
            peak, cpu = monitor.peak, monitor.cpu
            sup = Supervisor(plan, grouping=group, env=env, progress=lambda line: None, monitor=monitor)
            outcome = sup.run()
            merged, lines = merge_parts(plan) if args.recording == "parts" else (True, [])
            if outcome.status != 0 or not merged:
                print(f"{group}: run failed: {outcome.message}\n" + "\n".join(lines))
                return 1
            rep = analyse_free_run(plan.run_dir, window_start=args.window_start)
            dur = rep.run.stop_ns / 1e9
            print(f"=== group {group}: {scenario.name}, {dur:.1f} s free-running, publish {args.publish}, "
                  f"{os.cpu_count()} cores, recording on ({args.recording}), derived values {args.derived}")
            print(format_free(rep))
            print("CPU per process [% of one core over the run] and peak RSS [MB]: "
                  + ", ".join(f"{k} {100 * v / outcome.stepping_s:.0f} % {peak.get(k, 0):.0f} MB"
                              for k, v in sorted(cpu.items(), key=lambda kv: -kv[1])))
            p99 = max(percentiles(a / 1e6)["p99"] for a in rep.ages["message"].values() if len(a))
            p99_info = {k: percentiles(v / 1e6)["p99"] for k, v in rep.ages["information"].items()}
            fresh = [k for k in rep.ages["message"] if k not in rep.ages["information"]]
            p99_fresh = max(percentiles(rep.ages["message"][k] / 1e6)["p99"] for k in fresh)
            misses = max(t.miss_fraction for t in rep.timing)
            ratio = max(d["rms_ratio"] for d in rep.tracking.values())
            q_eta = max(c["q_eta_messages"] / c["samples"] for c in rep.quantizer_counts.values())
            print("targets:")
            print(f"  p99 input age < {TARGET_P99_AGE_MS} ms: every-tick inputs (alpha, p0) {p99_fresh:.2f} ms, "
                  f"q information {max(p99_info.values()):.2f} ms, any message {p99:.2f} ms "
                  f"-> {'met' if max(p99_fresh, *p99_info.values()) < TARGET_P99_AGE_MS else 'NOT met'}")
            print(f"  deadline misses < {100 * TARGET_MISSES:g} %: worst node {100 * misses:.3f} % "
                  f"-> {'met' if misses < TARGET_MISSES else 'NOT met'}")
            print(f"  tracking RMS within {TARGET_RMS_RATIO}x of lockstep: worst ratio {ratio:.3f} "
                  f"-> {'met' if ratio <= TARGET_RMS_RATIO else 'NOT met'}")
            print(f"  q(eta) messages <= {100 * TARGET_Q_ETA_SHARE:g} % of ticks: worst {100 * q_eta:.1f} % "
                  f"-> {'met' if q_eta <= TARGET_Q_ETA_SHARE else 'NOT met'}")
            print(f"  check covers the whole run and passes: {rep.verdict.headline} "
                  f"-> {'met' if rep.verdict.complete and rep.exit_code == 0 else 'NOT met'}")
            status = max(status, rep.exit_code)
    return status


if __name__ == "__main__":
    sys.exit(main())
