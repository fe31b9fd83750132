"""A lockstep recording, read: the per-step series of its complete steps.

:func:`load_lockstep` finds the run's topics in an open recording
(:mod:`.recording`) from its recorded scenario and the message layouts
(:mod:`fleet_core.layouts`) and returns the series of its complete steps in the
layout of the in-process simulator.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from fleet_bag import Bag, BagError
from fleet_core.layouts import (DERIVED_LEAVES, FOLLOWER_QUANTITIES, LAYOUTS, LEADER_QUANTITIES, SAMPLE_LEAVES,
                                STEP_LEAVES, SWEEP_LEAVES, VECTOR3)
from fleet_core.scenario import Scenario
from fleet_core.simulator import VECTOR_SERIES
from fleet_core.vessel import body_velocity

from .control_law import recompute_control
from .recording import CheckInputError, Recording, open_recording
from .step_sequence import TopicSteps, describe_sequence_problem, reached_steps

PLANT_LEAVES = SAMPLE_LEAVES  # per-step topics with K + 1 messages
#: (leaf, type) -> value fields of layouts that bags recorded by earlier versions use:
#: thetahat, thetahat_dot, kappa were vector.x/y/z of a Vector3Stamped before they became a JointState.
EARLIER_LAYOUTS: dict[tuple[str, str], tuple[str, ...]] = {("thetahat", VECTOR3): LAYOUTS[VECTOR3].fields}
TICK_TOPIC = "/lockstep/tick"
TICK_TYPE = "rosgraph_msgs/msg/Clock"


def run_topics(names: tuple[str, ...], *, cyclic: bool, derived: bool = True) -> dict[str, tuple[str, tuple[str, ...]]]:
    """topic -> (message type, value fields) of every topic the check reads, per-step ones first
    (``derived``: the run published DERIVED_LEAVES)."""
    out: dict[str, tuple[str, tuple[str, ...]]] = {}
    for leaf in STEP_LEAVES:
        if leaf in DERIVED_LEAVES and not derived:
            continue
        q = FOLLOWER_QUANTITIES[leaf]
        out.update({f"/{ns}/{leaf}": (q.msgtype, q.fields) for ns in names})
    out.update({f"/leader/{leaf}": (q.msgtype, q.fields) for leaf, q in LEADER_QUANTITIES.items()})
    out[TICK_TOPIC] = (TICK_TYPE, ())
    if cyclic:
        for ns in names:
            for leaf in SWEEP_LEAVES:
                q = FOLLOWER_QUANTITIES[leaf]
                out[f"/{ns}/{leaf}"] = (q.msgtype, q.fields)
    return out


@dataclass
class RecordedRun(Recording):
    """A recorded run over its ``steps`` complete steps (index k = step k)."""

    steps: int
    #: steps the run was started for (the bag's ``steps`` metadata, else the recorded scenario's)
    expected_steps: int
    t: NDArray[np.float64] = field(repr=False)
    #: SimulationResult-shaped series plus ``kappa`` (K, N)
    series: dict[str, NDArray[np.float64]] = field(repr=False)
    sweeps: int
    alpha_sweep: dict[int, NDArray[np.float64]] = field(repr=False)
    alpha_dot_sweep: dict[int, NDArray[np.float64]] = field(repr=False)
    topic_steps: list[TopicSteps] = field(repr=False)
    #: steps the most advanced per-step topic reaches (> steps when a topic has a gap)
    reached_steps: int
    #: a run without the derived topics (publish_derived false): the control law recomputed from the
    #: recorded inputs (fleet_analysis.control_law.recompute_control), whose e1, e2, thetahat, thetahat_dot,
    #: kappa stand in the series; None when the run published them
    derived: dict[str, NDArray[np.float64]] | None = field(default=None, repr=False)

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.series[name]

    @property
    def period(self) -> float:
        return self.scenario.control_period

    @property
    def recorded_duration(self) -> float:
        """Run time the recording reaches (its most advanced per-step topic) [s]: the base of per-topic rates."""
        return self.reached_steps * self.scenario.control_period

    @property
    def partial_last_step_ok(self) -> bool:
        """A cut bag or a run stopped early may leave its last step partial on some topics."""
        return self.truncated or self.reached_steps < self.expected_steps

    @property
    def duration(self) -> float:
        """Run time covered, K T [s]."""
        return self.steps * self.scenario.control_period


def _graph_sweeps(bag: Bag, scenario: Scenario, bag_path: Path) -> int:
    g = scenario.graph
    computed = 1 if g.is_acyclic else g.jacobi_sweeps()
    raw = bag.attachments.get("graph.yaml")
    if raw is not None:
        try:
            doc = yaml.safe_load(raw.decode("utf-8"))
            recorded = int(doc["alpha_sweeps"])
        except (yaml.YAMLError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
            raise CheckInputError(f"{bag_path}: graph.yaml attachment is unreadable: {exc}") from exc
        if recorded != computed:
            raise CheckInputError(f"{bag_path}: graph.yaml attachment says alpha_sweeps = {recorded}, the recorded "
                                  f"scenario's graph gives {computed}")
    return computed


def load_recorded(path: Path | str, *, scenario_file: Path | None = None) -> RecordedRun:
    """Open a lockstep run directory or bag and read it for checking; raises CheckInputError on bad input."""
    return load_lockstep(open_recording(path, scenario_file=scenario_file))


def load_lockstep(rec: Recording) -> RecordedRun:
    """The series of a lockstep recording's complete steps; raises CheckInputError when it cannot be read as one."""
    bag, bag_path, scenario = rec.bag, rec.bag_path, rec.scenario
    notes = list(rec.notes)
    names = rec.names
    sweeps = _graph_sweeps(bag, scenario, bag_path)
    cyclic = sweeps > 1
    topics = run_topics(names, cyclic=cyclic, derived=scenario.publish_derived)
    wanted = list(topics)
    missing = [t for t in wanted if t not in bag.topics]
    truncation = rec.truncation
    if missing:
        shown = ", ".join(missing[:8]) + (f", ... ({len(missing)} in all)" if len(missing) > 8 else "")
        raise CheckInputError(f"{bag_path}: not a complete fleet run bag: topic(s) missing: {shown}"
                              + (f" ({truncation})" if truncation else ""))
    for topic, (want, _) in list(topics.items()):
        have = bag.topics[topic].msgtype
        earlier = EARLIER_LAYOUTS.get((topic.rsplit("/", 1)[-1], have))
        if earlier is not None:  # a bag recorded before the layout changed
            topics[topic] = (have, earlier)
        elif have != want:
            raise CheckInputError(f"{bag_path}: topic {topic} has type {have}, expected {want}")

    period_ns = scenario.period_ns
    values: dict[str, NDArray[np.float64]] = {}
    topic_steps: list[TopicSteps] = []
    try:
        for topic in wanted:
            leaf = topic.rsplit("/", 1)[-1]
            fields = topics[topic][1]
            arr = bag.read_arrays(topic, ["stamp_ns", *fields])
            stamps = np.asarray(arr["stamp_ns"], dtype=np.int64)
            topic_steps.append(TopicSteps(
                topic, stamps // period_ns, int(np.count_nonzero(stamps % period_ns)),
                per_step=(sweeps - 1) if leaf in SWEEP_LEAVES else 1, plant=leaf in PLANT_LEAVES))
            if fields:
                values[topic] = _values(arr, fields, len(stamps), topic, bag_path)
    except BagError as exc:
        raise CheckInputError(str(exc)) from exc

    K = min(ts.complete_steps() for ts in topic_steps)
    if K == 0 and not any(describe_sequence_problem(ts) or ts.off_grid for ts in topic_steps):
        raise CheckInputError(f"{bag_path}: the bag holds no complete control step"
                              + (f" ({truncation})" if truncation else ""))
    series: dict[str, NDArray[np.float64]] = {}
    for name in VECTOR_SERIES:  # each recorded on the topic of the same leaf
        if f"/{names[0]}/{name}" in topics:
            series[name] = np.stack([values[f"/{ns}/{name}"][:K] for ns in names], axis=1)
    if scenario.publish_derived:
        th = np.stack([values[f"/{ns}/thetahat"][:K] for ns in names], axis=1)
        for j, name in enumerate(FOLLOWER_QUANTITIES["thetahat"].values):  # thetahat, thetahat_dot, kappa
            series[name] = np.ascontiguousarray(th[:, :, j])
    for leaf in LEADER_QUANTITIES:
        series[leaf] = values[f"/leader/{leaf}"][:K]
    alpha_sweep: dict[int, NDArray[np.float64]] = {}
    alpha_dot_sweep: dict[int, NDArray[np.float64]] = {}
    if cyclic:
        for i, ns in enumerate(names):
            alpha_sweep[i] = values[f"/{ns}/alpha_sweep"][:K * (sweeps - 1)].reshape(K, sweeps - 1, 3)
            alpha_dot_sweep[i] = values[f"/{ns}/alpha_dot_sweep"][:K * (sweeps - 1)].reshape(K, sweeps - 1, 3)
    derived = None if scenario.publish_derived else derive_values(scenario, series, sweeps, alpha_sweep,
                                                                   alpha_dot_sweep)
    report = rec.recorder_report
    if report and report.get("anomaly_count"):
        notes.append(f"the recorder logged {report['anomaly_count']} sequence anomalies: "
                     + "; ".join(str(a) for a in report.get("anomalies", [])[:3]))
    planned = rec.planned_steps
    return RecordedRun(
        **{**rec.recording_fields(), "notes": notes}, steps=K,
        expected_steps=planned if planned is not None else scenario.steps,
        t=np.arange(K, dtype=np.float64) * scenario.control_period, series=series, sweeps=sweeps,
        alpha_sweep=alpha_sweep, alpha_dot_sweep=alpha_dot_sweep, topic_steps=topic_steps,
        reached_steps=reached_steps(topic_steps), derived=derived,
    )


