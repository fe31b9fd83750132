#!/usr/bin/env python3
"""Scaling benchmark: steps/s, real-time factor, CPU per step and peak RSS against N.

For every follower count N (``--sizes``) the base scenario's ``fleet.count``
is set to N (default base: scenarios/fleet_100_tree.yaml, a ternary tree), and
the fleet is run in each grouping (``--groups``): ``inprocess`` (the
fleet_core simulator, in a fresh child process so its peak RSS is its own)
and the distributed lockstep groupings ``node``, ``vessel`` and ``all`` of
scripts/run.py (recording on, as benchmarks/bench_distributed.py). A
configuration that does not fit this machine (fleet_bringup/capacity.py) is
reported as such and not started. Prints one row per (N, grouping), writes
the rows as JSON (``--json``) and a plot of each figure against N (``--plot``).

Distributed runs start ROS nodes: run this inside a private network namespace
(see the README), e.g.

    unshare -n bash -c 'ip link set lo up; export FASTDDS_BUILTIN_TRANSPORTS=UDPv4; \\
        python benchmarks/bench_scale.py --sizes 10 30 --groups inprocess vessel all --steps 500'
    python benchmarks/bench_scale.py --sizes 10 30 100 --groups inprocess   # full horizon, no ROS

``--steps`` caps the distributed runs (default 500: figures are rates, so a
short run measures them); the in-process runs use ``--inprocess-steps``
(default: the scenario's whole horizon, 31,416 steps).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml
from benchlib import add_domain_argument, hold_domain

REPO = Path(__file__).resolve().parents[1]
GROUPS = ("inprocess", "node", "vessel", "all")


def scenario_for(base: Path, n: int) -> Any:
    from fleet_core.scenario import parse_scenario

    with open(base, encoding="utf-8") as fh:
        doc = yaml.safe_load(fh)
    if "fleet" not in doc:
        raise SystemExit(f"error: {base} has no fleet: section to set the count of")
    doc = copy.deepcopy(doc)
    doc["fleet"]["count"] = n
    doc["name"] = f"{doc.get('name', 'fleet')}_n{n}"
    return parse_scenario(doc, source=f"{base} (count {n})")


def inprocess_child(base: Path, n: int, steps: int | None, record: str) -> None:
    """Runs in a fresh interpreter; prints one JSON line."""
    from fleet_core.simulator import simulate

    sc = scenario_for(base, n)
    K = sc.steps if steps is None else steps
    t0, c0 = time.perf_counter(), time.process_time()
    simulate(sc, steps=K, record=record)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"steps": K, "wall_s": wall, "cpu_s": cpu, "peak_rss_mb": rss, "total_rss_mb": rss,
                      "processes": 1, "T": sc.control_period}))


def run_inprocess(base: Path, n: int, steps: int | None, record: str) -> dict[str, Any]:
    argv = [sys.executable, __file__, "--child", str(base), str(n), str(steps or 0), record]
    proc = subprocess.run(argv, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else f"exit {proc.returncode}"}
    row: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return row


def run_distributed(base: Path, n: int, group: str, steps: int, domain: int, tmp: Path) -> dict[str, Any]:
    from benchlib import cpu_s, rss_mb
    from fleet_bringup.rundir import prepare_run
    from fleet_bringup.supervisor import Supervisor
    from fleet_bringup.verify import verify_bag

    sc = scenario_for(base, n)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    plan = prepare_run(sc, tmp / f"{group}-{n}", steps=steps, record=True)
    peak: dict[str, float] = {}
    samples: list[tuple[float, float]] = []  # (time, CPU of every process of the run) while stepping

    def monitor(sup: Supervisor) -> None:
        total = time.process_time()  # the supervisor hosts /lockstep
        for name, pid in sup.pids().items():
            peak[name] = max(peak.get(name, 0.0), rss_mb(pid))
            total += cpu_s(pid)
        samples.append((time.monotonic(), total))

    sup = Supervisor(plan, grouping=group, env=env, progress=lambda line: None, monitor=monitor)
    outcome = sup.run()
    if outcome.interrupted:  # Ctrl-C: the supervisor stopped the nodes; stop the benchmark too
        raise KeyboardInterrupt
    ok, lines = verify_bag(plan, outcome.completed_steps, plan.bag_dir)  # type: ignore[arg-type]
    if outcome.status != 0 or not ok:
        return {"error": f"run failed: {outcome.message} " + " ".join(lines)}
    row: dict[str, Any] = {"steps": steps, "wall_s": outcome.stepping_s, "processes": len(peak) + 1,
                           "peak_rss_mb": max(peak.values(), default=0.0),
                           "total_rss_mb": sum(peak.values()), "T": sc.control_period}
    if len(samples) >= 2 and samples[-1][0] > samples[0][0]:
        # CPU rate while stepping (sampled once a second) times the wall time of one step
        rate = (samples[-1][1] - samples[0][1]) / (samples[-1][0] - samples[0][0])
        row["cpu_s"] = rate * outcome.stepping_s
    return row


def main(argv: list[str] | None = None) -> int:
    args_in = sys.argv[1:] if argv is None else argv
    if args_in[:1] == ["--child"]:
        base, n, steps, record = args_in[1:5]
        inprocess_child(Path(base), int(n), int(steps) or None, record)
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", type=Path, default=REPO / "scenarios" / "fleet_100_tree.yaml",
                    help="scenario with a fleet: section (its count is replaced)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[10, 30, 100], help="follower counts N")
    ap.add_argument("--groups", nargs="+", default=["inprocess"], choices=GROUPS)
    ap.add_argument("--steps", type=int, default=500, help="control steps of each distributed run")
    ap.add_argument("--inprocess-steps", type=int, default=None,
                    help="control steps of each in-process run (default: the whole horizon)")
    ap.add_argument("--record", choices=("all", "metrics"), default="all",
                    help="in-process: record every series (default) or only the metrics' ones")
    add_domain_argument(ap)
    ap.add_argument("--json", type=Path, help="write the rows here")
    ap.add_argument("--plot", type=Path, help="write a PNG of the figures against N here")
    ap.add_argument("--from-json", type=Path, nargs="+", metavar="JSON",
                    help="run nothing: merge the rows of earlier --json files (for --plot / --json)")
    args = ap.parse_args(args_in)
    domain_lock = hold_domain(args)  # noqa: F841 - held while the benchmark runs
    if args.from_json:
        merged: list[dict[str, Any]] = [r for path in args.from_json
                                        for r in json.loads(path.read_text(encoding="utf-8"))]
        for r in merged:
            print(f"{r['N']:>4} {r['grouping']:9} " + (r["error"] if "error" in r else
                  f"{r['steps_per_s']:.0f} steps/s, {r['real_time_factor']:.2f}x real time, "
                  f"{r['cpu_ms_per_step']:.2f} ms CPU/step, peak RSS {r['peak_rss_mb']:.0f} MB"))
        return write_outputs(args, merged)

    rows: list[dict[str, Any]] = []
    print(f"bench_scale: base {args.base.name}, {os.cpu_count()} cores, python {sys.version.split()[0]}; "
          "other load on the machine slows every figure", flush=True)
    header = (f"{'N':>4} {'grouping':9} {'procs':>5} {'steps':>6} {'wall s':>8} {'steps/s':>8} "
              f"{'x real':>7} {'CPU ms/step':>11} {'peak RSS MB':>11} {'sum RSS MB':>10}")
    print(header, flush=True)
    try:
        measure(args, rows)
    except KeyboardInterrupt:
        print("interrupted: the rows measured so far follow", flush=True)
    return write_outputs(args, rows)


def write_outputs(args: argparse.Namespace, rows: list[dict[str, Any]]) -> int:
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    if args.plot:
        plot(rows, args.plot)
        print(f"plot written to {args.plot}")
    return 0


def measure(args: argparse.Namespace, rows: list[dict[str, Any]]) -> None:
    from fleet_bringup.capacity import distributed_need, inprocess_need

    with tempfile.TemporaryDirectory(prefix="fleet-scale-") as tmp:
        for n in args.sizes:
            for group in args.groups:
                base_row: dict[str, Any] = {"N": n, "grouping": group}
                if group == "inprocess":
                    steps = args.inprocess_steps or scenario_for(args.base, n).steps
                    need = inprocess_need(n, steps, args.record)
                else:
                    need = distributed_need(n, group)
                if not need.fits:
                    base_row["error"] = "does not fit this machine: " + "; ".join(need.problems)
                    print(f"{n:>4} {group:9} not started: {base_row['error']}", flush=True)
                    rows.append(base_row)
                    continue
                if group == "inprocess":
                    row = run_inprocess(args.base, n, args.inprocess_steps, args.record)
                else:
                    row = run_distributed(args.base, n, group, args.steps, args.domain, Path(tmp))
                row.update(base_row)
                rows.append(row)
                if "error" in row:
                    print(f"{n:>4} {group:9} failed: {row['error']}", flush=True)
                    continue
                row["steps_per_s"] = row["steps"] / row["wall_s"]
                row["real_time_factor"] = row["steps"] * row["T"] / row["wall_s"]
                cpu_ms = 1e3 * row["cpu_s"] / row["steps"] if "cpu_s" in row else float("nan")
                row["cpu_ms_per_step"] = cpu_ms
                print(f"{n:>4} {group:9} {row['processes']:>5} {row['steps']:>6} {row['wall_s']:>8.1f} "
                      f"{row['steps_per_s']:>8.0f} {row['real_time_factor']:>7.2f} {cpu_ms:>11.2f} "
                      f"{row['peak_rss_mb']:>11.0f} {row['total_rss_mb']:>10.0f}", flush=True)


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = (("steps_per_s", "steps / s"), ("real_time_factor", "real-time factor"),
               ("cpu_ms_per_step", "CPU ms / step"), ("peak_rss_mb", "peak RSS of one process [MB]"))
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for ax, (key, label) in zip(axes.flat, figures):
        for group in GROUPS:
            pts = sorted((r["N"], r[key]) for r in rows if r["grouping"] == group and key in r)
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=group)
        ax.set_xlabel("followers N")
        ax.set_ylabel(label)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("scaling against N (shared 2-core machine)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
