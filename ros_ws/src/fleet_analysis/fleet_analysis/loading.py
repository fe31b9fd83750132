"""Loading a recorded run for checking: the bag, its recorded scenario, the per-step series.

:func:`load_recorded` reads a run directory, a bag directory or an ``.mcap`` file
with fleet_bag (no rclpy), finds the run's topics from the scenario stored in the
bag and the message layouts (:mod:`fleet_core.layouts`), and returns the series of
its complete steps in the layout of the in-process simulator.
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

from fleet_bag import Bag, BagError, open_bag
from fleet_core.errors import ScenarioError
from fleet_core.layouts import (DERIVED_LEAVES, FOLLOWER_QUANTITIES, LAYOUTS, LEADER_QUANTITIES, SAMPLE_LEAVES,
                                STEP_LEAVES, SWEEP_LEAVES, VECTOR3)
from fleet_core.scenario import Scenario, load_scenario, parse_scenario
from fleet_core.simulator import VECTOR_SERIES
from fleet_core.vessel import body_velocity

from . import invariants as inv

PLANT_LEAVES = SAMPLE_LEAVES  # per-step topics with K + 1 messages
#: (leaf, type) -> value fields of layouts that bags recorded by earlier versions use:
#: thetahat, thetahat_dot, kappa were vector.x/y/z of a Vector3Stamped before they became a JointState.
EARLIER_LAYOUTS: dict[tuple[str, str], tuple[str, ...]] = {("thetahat", VECTOR3): LAYOUTS[VECTOR3].fields}
TICK_TOPIC = "/lockstep/tick"
TICK_TYPE = "rosgraph_msgs/msg/Clock"


class CheckInputError(Exception):
    """The input cannot be checked; the message names the file and what is wrong."""


def bag_path_of(path: Path) -> Path:
    """A run directory's bag, or the path itself."""
    p = Path(path)
    if (p / "bag").is_dir():
        return p / "bag"
    return p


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
class BagRun:
    """What every recorded run has, lockstep or free-running: where it is, its bag, its scenario."""

    path: Path
    bag_path: Path
    bag: Bag = field(repr=False)
    scenario: Scenario = field(repr=False)
    names: tuple[str, ...]


def recording_report(bag: Bag) -> tuple[dict[str, Any] | None, str | None]:
    """The recorder's ``recording_report`` metadata (complete steps, anomalies, DDS losses) and, when it
    is there but unreadable, a note saying so."""
    raw = bag.metadata.get("recording_report")
    if not raw:
        return None, None
    try:
        report = json.loads(raw)
    except json.JSONDecodeError:
        return None, "the recorder's recording_report metadata is not JSON (ignored)"
    if not isinstance(report, dict):
        return None, "the recorder's recording_report metadata is not a JSON object (ignored)"
    return report, None


def cut_part_notes(report: Mapping[str, Any] | None) -> list[str]:
    """A note per part its process could not close (recorded by parts, the process killed)."""
    return [f"the part of process {name} was not closed (the process was killed; its last message at "
            f"{end / 1e9:.3f} s): a part records each message before it is published, so it holds every "
            "message that left the process" for name, end in cut_parts(report).items()]


def cut_parts(report: Mapping[str, Any] | None) -> dict[str, int]:
    """Parts of a bag recorded by parts (fleet_bringup.parts) that their process could not close (it was
    killed): process -> log time of the part's last message."""
    out: dict[str, int] = {}
    parts = (report or {}).get("parts")
    if not isinstance(parts, Mapping):
        return out
    for name, info in parts.items():
        if isinstance(info, Mapping) and info.get("truncated"):
            end = info.get("end_ns")
            out[str(name)] = int(end) if isinstance(end, int) else 0
    return out


