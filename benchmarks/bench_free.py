#!/usr/bin/env python3
"""Benchmark of the free-running mode (issue figures; not a test).

For each grouping it runs the scenario free-running in real time with
recording on, samples the CPU time (per process and per thread) and memory
of every process once a second, checks the bag (scripts/check.py) and
prints: tracking RMS / max after the transient against the lockstep run,
each node's period jitter and deadline misses, the age of every input kind
at use, q messages and bytes actually sent, and where the CPU goes: per
vessel and tick, by kind of process (leader, plant, quantizer, controller,
a vessel's container, recorder) and by kind of thread (Python, Fast DDS
receive / events), over the steady part of the run (15-85 % of its fleet
time; start-up and shut-down excluded); with ``--profile`` also a cProfile
of the last vessel's processes (only theirs: FLEET_PROFILE_ONLY) (where the Python thread's time goes: the
executor's C loop with rcl's take, publishing, the nodes' own Python), and
the issue's targets (met or not).

``--baseline DIR`` runs the same configurations with a second checkout (a
``git worktree`` of another commit, bootstrapped: DIR/.venv), one after the
other in this one invocation, and prints both and their ratio; each run is
made in a fresh process whose environment is that checkout's
``scripts/env.sh``, so its nodes are that checkout's code (this file itself
only measures).

    python benchmarks/bench_free.py                           # full paper horizon, per node and per vessel
    python benchmarks/bench_free.py --duration 60 --groups vessel --publish every_step
    python benchmarks/bench_free.py --duration 60 --groups node vessel --recording parts --baseline ../wt-baseline
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from benchlib import ProcessMonitor, add_domain_argument, hold_domain

#: The issue's targets, per vessel grouping.
TARGET_P99_AGE_MS = 5.0
TARGET_MISSES = 0.001
TARGET_RMS_RATIO = 1.5
TARGET_Q_ETA_SHARE = 0.10
#: CPU per vessel and tick against the baseline (issue 25).
TARGET_CPU_RATIO = 0.2

ROOT = Path(__file__).resolve().parent.parent
#: The project's packages (whose functions --profile lists by cumulative time).
PACKAGES = ("fleet_ros", "fleet_runtime", "fleet_core", "fleet_bag", "vessel_sim", "vessel_controller",
            "quantizer_node", "leader_node")
_FLEET_T = re.compile(r"fleet t =\s*([0-9.]+)")


def process_kind(name: str, followers: set[str]) -> str:
    """The kind of a supervisor child by its name: leader, vessel_sim, quantizer, controller (alone),
    vessel (a follower's container), all, recorder, ..."""
    if "." in name:
        return name.rsplit(".", 1)[-1]
    return "vessel" if name in followers else name


def profile_summary(path: Path, top: int = 12) -> dict[str, Any]:
    """Where the Python thread's CPU went in one process (cProfile stats file, thread CPU time): the
    executor's C loop (waiting, rcl's take, dispatch), publishing (rmw write), serializing message objects,
    other C functions, the Python code (the nodes, the wire, the gates, recording by parts), and the top
    functions by own time."""
    import pstats

    st = pstats.Stats(str(path))
    total = 0.0
    cats = {"executor (C loop: wait, take, dispatch)": 0.0, "publish (rmw write)": 0.0,
            "serialize (message objects)": 0.0, "other C": 0.0, "Python (nodes, wire, gates, recording)": 0.0}
    rows = []
    for (file, line, fn), (_cc, _nc, tt, _ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        total += tt
        if file != "~":
            cats["Python (nodes, wire, gates, recording)"] += tt
        elif "spin" in fn:
            cats["executor (C loop: wait, take, dispatch)"] += tt
        elif "publish" in fn:
            cats["publish (rmw write)"] += tt
        elif "serialize" in fn:
            cats["serialize (message objects)"] += tt
        else:
            cats["other C"] += tt
        rows.append((tt, f"{Path(file).name}:{line}({fn})"))
    rows.sort(reverse=True)
    # the project's own functions by cumulative time (a tick, a callback, a publish with its recording)
    ours = sorted(((ct, f"{Path(file).parent.name}/{Path(file).name}:{line}({fn})")
                   for (file, line, fn), (_cc, _nc, _tt, ct, _callers) in st.stats.items()  # type: ignore[attr-defined]
                   if any(f"/{pkg}/" in file for pkg in PACKAGES)), reverse=True)
    return {"total_s": total, "categories": cats, "top": [(round(t, 3), f) for t, f in rows[:top]],
            "cumulative": [(round(t, 3), f) for t, f in ours[:top + 6]]}


def scenario_with_count(base: Path, n: int) -> Any:
    """The scenario ``base`` with ``fleet.count`` = n (a generated fleet)."""
    import yaml

    from fleet_core.scenario import parse_scenario

    doc = yaml.safe_load(base.read_text(encoding="utf-8"))
    if "fleet" not in doc:
        raise SystemExit(f"error: --count: {base} has no fleet: section to set the count of")
    doc["fleet"]["count"] = n
    doc["name"] = f"{doc.get('name', 'fleet')}_n{n}"
    return parse_scenario(doc, source=f"{base} (count {n})")


def run_one(args: argparse.Namespace) -> dict[str, Any]:
    """One configuration (one grouping) with the code this interpreter imports; the figures as a dict."""
    from fleet_analysis.check import analyse_free_run
    from fleet_analysis.free_measures import percentiles
    from fleet_analysis.free_report import format_free
    from fleet_core.scenario import load_scenario
    from fleet_bringup.parts import merge_parts
    from fleet_bringup.rundir import prepare_run
    from fleet_bringup.supervisor import Supervisor

    scenario = load_scenario(args.scenario) if not args.count else scenario_with_count(args.scenario, args.count)
    if args.duration:
        scenario = scenario.with_duration(args.duration)
    scenario = scenario.with_free_running(scenario.free_running.with_overrides(publish=args.publish))
    scenario = scenario.with_publish_derived(args.derived == "on")
    group = args.groups[0]
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    os.environ.update(ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    T = scenario.control_period
    with tempfile.TemporaryDirectory(prefix="fleet-bench-free-") as tmp:
        prof_dir = Path(tmp) / "profile"
        if args.profile:
            prof_dir.mkdir()
            env["FLEET_PROFILE"] = str(prof_dir)
        plan = prepare_run(scenario, Path(tmp) / group, mode="free", record=True, recording=args.recording)
        followers = {n.namespace.strip("/") for n in plan.nodes if n.executable == "vessel_controller"}
        # the last follower (a leaf of the generated trees: nobody waits for its alpha)
        first = max(followers, key=lambda f: (len(f), f)) if followers else ""
        if args.profile:  # that vessel's processes only (by node name in their command line)
            env["FLEET_PROFILE_ONLY"] = f"/{first}/,{first}."
        monitor = ProcessMonitor()
        fleet_t = [0.0]
        pids: dict[str, int] = {}

        def progress(line: str) -> None:
            m = _FLEET_T.search(line)
            if m:
                fleet_t[0] = float(m.group(1))

        def sample(sup: Any) -> None:
            sup.current_step = int(fleet_t[0] / T)  # the free-running supervisor has no steps of its own
            pids.update(sup.pids())
            monitor(sup)

        sup = Supervisor(plan, grouping=group, env=env, progress=progress, monitor=sample)
        outcome = sup.run()
        merged, lines = merge_parts(plan) if args.recording == "parts" else (True, [])
        if outcome.status != 0 or not merged:
            return {"failed": f"{group}: run failed: {outcome.message}\n" + "\n".join(lines)}
        rep = analyse_free_run(plan.run_dir, window_start=args.window_start)
        if rep is None:
            return {"failed": f"{group}: the bag was not recorded free-running"}
        profiles = {}
        if args.profile:
            for name, pid in pids.items():
                f = prof_dir / f"{pid}.prof"
                if f.exists() and (name == first or name.startswith(first + ".")):
                    profiles[name] = profile_summary(f)
    dur = rep.run.stop_ns / 1e9
    steps = int(round(dur / T))
    N = len(followers)
    steady = monitor.cpu_per_step(steps)
    cpu: dict[str, Any] = {}
    if steady is not None:
        total, by_proc, by_thread = steady
        by_kind: dict[str, float] = {}
        for name, s in by_proc.items():
            kind = process_kind(name, followers)
            by_kind[kind] = by_kind.get(kind, 0.0) + s
        vessel_kinds = ("vessel_sim", "quantizer", "controller", "vessel")
        per_vessel = sum(v for k, v in by_kind.items() if k in vessel_kinds)
        if group == "all":
            per_vessel = by_kind.get("all", 0.0)  # the leader's share is inside (one process)
        cpu = {"total_us": total * 1e6, "per_vessel_us": per_vessel / max(N, 1) * 1e6,
               "by_kind_us": {k: v * 1e6 for k, v in by_kind.items()},
               "by_thread_us": {k: v * 1e6 for k, v in by_thread.items()}}
    p99_info = {k: percentiles(v / 1e6)["p99"] for k, v in rep.ages["information"].items()}
    fresh = [k for k in rep.ages["message"] if k not in rep.ages["information"]]
    p99_fresh = max((percentiles(rep.ages["message"][k] / 1e6)["p99"] for k in fresh), default=float("nan"))
    return {
        "group": group, "scenario": scenario.name, "followers": N, "fleet_s": dur, "cores": os.cpu_count(),
        "report": format_free(rep),
        "cpu": cpu,
        "cpu_process_pct": {k: 100 * v / outcome.stepping_s for k, v in monitor.cpu.items()},
        "peak_mb": monitor.peak,
        "p99_every_tick_ms": p99_fresh, "p99_info_ms": p99_info,
        "misses": {t.node: t.miss_fraction for t in rep.timing},
        "rms_ratio": max(d["rms_ratio"] for d in rep.tracking.values()),
        "q_eta_share": max(c["q_eta_messages"] / c["samples"] for c in rep.quantizer_counts.values()),
        "verdict": rep.verdict.headline, "complete": bool(rep.verdict.complete), "exit_code": int(rep.exit_code),
        "profiles": profiles,
    }


def print_result(label: str, r: dict[str, Any], args: argparse.Namespace) -> None:
    if "failed" in r:
        print(f"=== {label}: {r['failed']}")
        return
    print(f"=== {label}: group {r['group']}: {r['scenario']}, {r['followers']} followers, {r['fleet_s']:.1f} s "
          f"free-running, publish {args.publish}, {r['cores']} cores, recording on ({args.recording}), "
          f"derived values {args.derived}")
    print(r["report"])
    print("CPU per process [% of one core over the run] and peak RSS [MB]: "
          + ", ".join(f"{k} {v:.0f} % {r['peak_mb'].get(k, 0):.0f} MB"
                      for k, v in sorted(r["cpu_process_pct"].items(), key=lambda kv: -kv[1])))
    c = r["cpu"]
    if c:
        print(f"CPU per tick, steady part (15-85 % of the run): all processes {c['total_us']:.0f} us; "
              f"per vessel {c['per_vessel_us']:.0f} us"
              + (" (the leader's share included: one process)" if r["group"] == "all" else ""))
        print("    by kind of process: " + ", ".join(f"{k} {v:.0f}" for k, v in
                                                  sorted(c["by_kind_us"].items(), key=lambda kv: -kv[1])))
        print("    by kind of thread:  " + ", ".join(f"{k} {v:.0f}" for k, v in
                                                  sorted(c["by_thread_us"].items(), key=lambda kv: -kv[1]) if v > 0))
    for name, p in r.get("profiles", {}).items():
        tot = p["total_s"] or 1.0
        print(f"profile of {name} (cProfile, CPU of the Python thread; the profiler inflates Python's share): {p['total_s']:.1f} s: "
              + ", ".join(f"{k} {100 * v / tot:.0f} %" for k, v in p["categories"].items()))
        print("    by own time:")
        for t, f in p["top"]:
            print(f"      {t:7.3f} s  {f}")
        print("    the project's functions by cumulative time:")
        for t, f in p.get("cumulative", []):
            print(f"      {t:7.3f} s  {f}")
    misses = max(r["misses"].values())
    worst = max(r["misses"], key=r["misses"].get)
    p99_info = max(r["p99_info_ms"].values(), default=float("nan"))
    print("targets:")
    print(f"  p99 input age < {TARGET_P99_AGE_MS} ms: every-tick inputs (alpha, p0) {r['p99_every_tick_ms']:.2f} ms, "
          f"q information {p99_info:.2f} ms "
          f"-> {'met' if max(r['p99_every_tick_ms'], p99_info) < TARGET_P99_AGE_MS else 'NOT met'}")
    print(f"  deadline misses < {100 * TARGET_MISSES:g} %: worst node {100 * misses:.3f} % ({worst}) "
          f"-> {'met' if misses < TARGET_MISSES else 'NOT met'}")
    print(f"  tracking RMS within {TARGET_RMS_RATIO}x of lockstep: worst ratio {r['rms_ratio']:.3f} "
          f"-> {'met' if r['rms_ratio'] <= TARGET_RMS_RATIO else 'NOT met'}")
    print(f"  q(eta) messages <= {100 * TARGET_Q_ETA_SHARE:g} % of ticks: worst {100 * r['q_eta_share']:.1f} % "
          f"-> {'met' if r['q_eta_share'] <= TARGET_Q_ETA_SHARE else 'NOT met'}")
    print(f"  check covers the whole run and passes: {r['verdict']} "
          f"-> {'met' if r['complete'] and r['exit_code'] == 0 else 'NOT met'}")


def checkout_env(checkout: Path) -> list[str]:
    """argv prefix that runs a command in ``checkout``'s environment (its scripts/env.sh, its .venv)."""
    if not (checkout / "scripts" / "env.sh").exists() or not (checkout / ".venv").is_dir():
        raise SystemExit(f"--baseline {checkout}: not a bootstrapped checkout (scripts/env.sh and .venv expected)")
    return ["bash", "-c", f'. "{checkout}/scripts/env.sh" >/dev/null && exec python "$@"', "bash"]


def clean_env() -> dict[str, str]:
    """This environment without what scripts/env.sh sets (so another checkout's env.sh starts clean)."""
    drop = ("AMENT_", "ROS_DISTRO", "ROS_VERSION", "ROS_PYTHON", "VIRTUAL_ENV", "PYTHONPATH", "LD_LIBRARY_PATH",
            "_ROS_WHEELS", "PROJECT_", "RMW_IMPLEMENTATION", "COLCON", "CMAKE_PREFIX_PATH")
    env = {k: v for k, v in os.environ.items() if not k.startswith(drop)}
    env["PATH"] = os.pathsep.join(p for p in os.environ.get("PATH", "").split(os.pathsep)
                                  if ".venv" not in p and "/opt/ros" not in p)
    return env


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "paper_example.yaml")
    ap.add_argument("--count", type=int, help="fleet.count of a generated fleet (e.g. 20 of fleet_100_tree.yaml)")
    ap.add_argument("--duration", type=float, help="fleet time [s] (default: the scenario's, 100 pi for the paper)")
    ap.add_argument("--groups", nargs="+", default=["node", "vessel"], choices=("node", "vessel", "all"))
    ap.add_argument("--publish", choices=("on_change", "every_step"), default="on_change")
    ap.add_argument("--recording", choices=("subscriber", "parts"), default="subscriber",
                    help="how the bag is recorded (run.py --recording)")
    ap.add_argument("--derived", choices=("on", "off"), default="on",
                    help="publish the derived values e1, e2, thetahat, v (run.py --[no-]publish-derived)")
    add_domain_argument(ap)
    ap.add_argument("--window-start", type=float, default=50.0)
    ap.add_argument("--profile", action="store_true",
                    help="cProfile the last vessel's processes (FLEET_PROFILE, FLEET_PROFILE_ONLY) and print where "
                         "their Python thread's CPU goes; the CPU figures of such a run include the profiler's cost")
    ap.add_argument("--baseline", type=Path,
                    help="a second bootstrapped checkout (e.g. a git worktree of e68ca8e): each configuration is "
                         "also run with its code, and both are printed with their ratio")
    ap.add_argument("--json", type=Path, help="write the figures of every run to this file")
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)  # one run, figures into this JSON file
    args = ap.parse_args()
    domain_lock = hold_domain(args)  # noqa: F841 - held while the benchmark runs

    if args.worker is not None:
        args.worker.write_text(json.dumps(run_one(args)), encoding="utf-8")
        return 0

    checkouts = [("this", None)] + ([("baseline", args.baseline.resolve())] if args.baseline else [])
    results: dict[tuple[str, str], dict[str, Any]] = {}
    own = [a for a in sys.argv[1:]]
    # drop the options the parent handles itself
    for opt in ("--baseline", "--json", "--groups", "--scenario"):
        while opt in own:
            i = own.index(opt)
            j = i + 1
            while j < len(own) and not own[j].startswith("--"):
                j += 1
            del own[i:j]
    with tempfile.TemporaryDirectory(prefix="fleet-bench-free-runs-") as tmp:
        for group in args.groups:
            for label, checkout in checkouts:
                out = Path(tmp) / f"{label}-{group}.json"
                # the scenario as that checkout has it (a scenario of this repository may use newer keys)
                scenario = args.scenario.resolve()
                if checkout is not None and scenario.is_relative_to(ROOT) and (checkout / scenario.relative_to(ROOT)).exists():
                    scenario = checkout / scenario.relative_to(ROOT)
                argv = [str(Path(__file__).resolve()), *own, "--scenario", str(scenario), "--groups", group,
                        "--worker", str(out)]
                if checkout is None:
                    cmd, env = [sys.executable, *argv], None
                else:
                    cmd, env = [*checkout_env(checkout), *argv], clean_env()
                proc = subprocess.run(cmd, env=env, cwd=str(checkout or ROOT))
                if proc.returncode != 0 or not out.exists():
                    results[(label, group)] = {"failed": f"benchmark process exited with {proc.returncode}"}
                else:
                    results[(label, group)] = json.loads(out.read_text(encoding="utf-8"))
                print_result(f"{label} ({checkout or ROOT})", results[(label, group)], args)
                sys.stdout.flush()
    status = 0
    if args.baseline:
        print(f"=== side by side: this checkout ({ROOT}) / baseline ({args.baseline}), CPU per tick [us]")
        for group in args.groups:
            a, b = results[("this", group)], results[("baseline", group)]
            if "failed" in a or "failed" in b or not a["cpu"] or not b["cpu"]:
                print(f"group {group}: a run failed or was too short for the CPU figures")
                status = 1
                continue
            ca, cb = a["cpu"], b["cpu"]
            ratio = ca["per_vessel_us"] / cb["per_vessel_us"]
            print(f"group {group}: per vessel {ca['per_vessel_us']:.0f} / {cb['per_vessel_us']:.0f} us, ratio "
                  f"{ratio:.3f} (target <= {TARGET_CPU_RATIO}: {'met' if ratio <= TARGET_CPU_RATIO else 'NOT met'}); "
                  f"all processes {ca['total_us']:.0f} / {cb['total_us']:.0f} us, ratio "
                  f"{ca['total_us'] / cb['total_us']:.3f}")
            for key in ("by_kind_us", "by_thread_us"):
                names = sorted(set(ca[key]) | set(cb[key]))
                print(f"    {key[3:-3].replace('_', ' ')}: " + ", ".join(
                    f"{k} {ca[key].get(k, 0):.0f} / {cb[key].get(k, 0):.0f}" for k in names
                    if ca[key].get(k, 0) > 0 or cb[key].get(k, 0) > 0))
            print(f"    worst misses {100 * max(a['misses'].values()):.3f} / {100 * max(b['misses'].values()):.3f} %, "
                  f"p99 age every-tick {a['p99_every_tick_ms']:.2f} / {b['p99_every_tick_ms']:.2f} ms, "
                  f"RMS ratio {a['rms_ratio']:.3f} / {b['rms_ratio']:.3f}")
    if args.json:
        args.json.write_text(json.dumps({f"{k[0]}/{k[1]}": v for k, v in results.items()}, indent=1), encoding="utf-8")
    for (label, _group), r in results.items():
        if "failed" in r:
            status = 1
        elif label == "this":
            status = max(status, r["exit_code"])
    return status


if __name__ == "__main__":
    sys.exit(main())
