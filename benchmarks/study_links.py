#!/usr/bin/env python3
"""study_links: what bad links do to the free-running fleet (the robustness table), and a partition.

    python benchmarks/study_links.py                        # the full table: 100 pi s per cell (hours)
    python benchmarks/study_links.py --duration 8 --window-start 4 --loss 0 20 --rates 64 16   # a short check
    python benchmarks/study_links.py --partition --duration 60    # a 10 s partition of vessel_2 at t = 30 s
    python benchmarks/study_links.py --study studies/requirements_links.yaml   # each requirement, by link

Table: every cell is one run of ``run.py --mode free --hosts per-vessel
--unlimited-shore --group vessel`` (recorded by parts, the default across
hosts: no recording crosses a link) with ``loss P %`` and ``rate R kbit/s`` on
every host link (each direction), for two ways of sending the states; each
cell also shows the loss measured on the links (all hosts and directions) and
the highest rate a link carried (the bag's ``/fleet/links``):

* ``quantized``: ``scenarios/paper_example.yaml`` (hysteresis quantizer),
  q published only when it changes (plus the 1 s heartbeat);
* ``raw``: ``scenarios/paper_example_unquantized.yaml``, the states published
  every step (``--publish every_step``);
* ``lean``: ``scenarios/paper_example.yaml`` under ``--communication lean``
  (fleet_core.communication: every kind of message, the leader's included,
  event-triggered, best effort).

The recorder and the supervisor sit on ``shore``, whose traffic is left out
of the faults (``--unlimited-shore``): the recorder is a probe, not part of
the fleet's network. Figure per cell: tracking RMS |p_i - p0| over t >=
``--window-start`` at the plant samples, the mean over the followers, and
its ratio to the in-process lockstep run of the same scenario. One
yardstick for both modes: a cell **breaks down** when its RMS exceeds
``--breakdown`` (default 3) times the in-process lockstep RMS of the
quantized paper example over the same window (what the method achieves with
no network at all), or the run fails; per mode and loss the table gives the
highest tested rate that breaks down. Results also go to ``<out>/study.json``.

Requirements: every cell also evaluates the scenario's requirements
(fleet_core.requirements, as ``check`` does on the bag); a second table
gives, per requirement and loss, its robustness on each rate (``x``:
violated, or the run failed) and the highest rate at which it is violated.
``--study FILE`` reads the options from a link-study file (its ``links:``
mapping: ``modes``, ``duration``, ``window_start``, ``loss``, ``rates``,
``breakdown``, ``timeout``; ``studies/requirements_links.yaml``).

Partition (``--partition``): one quantized run with 5 % loss and no rate
limit, ``vessel_2``'s link down over [``--partition-start``, +10 s]: the
error of every follower before, during and after, and the time after the
link came back until each follower's error stays below max(1.5 x the
largest error of the in-process lockstep run after that instant, 0.05 m). The recorder receives only the
last 1 s (FREE_QOS history) of what vessel_2 published while cut off.

Timings depend on the machine: the figures are only as good as its load.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


ROOT = Path(__file__).resolve().parents[1]
MODES = {
    "quantized": (ROOT / "scenarios" / "paper_example.yaml", ["--publish", "on_change"]),
    "raw": (ROOT / "scenarios" / "paper_example_unquantized.yaml", ["--publish", "every_step"]),
    "lean": (ROOT / "scenarios" / "paper_example.yaml", ["--communication", "lean"]),
}
LABELS = {"quantized": "paper: q on change (hysteresis)", "raw": "raw states every step",
          "lean": "lean policy (events, best effort)"}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="study_links", description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=None, help="fleet time per run [s] (default: the scenario's)")
    p.add_argument("--window-start", type=float, default=50.0, help="start of the RMS window [s] (default 50)")
    p.add_argument("--loss", type=float, nargs="+", default=[0.0, 5.0, 20.0], help="loss per link direction [%%]")
    p.add_argument("--rates", type=float, nargs="+", default=[256.0, 64.0, 16.0], help="link rates [kbit/s]")
    p.add_argument("--modes", nargs="+", choices=sorted(MODES), default=["quantized", "raw"])
    p.add_argument("--breakdown", type=float, default=3.0, help="RMS ratio to lockstep that counts as broken down")
    p.add_argument("--out", type=Path, default=None, help="directory for the runs (default runs/study-<time>)")
    p.add_argument("--partition", action="store_true", help="the partition study instead of the table")
    p.add_argument("--partition-start", type=float, default=30.0, help="partition start [s] (lasts 10 s)")
    p.add_argument("--timeout", type=float, default=None, help="seconds per run before it is abandoned")
    p.add_argument("--study", type=Path, default=None, metavar="FILE",
                   help="a link-study file (its links: mapping sets the options above; the command line wins)")
    args = p.parse_args(argv)
    if args.study is not None:
        apply_study_file(p, args, argv)
    return args


def apply_study_file(parser: argparse.ArgumentParser, args: argparse.Namespace, argv: list[str] | None) -> None:
    """Options from a link-study file's ``links:`` mapping, where the command line did not give them."""
    from fleet_core.yaml_file import read_yaml

    doc = read_yaml(args.study, "link study")
    links = doc.get("links") if isinstance(doc, dict) else None
    allowed = {"modes", "duration", "window_start", "loss", "rates", "breakdown", "timeout"}
    if not isinstance(links, dict) or set(links) - allowed:
        parser.error(f"{args.study}: expected a links: mapping of {', '.join(sorted(allowed))}")
    given = {a.split("=", 1)[0].lstrip("-").replace("-", "_") for a in (argv if argv is not None else sys.argv[1:])
             if a.startswith("--")}
    for key, value in links.items():
        if key in given:
            continue
        if key == "modes" and not (isinstance(value, list) and set(value) <= set(MODES)):
            parser.error(f"{args.study}: links.modes: expected a list of {', '.join(sorted(MODES))}")
        if key in ("loss", "rates"):
            value = [float(v) for v in value]
        elif key in ("duration", "window_start", "breakdown", "timeout"):
            value = float(value)
        setattr(args, key, value)


