"""Checks that a run's bag holds every message of every completed step.

The rule itself is fleet_analysis.step_sequence.TopicSteps.shortfall, which the offline check uses too.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fleet_analysis.step_sequence import TopicSteps
from fleet_bag import BagError, open_bag
from fleet_core.layouts import SAMPLE_LEAVES, SWEEP_LEAVES
from fleet_core.timing import RunMode
from fleet_ros.topics import INTRUDERS_TOPIC, LINKS_TOPIC, RESTARTS_TOPIC

from .rundir import RunPlan


def verify_bag(plan: RunPlan, completed_steps: int, bag_dir: Path, *, exact: bool = True) -> tuple[bool, list[str]]:
    """(ok, report lines): per-step topics must hold steps 0..completed_steps-1, in order, once each.

    ``exact``: nothing beyond them either (a finished run); an interrupted run
    may hold the beginnings of the step it was in.
    """
    lines: list[str] = []
    try:
        bag = open_bag(bag_dir)
    except BagError as exc:
        return False, [f"bag {bag_dir}: {exc}"]
    if plan.mode == RunMode.FREE:
        return _verify_free(plan, bag, bag_dir)
    ok = True
    period_ns = plan.scenario.period_ns
    for topic, want in plan.expected_counts(completed_steps).items():
        info = bag.topics.get(topic)
        if want == 0:
            continue
        if info is None:
            ok = False
            lines.append(f"missing topic {topic}")
            continue
        stamps = np.asarray(bag.read_arrays(topic, ["stamp_ns"])["stamp_ns"] if info.count else np.zeros(0),
                            dtype=np.int64)
        leaf = topic.rsplit("/", 1)[-1]
        steps = TopicSteps(topic, stamps // period_ns, int(np.count_nonzero(stamps % period_ns)),
                           per_step=max(1, plan.alpha_sweeps - 1) if leaf in SWEEP_LEAVES else 1,
                           plant=leaf in SAMPLE_LEAVES)
        problem = steps.shortfall(completed_steps, exact=exact)
        if problem:
            ok = False
            lines.append(problem)
    total = sum(t.count for t in bag.topics.values())
    summary = (f"bag {bag_dir}: {total} messages on {len(bag.topics)} topics; "
               + ("every message of every completed step is present"
                  if ok else f"{len(lines)} topic(s) incomplete"))
    if bag.truncated:
        summary += " (the MCAP file is truncated: it was not closed)"
    return ok, [summary, *lines]


def _verify_free(plan: RunPlan, bag: Any, bag_dir: Path) -> tuple[bool, list[str]]:
    """Free-running run: every topic of the run recorded (the offline check does the rest)."""
    # the graph monitor's reports are events: a clean run has none; the links' counters exist with link faults only,
    # the restarts with --respawn only
    missing = [t for t, _ in plan.topology.topics()
               if t not in (INTRUDERS_TOPIC, LINKS_TOPIC, RESTARTS_TOPIC)
               and (t not in bag.topics or not bag.topics[t].count)]
    total = sum(t.count for t in bag.topics.values())
    summary = (f"bag {bag_dir}: {total} messages on {len(bag.topics)} topics; "
               + ("every topic of the run is recorded" if not missing else f"{len(missing)} topic(s) without messages"))
    if bag.truncated:
        summary += " (the MCAP file is truncated: it was not closed)"
    return not missing, [summary, *(f"no message on {t}" for t in missing)]