@dataclass
class RecordedRun(BagRun):
    """A recorded run over its ``steps`` complete steps (index k = step k)."""

    steps: int
    expected_steps: int | None
    t: NDArray[np.float64] = field(repr=False)
    #: SimulationResult-shaped series plus ``kappa`` (K, N)
    series: dict[str, NDArray[np.float64]] = field(repr=False)
    sweeps: int
    alpha_sweep: dict[int, NDArray[np.float64]] = field(repr=False)
    alpha_dot_sweep: dict[int, NDArray[np.float64]] = field(repr=False)
    topic_steps: list[inv.TopicSteps] = field(repr=False)
    #: steps the most advanced per-step topic reaches (> steps when a topic has a gap)
    reached_steps: int
    #: serialized size of every message of every topic, in bag order
    sizes: dict[str, NDArray[np.int64]] = field(repr=False)
    truncated: bool
    truncation: str
    recorder_report: dict[str, Any] | None
    notes: list[str]
    #: a run without the derived topics (publish_derived false): the control law recomputed from the
    #: recorded inputs (fleet_analysis.invariants.recompute_control), whose e1, e2, thetahat, thetahat_dot,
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
        return self.truncated or (self.expected_steps is not None and self.reached_steps < self.expected_steps)

    @property
    def duration(self) -> float:
        """Run time covered, K T [s]."""
        return self.steps * self.scenario.control_period


def serialized_sizes(bag: Bag, topic: str) -> NDArray[np.int64]:
    """Serialized (CDR) size of every message of ``topic`` in log-time order, from the chunk index.

    Uses the reader's message positions (no message is copied); falls back to
    iterating the raw messages when the reader does not expose them.
    """
    chans = getattr(bag, "_chan", {}).get(topic)
    if chans and all(hasattr(f, "data_span") for f, _ in chans):
        lengths = [f.data_span(cid)[1] for f, cid in chans]
        if len(chans) == 1:
            return np.asarray(lengths[0], dtype=np.int64)
        order = np.argsort(np.concatenate([f.times[c] for f, c in chans]), kind="stable")
        return np.concatenate(lengths).astype(np.int64)[order]
    return np.fromiter((len(raw) for _, _, raw in bag.raw_messages([topic])), dtype=np.int64)