def run_one(out: Path, name: str, scenario: Path, extra: list[str], duration: float | None,
            timeout: float | None) -> tuple[Path, int, float, str]:
    run_dir = out / name
    argv = [sys.executable, str(ROOT / "scripts" / "run.py"), str(scenario), "--mode", "free", "--hosts",
            "per-vessel", "--unlimited-shore", "--group", "vessel", "--no-report", "--quiet",
            "--run-dir", str(run_dir), *extra]
    if duration is not None:
        argv += ["--duration", str(duration)]
    print("$ " + " ".join(argv), file=sys.stderr, flush=True)
    t0 = time.monotonic()
    limit = timeout or ((duration or 400.0) * 3 + 180.0)
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=limit)
        status, err = done.returncode, done.stderr
    except subprocess.TimeoutExpired as exc:  # run.py cleans up on SIGKILL of its parent via pdeathsig
        status, err = -1, f"timed out after {limit:g} s: {exc}"
    return run_dir, status, time.monotonic() - t0, err


def tracking_of(run_dir: Path, window_start: float) -> dict[str, Any]:
    from fleet_analysis.check import CheckInputError, analyse_free_run
    from fleet_analysis.requirements_check import free_requirements

    try:
        rep = analyse_free_run(run_dir, window_start=window_start)
    except CheckInputError as exc:
        return {"error": str(exc)}
    if rep is None:
        return {"error": "not a free-running bag"}
    rms = [v["rms"] for v in rep.tracking.values()]
    lock = [v["lockstep_rms"] for v in rep.tracking.values()]
    q_bytes = sum(w.bytes for w in rep.wire if w.topic.endswith(("/q_eta", "/q_vbar")))
    sent_bytes = sum(w.bytes for w in rep.wire if w.topic.endswith(("/q_eta", "/q_vbar", "/alpha", "/alpha_dot")))
    seconds = rep.run.stop_ns / 1e9 or math.nan
    measured = measured_faults(rep.run.bag)
    return {**measured, "rms": float(np.mean(rms)), "lockstep_rms": float(np.mean(lock)),
            "ratio": float(np.mean(rms) / np.mean(lock)) if np.mean(lock) else math.nan,
            "per_follower": rep.tracking, "window": rep.window,
            "q_bytes_per_s_per_vessel": q_bytes / seconds / max(1, len(rep.tracking)),
            "sent_bytes_per_s_per_vessel": sent_bytes / seconds / max(1, len(rep.tracking)),
            "worst_ratio": max((v["rms"] / v["lockstep_rms"] for v in rep.tracking.values() if v["lockstep_rms"]),
                               default=math.nan),
            "invariants": [r.passed for r in rep.invariants], "series": rep.series,
            "requirements": {r.name: r.robustness for r in free_requirements(rep.run)}}


