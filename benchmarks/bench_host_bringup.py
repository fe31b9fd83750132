"""The per-host bring-up on emulated hosts: clock estimates, their traffic, and tracking against the supervisor.

The paper example (without its requirements: test_host_bringup.tracking_scenario) on the hosts file of tests/test_host_bringup.py (a shore with the fleet clock and the monitor, a
coast station with the leader, one host per vessel: five network namespaces on this machine), free-running, ``--communication lean``; each host
started by its own ``run --host NAME --run-dir <its own copy>`` inside its namespace (the test's helpers), the
copies collected by ``check R --parts ...``. For each link condition asked for (``none``: unconstrained;
``lossy``: 5 % loss and 64 kbit/s on every vessel link, set once /fleet/start is out) it prints every host's
clock estimate against the truth (0, or the injected ``clock`` fault: one machine's clock) and the exchange's
traffic (benchmarks/bench_clock_sync.py's figures), and the fleet's RMS |p_i - p0| over the second half; with
``--reference`` also that of the same run under the supervisor (``run --hosts FILE`` with the same links) and
the ratio.

    python benchmarks/bench_host_bringup.py                         # none and lossy, 30 s each
    python benchmarks/bench_host_bringup.py --links lossy --reference --duration 12
    python benchmarks/bench_host_bringup.py --fault clock:host=boat_1,offset_ms=-50

Needs root (network namespaces); run it under the machine's ROS-test lock.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "benchmarks")]

from benchlib import add_domain_argument, hold_domain  # noqa: E402


def _fleet_rms(run_dir: Path, duration: float) -> dict[str, float]:
    from fleet_analysis.check import analyse_free_run

    rep = analyse_free_run(run_dir, window_start=duration / 2)
    return {ns: float(d["rms"]) for ns, d in rep.tracking.items()} if rep is not None else {}


def _line(name: str, rms: dict[str, float]) -> str:
    from test_host_bringup import fleet_rms  # type: ignore[import-not-found]  # tests/ on sys.path above

    return f"  {name}: fleet RMS {fleet_rms(rms):.5f} m (" + ", ".join(f"{k} {v:.5f}" for k, v in rms.items()) + ")"


def per_host(links: str, args: argparse.Namespace, work: Path) -> dict[str, float] | None:
    from bench_clock_sync import report
    from test_host_bringup import CHECK_PY, _prepare, emulated_hosts, run_hosts, tracking_scenario

    where = work / f"per_host_{links}"
    where.mkdir()
    prepared = where / "prepared"
    out = _prepare(where, prepared, "--duration", f"{args.duration:g}", "--communication", "lean",
                   *(a for f in args.fault for a in ("--fault", f)), domain=args.domain,
                   scenario=tracking_scenario(where))
    if out.returncode != 0:
        print(f"[{links}] prepare failed:\n{out.stderr}")
        return None
    with emulated_hosts() as net:
        run = run_hosts(net, prepared, where, links=links == "lossy", timeout=args.duration + 240)
    print(f"\n[per-host, {links}] {args.duration:g} s; exit status per host {run.status}")
    for line in run.links:
        print(f"  link {line}")
    shore = run.copies["shore"]
    check = subprocess.run([sys.executable, str(CHECK_PY), str(shore), "--parts", *map(str, run.copies.values())],
                           capture_output=True, text=True, check=False)
    print(f"  check --parts: exit {check.returncode}; " + check.stdout.strip().splitlines()[-1]
          if check.stdout.strip() else check.stderr[-2000:])
    report(shore, f"  clocks ({links})")
    rms = _fleet_rms(shore, args.duration)
    print(_line("per-host", rms))
    return rms


def supervised(args: argparse.Namespace, work: Path) -> dict[str, float] | None:
    from test_host_bringup import LINK_FAULTS, RUN_PY, _hosts_file, tracking_scenario

    where = work / "supervised"
    where.mkdir()
    done = subprocess.run([sys.executable, str(RUN_PY), str(tracking_scenario(where)), "--mode",
                           "free", "--communication", "lean", "--duration", f"{args.duration:g}", "--hosts",
                           str(_hosts_file(where)), "--domain", str(args.domain), "--run-dir", str(where / "run"),
                           "--no-report", "--quiet", *(a for f in (*LINK_FAULTS, *args.fault) for a in ("--fault", f))],
                          capture_output=True, text=True, cwd=where, check=False)
    if done.returncode != 0:
        print(f"[supervised] run failed ({done.returncode}):\n{done.stderr[-3000:]}")
        return None
    rms = _fleet_rms(where / "run", args.duration)
    print(f"\n[supervised, lossy] {args.duration:g} s\n" + _line("supervised", rms))
    return rms


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--links", nargs="+", choices=("none", "lossy"), default=["none", "lossy"])
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--fault", action="append", default=[], help="clock faults (clock:host=boat_1,offset_ms=...)")
    p.add_argument("--reference", action="store_true", help="also the supervisor's run with the lossy links")
    add_domain_argument(p)
    args = p.parse_args()
    domain_lock = hold_domain(args)  # noqa: F841 - held while the benchmark runs
    from test_host_bringup import fleet_rms

    with tempfile.TemporaryDirectory(prefix="bench_hosts_") as tmp:
        got = {links: per_host(links, args, Path(tmp)) for links in args.links}
        ref = supervised(args, Path(tmp)) if args.reference else None
        lossy = got.get("lossy")
        if ref and lossy:
            print(f"\nfleet RMS ratio per-host / supervised (lossy links): {fleet_rms(lossy) / fleet_rms(ref):.3f}; "
                  "per vessel " + ", ".join(f"{k} {lossy[k] / ref[k]:.3f}" for k in ref))
    return 0


if __name__ == "__main__":
    sys.exit(main())