def derive_values(scenario: Scenario, series: dict[str, NDArray[np.float64]], sweeps: int,
                  alpha_sweep: Mapping[int, NDArray[np.float64]],
                  alpha_dot_sweep: Mapping[int, NDArray[np.float64]]) -> dict[str, NDArray[np.float64]]:
    """The values a run did not publish (DERIVED_LEAVES), put into ``series`` from its recorded inputs.

    e1, e2, thetahat, thetahat_dot, kappa: the control law recomputed from the inputs each controller was
    allowed to see, the thetahat chain stepped as the controller steps it (the same kernels and operations,
    so the very bits a publishing run records); v = J(psi)^T vbar from the plant's samples (to a few ulps).
    Returns the recomputation, which check (d) then compares with the recorded tau, alpha and alpha_dot.
    """
    ref = recompute_control(scenario, series, sweeps=sweeps, alpha_sweep=alpha_sweep,
                                alpha_dot_sweep=alpha_dot_sweep)
    for name in ("e1", "e2", "thetahat", "thetahat_dot", "kappa"):
        series[name] = ref[name]
    series["v"] = body_velocity(series["eta"], series["vbar"])
    return ref


def _values(arr: Mapping[str, Any], fields: tuple[str, ...], n: int, topic: str, bag_path: Path) -> NDArray[np.float64]:
    """The n x 3 values of a topic: three float64 fields, or one float64[3] (a named quantity)."""
    if not n:
        return np.zeros((0, 3))
    if len(fields) == 3:
        return np.stack([np.asarray(arr[f], dtype=np.float64) for f in fields], axis=1)
    try:
        out = np.asarray(arr[fields[0]], dtype=np.float64)
    except (TypeError, ValueError) as exc:  # ragged sequences
        raise CheckInputError(f"{bag_path}: topic {topic}: {fields[0]} is not 3 values in every message") from exc
    if out.shape != (n, 3):
        raise CheckInputError(f"{bag_path}: topic {topic}: {fields[0]} has shape {out.shape[1:]}, expected (3,)")
    return out