def measured_faults(bag: Any) -> dict[str, Any]:
    """What the links did (the bag's /fleet/links): the measured loss over every host and direction, and the
    highest rate a host's link carried (its busiest direction), beside the configured fault."""
    from fleet_analysis.links import measured_links

    links = measured_links(bag)
    seen = sum(link.number(f"loss.{d}.packets") or 0.0 for link in links for d in ("tx", "rx"))
    dropped = sum(link.number(f"loss.{d}.dropped") or 0.0 for link in links for d in ("tx", "rx"))
    carried = [c for link in links for d in ("tx", "rx") if (c := link.carried_kbit(d)) is not None]
    return {"measured_loss": 100.0 * dropped / seen if seen else None,
            "carried_kbit_max": max(carried) if carried else None}


def reference_rms(duration: float | None, window_start: float) -> float:
    """In-process lockstep RMS |p_i - p0| (mean over the followers) of the quantized paper example."""
    from fleet_core.metrics import tracking_error
    from fleet_core.scenario import load_scenario
    from fleet_core.simulator import simulate

    sc = load_scenario(MODES["quantized"][0])
    if duration is not None:
        sc = sc.with_duration(duration)
    res = simulate(sc)
    err = tracking_error(res["eta"], res["p0"])
    mask = res.t >= window_start
    return float(np.mean(np.sqrt(np.mean(err[mask] ** 2, axis=0))))


def table(args: argparse.Namespace, out: Path) -> int:
    results: list[dict[str, Any]] = []
    limit = args.breakdown * reference_rms(args.duration, args.window_start)
    print(f"breakdown: RMS > {limit:.4f} m ({args.breakdown:g} x the in-process lockstep RMS of the quantized "
          "paper example)", file=sys.stderr, flush=True)
    for mode in args.modes:
        scenario, extra = MODES[mode]
        for loss in args.loss:
            for rate in args.rates:
                name = f"{mode}-loss{loss:g}-rate{rate:g}"
                faults = ["--fault", f"loss:host=all,percent={loss:g}", "--fault", f"rate:host=all,kbit={rate:g}"]
                run_dir, status, wall, err = run_one(out, name, scenario, [*extra, *faults], args.duration,
                                                     args.timeout)
                cell: dict[str, Any] = {"mode": mode, "loss": loss, "kbit": rate, "status": status, "wall_s": wall}
                if status == 0:
                    cell.update(tracking_of(run_dir, args.window_start))
                    cell.pop("series", None)
                else:
                    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
                    cell["error"] = (errors[0] if errors else err.strip().splitlines()[-1] if err.strip()
                                     else f"exit status {status}")
                broke = status != 0 or "rms" not in cell or not cell["rms"] <= limit
                cell["broken"] = bool(broke)
                results.append(cell)
                shown = f"RMS {cell['rms']:.4f} m ({cell['ratio']:.2f}x lockstep)" if "rms" in cell else cell.get(
                    "error", "")
                print(f"{name}: {'BROKEN ' if broke else ''}{shown}  [{wall:.0f} s wall]", file=sys.stderr,
                      flush=True)
    (out / "study.json").write_text(json.dumps(results, indent=1, default=str) + "\n", encoding="utf-8")
    print(render_table(results, args, limit))
    if any(c.get("requirements") for c in results):
        print()
        print(render_requirements(results, args))
    return 0


def render_requirements(results: list[dict[str, Any]], args: argparse.Namespace) -> str:
    """Per requirement, mode and loss: its robustness at each rate (x: violated or the run failed)."""
    names = list(dict.fromkeys(n for c in results for n in c.get("requirements", {})))
    lines = [f"Requirements (the scenario's, fleet_core.requirements; fleet time [0, {args.duration or 'all':}] s): "
             "robustness, the smallest over the followers; x = violated (robustness < 0) or the run failed", "",
             "| requirement | states sent | loss | " + " | ".join(f"{r:g} kbit/s" for r in args.rates)
             + " | violated at |", "|---|---|---|" + "---|" * len(args.rates) + "---|"]
    for name in names:
        for mode in args.modes:
            for loss in args.loss:
                cells = {c["kbit"]: c for c in results if c["mode"] == mode and c["loss"] == loss}
                shown, bad = [], []
                for r in args.rates:
                    rob = cells[r].get("requirements", {}).get(name) if r in cells else None
                    if rob is None or not rob >= 0:
                        bad.append(r)
                    shown.append("x failed" if rob is None else f"{'x ' if not rob >= 0 else ''}{rob:.4g}")
                verdict = f"<= {max(bad):g} kbit/s" if bad else f"holds at >= {min(args.rates):g} kbit/s"
                lines.append(f"| {name} | {LABELS[mode]} | {loss:g} % | " + " | ".join(shown) + f" | {verdict} |")
    return "\n".join(lines)


