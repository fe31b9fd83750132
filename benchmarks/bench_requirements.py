#!/usr/bin/env python3
"""bench_requirements [RUN_OR_BAG]: wall time of four requirements over the full paper horizon (target <= 3 s).

Four formulas (the issue's: a bounded always, an unbounded always, a bounded
eventually, an implies with a nested eventually) over the paper example's
31,416 ticks and three followers, evaluated with fleet_core.requirements
(RTAMT's parser, NumPy / SciPy evaluation):

* in-process: on the series of ``fleet_core.simulator.simulate`` (the
  simulation itself not timed);
* from the bag (with a path: a run directory or bag of the full paper
  example, lockstep or free-running): reading the signals from the bag and
  evaluating, as ``check`` does. Record one with::

    python scripts/run.py scenarios/paper_example.yaml --group all --run-dir /tmp/full --no-report

Prints the median and best of ``--repeat`` evaluations, and the parse time.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
TARGET_S = 3.0
FORMULAS = {
    "bounded": "always[20:300](err < 0.05)",
    "tau_cap": "always(tau < 1000)",
    "reaches": "eventually[0:50](err < 0.1)",
    "recovers": "always((err > 0.1) implies eventually[0:10](err < 0.05))",
}


def _timed(fn: Any, repeat: int) -> tuple[float, float, Any]:
    walls = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls), min(walls), out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_requirements", description=__doc__.split("\n")[0])
    p.add_argument("path", nargs="?", type=Path, help="a recorded full paper run (run directory or bag)")
    p.add_argument("--repeat", type=int, default=5, help="evaluations (default 5)")
    args = p.parse_args(argv)

    from fleet_core.requirements import evaluate_series, parse_requirements
    from fleet_core.scenario import load_scenario
    from fleet_core.simulator import simulate

    scenario = load_scenario(ROOT / "scenarios" / "paper_example.yaml")
    names = [f.name for f in scenario.followers]
    t0 = time.perf_counter()
    reqs, problems = parse_requirements(FORMULAS, names)
    t_parse = time.perf_counter() - t0
    assert not problems, problems
    result = simulate(scenario, record="metrics")
    K = len(result.t)

    def in_process() -> Any:
        return evaluate_series(reqs, names, scenario.control_period, result.series, result.messages)

    med, best, verdicts = _timed(in_process, args.repeat)
    ok = med <= TARGET_S
    print(f"in-process: {len(reqs)} formulas x {len(names)} followers x {K} ticks: median {med:.3f} s, best "
          f"{best:.3f} s (parse {t_parse:.3f} s) -> {'met' if ok else 'NOT met'} (target <= {TARGET_S:g} s)")
    for v in verdicts:
        print(f"  {v.name:9s} {v.formula:58s} robustness {v.robustness:.4g}")
    if args.path is None:
        return 0 if ok else 1

    import dataclasses

    from fleet_analysis.recording import open_recording
    from fleet_analysis.requirements_check import free_requirements, lockstep_requirements
    from fleet_core.timing import RunMode

    t0 = time.perf_counter()
    rec = open_recording(args.path)
    rec = dataclasses.replace(rec, scenario=dataclasses.replace(rec.scenario, requirements=reqs))
    if rec.mode is RunMode.FREE:
        from fleet_analysis.free_load import load_free

        free = load_free(rec)
        t_load = time.perf_counter() - t0

        def from_bag() -> Any:
            return free_requirements(free)
    else:
        from fleet_analysis.lockstep_check import policy_traffic
        from fleet_analysis.lockstep_load import load_lockstep

        run = load_lockstep(rec)
        sent = {w.topic: w.messages for w in policy_traffic(run)}
        t_load = time.perf_counter() - t0

        def from_bag() -> Any:
            return lockstep_requirements(run, sent)

    med_b, best_b, verdicts_b = _timed(from_bag, args.repeat)
    ok_b = med_b <= TARGET_S
    print(f"from the bag ({rec.mode.value}, {args.path}): the signals from the bag's series (free-running: "
          f"sampled on the tick grid, input ages) and evaluated: median {med_b:.3f} s, best {best_b:.3f} s -> "
          f"{'met' if ok_b else 'NOT met'} (target <= {TARGET_S:g} s); reading the bag itself (check's load, not "
          f"counted): {t_load:.2f} s")
    for v in verdicts_b:
        print(f"  {v.name:9s} robustness {v.robustness:.4g}")
    return 0 if ok and ok_b else 1


if __name__ == "__main__":
    sys.exit(main())