def _doc_diff(a: Any, b: Any, path: str = "") -> list[str]:
    """Where two parsed YAML documents differ (recorded a, file b)."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        out: list[str] = []
        for key in list(a) + [k for k in b if k not in a]:
            sub = f"{path}.{key}" if path else str(key)
            if key not in b:
                out.append(f"{sub}: only in the recorded scenario")
            elif key not in a:
                out.append(f"{sub}: only in the file")
            else:
                out += _doc_diff(a[key], b[key], sub)
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} entries recorded, {len(b)} in the file"]
        out = []
        for j, (x, y) in enumerate(zip(a, b)):
            out += _doc_diff(x, y, f"{path}[{j}]")
        return out
    if a != b and not (isinstance(a, (int, float)) and isinstance(b, (int, float)) and float(a) == float(b)):
        return [f"{path}: recorded {a!r}, file {b!r}"]
    return []


def compare_scenario(recorded: Scenario, file: Path, bag_path: Path) -> list[str]:
    """Differences between the recorded scenario and a scenario file (raises CheckInputError if unreadable).

    The horizon may differ (``run.py --duration``); it is returned as a note
    prefixed ``note:``, every other difference is a mismatch.
    """
    try:
        given = load_scenario(file)
    except ScenarioError as exc:
        raise CheckInputError(f"--scenario {file}: {exc}") from exc
    rec_doc = yaml.safe_load(recorded.to_yaml())
    file_doc = yaml.safe_load(given.to_yaml())
    notes = []
    if not math.isclose(recorded.duration, given.duration, rel_tol=1e-12):
        notes.append(f"note: recorded duration {recorded.duration:g} s, file {given.duration:g} s "
                     "(a --duration override)")
    rec_doc.pop("duration", None)
    file_doc.pop("duration", None)
    diffs = _doc_diff(rec_doc, file_doc)
    if diffs:
        shown = "; ".join(diffs[:8]) + (f"; ... ({len(diffs)} differences)" if len(diffs) > 8 else "")
        raise CheckInputError(f"{bag_path}: recorded scenario {recorded.name!r} does not match {file}: {shown}")
    return notes


def recorded_scenario(bag: Bag, bag_path: Path) -> Scenario:
    """The scenario a bag was recorded from (its ``scenario.yaml`` attachment)."""
    raw = bag.attachments.get("scenario.yaml")
    if raw is None:
        where = f" ({_truncation(bag)})" if bag.truncated else ""
        raise CheckInputError(f"{bag_path}: no scenario.yaml attachment: not a bag recorded by scripts/run.py{where}")
    try:
        return parse_scenario(yaml.safe_load(raw.decode("utf-8")), source=f"{bag_path} (recorded scenario)")
    except (yaml.YAMLError, UnicodeDecodeError, ScenarioError) as exc:
        raise CheckInputError(f"{bag_path}: recorded scenario is unreadable: {exc}") from exc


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


def open_run_bag(path: Path | str) -> tuple[Path, Path, Bag]:
    """(the path given, the bag's path, the open bag) of a run directory or bag; CheckInputError if unreadable."""
    given = Path(path)
    if not given.exists():
        raise CheckInputError(f"{given}: no such file or directory")
    bag_path = bag_path_of(given)
    try:
        return given, bag_path, open_bag(bag_path)
    except BagError as exc:
        raise CheckInputError(str(exc)) from exc


def load_recorded(path: Path | str, *, scenario_file: Path | None = None) -> RecordedRun:
    """Read a run directory or bag for checking; raises CheckInputError on bad input."""
    given, bag_path, bag = open_run_bag(path)
    scenario = recorded_scenario(bag, bag_path)
    notes: list[str] = []
    if scenario_file is not None:
        notes += compare_scenario(scenario, Path(scenario_file), bag_path)
    names = tuple(f.name for f in scenario.followers)
    sweeps = _graph_sweeps(bag, scenario, bag_path)
    cyclic = sweeps > 1
    topics = run_topics(names, cyclic=cyclic, derived=scenario.publish_derived)
    wanted = list(topics)
    missing = [t for t in wanted if t not in bag.topics]
    truncation = _truncation(bag)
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
    topic_steps: list[inv.TopicSteps] = []
    try:
        for topic in wanted:
            leaf = topic.rsplit("/", 1)[-1]
            fields = topics[topic][1]
            arr = bag.read_arrays(topic, ["stamp_ns", *fields])
            stamps = np.asarray(arr["stamp_ns"], dtype=np.int64)
            topic_steps.append(inv.TopicSteps(
                topic, stamps // period_ns, int(np.count_nonzero(stamps % period_ns)),
                per_step=(sweeps - 1) if leaf in SWEEP_LEAVES else 1, plant=leaf in PLANT_LEAVES))
            if fields:
                values[topic] = _values(arr, fields, len(stamps), topic, bag_path)
    except BagError as exc:
        raise CheckInputError(str(exc)) from exc

    K = min(ts.complete_steps() for ts in topic_steps)
    if K == 0 and not any(inv.describe_sequence_problem(ts) or ts.off_grid for ts in topic_steps):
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
    sizes = {topic: serialized_sizes(bag, topic) for topic in bag.topics}
    expected = bag.metadata.get("steps")
    report, problem = recording_report(bag)
    if problem:
        notes.append(problem)
    notes += cut_part_notes(report)
    if report and report.get("anomaly_count"):
        notes.append(f"the recorder logged {report['anomaly_count']} sequence anomalies: "
                     + "; ".join(str(a) for a in report.get("anomalies", [])[:3]))
    return RecordedRun(
        path=given, bag_path=bag_path, bag=bag, scenario=scenario, names=names, steps=K,
        expected_steps=int(expected) if expected and str(expected).isdigit() else None,
        t=np.arange(K, dtype=np.float64) * scenario.control_period, series=series, sweeps=sweeps,
        alpha_sweep=alpha_sweep, alpha_dot_sweep=alpha_dot_sweep, topic_steps=topic_steps,
        reached_steps=inv.reached_steps(topic_steps), sizes=sizes,
        truncated=bag.truncated, truncation=truncation, recorder_report=report, notes=notes, derived=derived,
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
    ref = inv.recompute_control(scenario, series, sweeps=sweeps, alpha_sweep=alpha_sweep,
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


def _truncation(bag: Bag) -> str:
    """Where and why a truncated bag ends ('' for a complete one)."""
    for info in bag.files:
        if info.truncated:
            return (f"{info.path.name} is truncated: {info.reason}; valid data ends at byte "
                    f"{info.valid_bytes} of {info.size}")
    return ""
