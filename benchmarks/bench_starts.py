"""Repeated free-running starts (issue 23's targets): how many track and pass their check, and how long the
slowest edge of the graph took to connect before /fleet/start.

Each run is ``run.py SCENARIO --mode free --hosts per-vessel --group node`` (one network namespace per vessel,
one process per node: the setting the issue measured) with its own run directory, checked by run.py itself
(its exit status is its check's); the benchmark then reads ``check --json`` for the connect times, the down
windows of a respawned node and the tracking ratio to lockstep. ``--busy`` keeps one core busy beside every run
(a process of the benchmark's own, ended by its PID). ``--fault``/``--respawn`` pass through, so the same
command counts restarts:

    python benchmarks/bench_starts.py --runs 50 --busy                                  # plain starts
    python benchmarks/bench_starts.py --runs 20 --busy --duration 12 \\
        --fault kill:node=/vessel_1/controller,at=5 --respawn                           # controller restarts

A run "tracks" when its check exits 0 (every invariant over the whole run, the bag complete) and every
follower's RMS |p_i - p0| over the second half is within ``--ratio`` of lockstep's. Needs root (namespaces);
run it under the machine's ROS-test lock.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "benchmarks")]

from benchlib import add_domain_argument, hold_domain  # noqa: E402

RUN_PY = ROOT / "scripts" / "run.py"
CHECK_PY = ROOT / "scripts" / "check.py"
BUSY_LOOP = "while True: pass"


def one_run(k: int, args: argparse.Namespace, work: Path) -> dict[str, object]:
    run_dir = work / f"run_{k:03d}"
    cmd = [sys.executable, str(RUN_PY), str(args.scenario), "--mode", "free", "--duration", f"{args.duration:g}",
           "--hosts", "per-vessel", "--group", "node", "--run-dir", str(run_dir), "--domain", str(args.domain),
           "--quiet", *(a for f in args.fault for a in ("--fault", f))]
    if args.respawn:
        cmd.append("--respawn")
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=args.duration + 240, check=False)
        status, tail = run.returncode, (run.stderr.strip().splitlines() or [""])[-1]
    except subprocess.TimeoutExpired:
        status, tail = None, f"no exit within {args.duration + 240:g} s"
    out: dict[str, object] = {"run": k, "run_exit": status, "last_line": tail}
    check = subprocess.run([sys.executable, str(CHECK_PY), str(run_dir), "--json", "--window-start",
                            f"{args.duration / 2:g}"], capture_output=True, text=True, check=False)
    try:
        doc = json.loads(check.stdout)
    except json.JSONDecodeError:
        out.update(check_exit=check.returncode, tracks=False, why=(check.stderr.strip().splitlines() or ["?"])[-1])
        return out
    ratios = {ns: float(d.get("rms_ratio", math.nan)) for ns, d in (doc.get("tracking") or {}).items()}
    worst = max(ratios.values(), default=math.nan)
    connected = doc.get("connections") or {}
    out.update(check_exit=check.returncode, verdict=doc.get("verdict", ""), worst_ratio=worst,
               slowest_edge=connected.get("slowest_edge"), slowest_s=connected.get("slowest_s"),
               down=[(w["node"], w["from_s"], w["to_s"]) for w in doc.get("down") or []],
               tracks=status == 0 and check.returncode == 0 and worst <= args.ratio)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=10, help="number of runs (default 10)")
    ap.add_argument("--duration", type=float, default=8.0, help="seconds of fleet time per run (default 8)")
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "paper_example.yaml")
    ap.add_argument("--busy", action="store_true", help="keep one core busy beside every run")
    ap.add_argument("--fault", action="append", default=[], help="passed to run.py (repeatable)")
    ap.add_argument("--respawn", action="store_true", help="passed to run.py")
    ap.add_argument("--ratio", type=float, default=2.0,
                    help="a run tracks when every follower's RMS over the second half is within this many times "
                         "lockstep's (default 2)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the run directories here (default: removed)")
    add_domain_argument(ap)
    args = ap.parse_args(argv)
    if args.runs < 1 or not args.duration > 0 or not args.ratio > 0:
        ap.error("--runs must be >= 1, --duration and --ratio > 0")
    if not args.scenario.is_file():
        ap.error(f"--scenario {args.scenario}: no such file")
    lock = hold_domain(args)
    busy = subprocess.Popen([sys.executable, "-c", BUSY_LOOP]) if args.busy else None
    results = []
    try:
        with tempfile.TemporaryDirectory(prefix="bench_starts_") as tmp:
            work = args.keep or Path(tmp)
            work.mkdir(parents=True, exist_ok=True)
            for k in range(args.runs):
                r = one_run(k, args, work)
                results.append(r)
                print(f"run {k:3d}: run exit {r['run_exit']}, check exit {r.get('check_exit')}, "
                      f"worst RMS ratio {r.get('worst_ratio', math.nan):.2f}, slowest edge "
                      f"{r.get('slowest_s') or math.nan:.3f} s ({r.get('slowest_edge')}), down {r.get('down')}"
                      f"{'' if r['tracks'] else '  NOT TRACKED: ' + str(r.get('verdict') or r.get('why') or r['last_line'])}",
                      flush=True)
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
        lock.release()
    tracked = sum(bool(r["tracks"]) for r in results)
    slowest = [float(s) for r in results if isinstance(s := r.get("slowest_s"), (int, float))]
    print(f"\n{tracked} of {len(results)} runs tracked and passed their check"
          f" ({'busy core beside' if args.busy else 'idle'}; {args.scenario.name}, {args.duration:g} s"
          f"{', faults ' + ' '.join(args.fault) if args.fault else ''}{', respawn' if args.respawn else ''})")
    if slowest:
        print(f"slowest edge's connect time: median {statistics.median(slowest):.3f} s, "
              f"max {max(slowest):.3f} s over {len(slowest)} runs")
    return 0 if tracked == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
