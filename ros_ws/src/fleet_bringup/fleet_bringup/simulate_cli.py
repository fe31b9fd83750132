"""simulate SCENARIO: the in-process simulator (no ROS), with the run's figures.

Runs the same kernels as the distributed system, in one process, and prints
per follower the RMS and max of |p_i - p0| over t >= --window-start, the
final thetahat, peak |tau|, the quantizer output changes per second, and the
messages per second each follower sends under the run's communication
policy (``--communication``, fleet_core.communication).
The scenario's ``requirements:`` (fleet_core.requirements) are evaluated on
the run: each with its robustness and, when violated, the follower and the
first time.
Exit status 2 on a bad scenario (nothing runs), 1 if the closed loop diverges
or a requirement is violated (named).
``--expand`` prints the scenario with its ``fleet:`` section expanded (the
followers and graph that run) and stops.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="simulate", description=__doc__.split("\n")[0])
    ap.add_argument("scenario", type=Path)
    ap.add_argument("--duration", type=float, help="override the scenario duration [s]")
    ap.add_argument("--window-start", type=float, default=50.0, help="start of the steady-state window [s]")
    ap.add_argument("--communication", metavar="NAME",
                    help="communication policy preset (paper, lean; fleet_core.communication.PRESETS), replacing "
                         "the scenario's communication: section")
    ap.add_argument("--save", type=Path, help="write every time series to this .npz file")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    ap.add_argument("--expand", action="store_true",
                    help="print the validated scenario with its fleet: section expanded, run nothing")
    ap.add_argument("--allow-large", action="store_true",
                    help="run even if the series would take most of this machine's memory")
    args = ap.parse_args(argv)

    from fleet_core.budget import estimate, refusal_message, refusals
    from fleet_core.errors import DivergenceError, ScenarioError
    from fleet_core.metrics import (MetricsAccumulator, message_rates, messages_table, metrics_dict, metrics_table,
                                    run_metrics)
    from fleet_core.requirements import SeriesCollector, evaluate_series, requirements_table, violated
    from fleet_core.scenario import load_scenario
    from fleet_core.simulator import simulate

    from .machine import available_memory

    try:
        scenario = load_scenario(args.scenario)
        if args.duration is not None:
            scenario = scenario.with_duration(args.duration)
        if args.communication is not None:
            scenario = scenario.with_communication(args.communication)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.expand:
        print(scenario.to_yaml(), end="")
        return 0
    est = estimate(scenario)
    # without --save the series are not held (the figures are taken block by block)
    why = refusals(est, available_memory=available_memory() if args.save else None)
    if why and not args.allow_large:
        print(f"error: {refusal_message(str(args.scenario), est, why)}", file=sys.stderr)
        return 2
    for spec in scenario.outside_plants():  # in-process, the follower's model stands in for its outside plant
        print(f"note: {spec.path}: an outside plant runs only in a distributed free-running run; simulated "
              "here with the follower's model (plant_model and thrusters, if given)", file=sys.stderr)
    names = [f.name for f in scenario.followers]
    theta = [f.theta for f in scenario.followers]
    # Without --save no series is kept: the figures are accumulated block by
    # block as the run goes (a hundred followers: tens of MB instead of ~1 GB).
    acc = MetricsAccumulator(len(names), scenario.control_period, args.window_start)
    kept = SeriesCollector() if scenario.requirements else None  # what the requirements read, kept

    def take(k0: int, block: dict[str, Any]) -> None:
        if kept is not None:
            kept(k0, block)
        acc.add(block["t"], block["eta"], block["p0"], block["thetahat"], block["tau"], block["q_eta"], block["q_vbar"])

    t0 = time.perf_counter()
    try:
        if args.save:
            result = simulate(scenario)
        else:
            result = simulate(scenario, record="metrics", keep=False, on_block=take)
    except DivergenceError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0
    if args.save:
        metrics = run_metrics(
            names, result.t, result["eta"], result["p0"], result["thetahat"], result["tau"], result["q_eta"],
            result["q_vbar"], scenario.control_period, theta=theta, window_start=args.window_start,
        )
    else:
        metrics = acc.result(names, theta)
    if args.save:
        result.save(args.save)
    K = len(result.t)
    span = K * scenario.control_period
    rates = message_rates(result.messages, span)
    verdicts = evaluate_series(scenario.requirements, names, scenario.control_period,
                               result.series if args.save else (kept.series() if kept else {}),
                               result.messages) if scenario.requirements else []
    failed = violated(verdicts)
    if args.json:
        print(json.dumps({"scenario": scenario.name, "steps": K, "wall_s": wall,
                          "communication": scenario.communication.to_document(),
                          "followers": [{**m, "messages_per_s": r} for m, r in zip(metrics_dict(metrics), rates)],
                          "requirements": [v.to_dict() for v in verdicts], "violated": failed},
                         indent=2))
    else:
        print(f"{scenario.name}: {K} steps, t in [0, {span:.2f}] s, "
              f"{wall:.2f} s wall ({K / wall:.0f} steps/s)")
        print(metrics_table(metrics, args.window_start))
        print()
        print(messages_table(names, rates, scenario.communication.preset))
        if verdicts:
            print()
            print(requirements_table(verdicts))
        if args.save:
            print(f"series saved to {args.save}")
    if failed:
        print(f"error: requirement(s) violated: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