def render_table(results: list[dict[str, Any]], args: argparse.Namespace, limit: float) -> str:
    lines = [f"Tracking RMS |p_i - p0| [m], mean over the followers, t >= {args.window_start:g} s "
             f"(ratio to the in-process lockstep run of the same scenario); x = broken down (RMS > {limit:.4f} m "
             "or the run failed)", "",
             "| states sent | loss per link direction | " + " | ".join(f"{r:g} kbit/s" for r in args.rates)
             + " | breaks down at |", "|---|---|" + "---|" * len(args.rates) + "---|"]
    for mode in args.modes:
        for loss in args.loss:
            cells = [c for c in results if c["mode"] == mode and c["loss"] == loss]
            shown = []
            for r in args.rates:
                c = next(x for x in cells if x["kbit"] == r)
                if "rms" in c:
                    measured = (f"; measured loss {c['measured_loss']:.1f} %" if c.get("measured_loss") is not None
                                else "") + (f", busiest link {c['carried_kbit_max']:.0f} kbit/s"
                                            if c.get("carried_kbit_max") is not None else "")
                    shown.append(f"{'x ' if c['broken'] else ''}{c['rms']:.4f} ({c['ratio']:.2f}x{measured})")
                else:
                    shown.append(f"x failed (exit {c['status']})")
            broken = [c["kbit"] for c in cells if c["broken"]]
            verdict = f"<= {max(broken):g} kbit/s" if broken else f"not at >= {min(args.rates):g} kbit/s"
            label = LABELS[mode]
            lines.append(f"| {label} | {loss:g} % | " + " | ".join(shown) + f" | {verdict} |")
    return "\n".join(lines)


def rms(x: Any) -> float:
    return float(np.sqrt(np.mean(x * x))) if len(x) else math.nan


def partition(args: argparse.Namespace, out: Path) -> int:
    scenario, extra = MODES["quantized"]
    t1 = args.partition_start
    t2 = t1 + 10.0
    duration = args.duration if args.duration is not None else t2 + 20.0
    faults = ["--fault", "loss:host=all,percent=5", "--fault", f"partition:host=vessel_2,start={t1:g},end={t2:g}"]
    run_dir, status, wall, err = run_one(out, "partition", scenario, [*extra, *faults], duration, args.timeout)
    if status != 0:
        print(f"partition run failed (exit {status}):\n{err[-2000:]}", file=sys.stderr)
        return 1
    tr = tracking_of(run_dir, 0.0)
    if "error" in tr:
        print(f"partition run: {tr['error']}", file=sys.stderr)
        return 1
    lines = [f"10 s partition of vessel_2 over [{t1:g}, {t2:g}] s (5 % loss on every link), fleet time "
             f"{duration:g} s; run {run_dir}", "",
             "| follower | RMS before [m] | RMS during | max during | samples during in bag | RMS after | "
             "max after | recovered after [s] |", "|---|---|---|---|---|---|---|---|"]
    result: dict[str, Any] = {}
    lock_t, lock_err = tr["series"]["lockstep_t"], tr["series"]["lockstep_err"]
    for i, (ns, (t, e)) in enumerate(tr["series"]["free"].items()):
        before = e[(t >= max(0.0, t1 - 10.0)) & (t < t1)]
        during = e[(t >= t1) & (t < t2)]
        after = e[t >= t2]
        # recovered: back within what the network-free (in-process lockstep) run does after t2
        limit = max(1.5 * float(lock_err[lock_t >= t2, i].max()), 0.05)
        above = np.flatnonzero((t >= t2) & (e > limit))
        recovered = (float(t[above[-1] + 1] - t2) if len(above) and above[-1] + 1 < len(t)
                     else (0.0 if not len(above) else math.nan))
        result[ns] = {"rms_before": rms(before), "rms_during": rms(during), "max_during": float(during.max())
                      if len(during) else math.nan, "samples_during": int(len(during)), "rms_after": rms(after),
                      "max_after": float(after.max()) if len(after) else math.nan, "recovered_after_s": recovered,
                      "limit": limit}
        r = result[ns]
        lines.append(f"| {ns} | {r['rms_before']:.4f} | {r['rms_during']:.4f} | {r['max_during']:.4f} | "
                     f"{r['samples_during']} | {r['rms_after']:.4f} | {r['max_after']:.4f} | "
                     f"{r['recovered_after_s']:.2f} (limit {limit:.3f} m) |")
    (out / "partition.json").write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    print("\n".join(lines))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out = args.out or ROOT / "runs" / f"study-{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    return partition(args, out) if args.partition else table(args, out)


if __name__ == "__main__":
    sys.exit(main())
