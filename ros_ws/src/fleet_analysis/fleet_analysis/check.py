"""check RUN_OR_BAG: figures of merit and invariants of a recorded fleet run.

Reads the bag with fleet_bag (no rclpy), then reports per follower the
tracking error |p_i - p0| (summary, RMS and max after the transient),
thetahat against the true theta, peak |tau|, quantizer output changes,
messages and bytes per topic, and what the quantized topics would cost if
published only on change against the raw state topics. It evaluates the
invariants of :mod:`fleet_analysis.invariants` (a)-(d).

Exit status: 0 every invariant holds, 1 an invariant fails, 2 bad input
(missing path, unreadable or truncated-to-nothing MCAP, topics missing,
recorded scenario different from ``--scenario``). A bag cut short (killed
recorder) is checked up to its last complete step; the report says where
it ends.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from fleet_bag import Bag, BagError, open_bag
from fleet_core.errors import ScenarioError
from fleet_core.metrics import DEFAULT_WINDOW_START, FollowerMetrics, run_metrics, tracking_error
from fleet_core.scenario import Scenario, load_scenario, parse_scenario
from fleet_ros.topics import SAMPLE_LEAVES, TOPIC_TABLE, topology_of

from . import invariants as inv
from .series import LEADER_TOPICS, VECTOR_TOPICS, bag_path_of

EXIT_OK = 0
EXIT_INVARIANT = 1
EXIT_BAD_INPUT = 2

PLANT_LEAVES = SAMPLE_LEAVES  # per-step topics with K + 1 messages
THETAHAT_FIELDS = ("vector.x", "vector.y", "vector.z")
SWEEP_FIELDS = {
    "alpha_sweep": ("twist.linear.x", "twist.linear.y", "twist.angular.z"),
    "alpha_dot_sweep": ("accel.linear.x", "accel.linear.y", "accel.angular.z"),
}
#: topic name pattern -> message type, from the product's topic table
TOPIC_TYPES = {info.name: info.type for info in TOPIC_TABLE}


class CheckInputError(Exception):
    """The input cannot be checked; the message names the file and what is wrong."""


# ======================================================================== loading

@dataclass
class RecordedRun:
    """A recorded run over its ``steps`` complete steps (index k = step k)."""

    path: Path
    bag_path: Path
    bag: Bag = field(repr=False)
    scenario: Scenario = field(repr=False)
    names: tuple[str, ...]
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
    g = scenario.graph
    sweeps = _graph_sweeps(bag, scenario, bag_path)
    cyclic = sweeps > 1
    topo = topology_of(names, [[names[k] for k, _ in g.in_neighbours(i)] for i in range(g.N)],
                       [bool(b > 0) for b in g.b], cyclic=cyclic)
    per_step = topo.per_step_topics()
    sweep_topics = [f"/{ns}/{leaf}" for ns in names for leaf in SWEEP_FIELDS] if cyclic else []
    wanted = per_step + sweep_topics
    missing = [t for t in wanted if t not in bag.topics]
    truncation = _truncation(bag)
    if missing:
        shown = ", ".join(missing[:8]) + (f", ... ({len(missing)} in all)" if len(missing) > 8 else "")
        raise CheckInputError(f"{bag_path}: not a complete fleet run bag: topic(s) missing: {shown}"
                              + (f" ({truncation})" if truncation else ""))
    for topic in wanted:
        leaf = topic.rsplit("/", 1)[-1]
        pattern = "/{ns}/" + leaf if topic.startswith(tuple(f"/{ns}/" for ns in names)) else topic
        want = TOPIC_TYPES.get(pattern)
        have = bag.topics[topic].msgtype
        if want is not None and have != want:
            raise CheckInputError(f"{bag_path}: topic {topic} has type {have}, expected {want}")

    period_ns = scenario.period_ns
    values: dict[str, NDArray[np.float64]] = {}
    topic_steps: list[inv.TopicSteps] = []
    try:
        for topic in wanted:
            leaf = topic.rsplit("/", 1)[-1]
            if topic in (LEADER_TOPICS["p0"][0], LEADER_TOPICS["p0_dot"][0]):
                fields: tuple[str, ...] = LEADER_TOPICS["p0" if leaf == "p0" else "p0_dot"][1]
            elif leaf in VECTOR_TOPICS:
                fields = VECTOR_TOPICS[leaf][1]
            elif leaf == "thetahat":
                fields = THETAHAT_FIELDS
            elif leaf in SWEEP_FIELDS:
                fields = SWEEP_FIELDS[leaf]
            else:  # /lockstep/tick: stamps only
                fields = ()
            arr = bag.read_arrays(topic, ["stamp_ns", *fields])
            stamps = np.asarray(arr["stamp_ns"], dtype=np.int64)
            topic_steps.append(inv.TopicSteps(
                topic, stamps // period_ns, int(np.count_nonzero(stamps % period_ns)),
                per_step=(sweeps - 1) if leaf in SWEEP_FIELDS else 1, plant=leaf in PLANT_LEAVES))
            if fields:
                values[topic] = np.stack([np.asarray(arr[f], dtype=np.float64) for f in fields], axis=1) \
                    if len(stamps) else np.zeros((0, len(fields)))
    except BagError as exc:
        raise CheckInputError(str(exc)) from exc

    K = min(ts.complete_steps() for ts in topic_steps)
    if K == 0 and not any(inv.describe_sequence_problem(ts) or ts.off_grid for ts in topic_steps):
        raise CheckInputError(f"{bag_path}: the bag holds no complete control step"
                              + (f" ({truncation})" if truncation else ""))
    series: dict[str, NDArray[np.float64]] = {}
    for name, (leaf, _) in VECTOR_TOPICS.items():
        series[name] = np.stack([values[f"/{ns}/{leaf}"][:K] for ns in names], axis=1)
    th = np.stack([values[f"/{ns}/thetahat"][:K] for ns in names], axis=1)
    series["thetahat"] = np.ascontiguousarray(th[:, :, 0])
    series["thetahat_dot"] = np.ascontiguousarray(th[:, :, 1])
    series["kappa"] = np.ascontiguousarray(th[:, :, 2])
    for name, (topic, _) in LEADER_TOPICS.items():
        series[name] = values[topic][:K]
    alpha_sweep: dict[int, NDArray[np.float64]] = {}
    alpha_dot_sweep: dict[int, NDArray[np.float64]] = {}
    if cyclic:
        for i, ns in enumerate(names):
            alpha_sweep[i] = values[f"/{ns}/alpha_sweep"][:K * (sweeps - 1)].reshape(K, sweeps - 1, 3)
            alpha_dot_sweep[i] = values[f"/{ns}/alpha_dot_sweep"][:K * (sweeps - 1)].reshape(K, sweeps - 1, 3)
    sizes = {topic: serialized_sizes(bag, topic) for topic in bag.topics}
    expected = bag.metadata.get("steps")
    report = None
    raw_report = bag.metadata.get("recording_report")
    if raw_report:
        try:
            report = json.loads(raw_report)
        except json.JSONDecodeError:
            notes.append("the recorder's recording_report metadata is not JSON (ignored)")
    if report and report.get("anomaly_count"):
        notes.append(f"the recorder logged {report['anomaly_count']} sequence anomalies: "
                     + "; ".join(str(a) for a in report.get("anomalies", [])[:3]))
    return RecordedRun(
        path=given, bag_path=bag_path, bag=bag, scenario=scenario, names=names, steps=K,
        expected_steps=int(expected) if expected and str(expected).isdigit() else None,
        t=np.arange(K, dtype=np.float64) * scenario.control_period, series=series, sweeps=sweeps,
        alpha_sweep=alpha_sweep, alpha_dot_sweep=alpha_dot_sweep, topic_steps=topic_steps,
        reached_steps=inv.reached_steps(topic_steps), sizes=sizes,
        truncated=bag.truncated, truncation=truncation, recorder_report=report, notes=notes,
    )


def _truncation(bag: Bag) -> str:
    """Where and why a truncated bag ends ('' for a complete one)."""
    for info in bag.files:
        if info.truncated:
            return (f"{info.path.name} is truncated: {info.reason}; valid data ends at byte "
                    f"{info.valid_bytes} of {info.size}")
    return ""


# ======================================================================== analysis

@dataclass
class TrackingSummary:
    """|p_i - p0| over the run and after the transient, and the thetahat estimate."""

    name: str
    initial: float
    max: float
    t_max: float
    mean: float
    final: float
    rms_window: float
    max_window: float
    theta: float
    thetahat_final: float
    thetahat_error_final: float
    thetahat_error_max_window: float
    thetahat_error_mean_abs_window: float


@dataclass
class TopicStats:
    topic: str
    msgtype: str
    messages: int
    bytes: int
    per_step: bool

    @property
    def bytes_per_message(self) -> float:
        return self.bytes / self.messages if self.messages else 0.0


@dataclass
class QuantCost:
    """Transmissions and bytes of one state signal: raw every step vs quantized only on change."""

    name: str
    signal: str                 #: 'eta' or 'vbar'
    steps: int
    duration: float
    raw_messages: int           #: one per step
    raw_bytes: int
    on_change_messages: int     #: first sample + every sample where a component changed
    on_change_bytes: int

    def _per_s(self, count: int) -> float:
        return count / self.duration if self.duration else 0.0

    @property
    def raw_per_s(self) -> float:
        return self._per_s(self.raw_messages)

    @property
    def raw_bytes_per_s(self) -> float:
        return self._per_s(self.raw_bytes)

    @property
    def on_change_per_s(self) -> float:
        return self._per_s(self.on_change_messages)

    @property
    def on_change_bytes_per_s(self) -> float:
        return self._per_s(self.on_change_bytes)

    @property
    def ratio(self) -> float:
        """Fraction of the raw transmissions the quantized topic needs."""
        return self.on_change_messages / self.raw_messages if self.raw_messages else 0.0


@dataclass
class CheckReport:
    run: RecordedRun
    window_start: float
    window_used: str
    invariants: list[inv.InvariantResult]
    metrics: list[FollowerMetrics]
    tracking: list[TrackingSummary]
    topics: list[TopicStats]
    quant_cost: list[QuantCost]
    timings: dict[str, float]

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.invariants)

    @property
    def exit_code(self) -> int:
        return EXIT_OK if self.passed else EXIT_INVARIANT

    def ends(self) -> str:
        """Where the checked data ends, in words."""
        r = self.run
        T = r.period
        planned = r.expected_steps
        s = (f"checked steps 0..{r.steps - 1} (t = 0..{(r.steps - 1) * T:.2f} s)" if r.steps
             else "no complete step to check")
        if planned is not None:
            s += f", {r.steps} of {planned} planned steps"
        if r.reached_steps - r.steps > (1 if r.partial_last_step_ok else 0):
            s += (f"; the recording reaches step {r.reached_steps - 1} but a per-step topic breaks off at "
                  f"step {r.steps} (see (c))")
        if r.truncated:
            s += f"; the bag is cut short: {r.truncation}"
        elif planned is not None and r.reached_steps < planned:
            s += "; the run ended before its planned steps"
        return s


def quantization_cost(run: RecordedRun) -> list[QuantCost]:
    """Per follower and signal: raw state topic (one message per step) vs q published only on change."""
    out = []
    K = run.steps
    for i, ns in enumerate(run.names):
        for signal in ("eta", "vbar"):
            q = run.series[f"q_{signal}"][:, i, :]
            changed = np.zeros(K, dtype=bool)
            if K:
                changed[0] = True
                changed[1:] = np.any(q[1:] != q[:-1], axis=1)
            q_sizes = run.sizes[f"/{ns}/q_{signal}"][:K]
            raw_sizes = run.sizes[f"/{ns}/{signal}"][:K]
            out.append(QuantCost(ns, signal, K, run.duration, K, int(raw_sizes.sum()),
                                 int(changed.sum()), int(q_sizes[changed].sum())))
    return out


def tracking_summary(run: RecordedRun, window_start: float) -> tuple[list[TrackingSummary], str]:
    s = run.series
    err = tracking_error(s["eta"], s["p0"])
    mask = run.t >= window_start
    used = f"t >= {window_start:g} s"
    if not np.any(mask):
        mask = np.ones_like(run.t, dtype=bool)
        used = f"whole run, which ends before {window_start:g} s"
    out = []
    for i, f in enumerate(run.scenario.followers):
        e = err[:, i]
        ew = e[mask]
        th_err = s["thetahat"][:, i] - f.theta
        k_max = int(np.argmax(e))
        out.append(TrackingSummary(
            name=f.name, initial=float(e[0]), max=float(e[k_max]), t_max=float(run.t[k_max]), mean=float(e.mean()),
            final=float(e[-1]), rms_window=float(np.sqrt(np.mean(ew * ew))), max_window=float(ew.max()),
            theta=float(f.theta), thetahat_final=float(s["thetahat"][-1, i]),
            thetahat_error_final=float(th_err[-1]), thetahat_error_max_window=float(np.abs(th_err[mask]).max()),
            thetahat_error_mean_abs_window=float(np.abs(th_err[mask]).mean()),
        ))
    return out, used


def topic_stats(run: RecordedRun) -> list[TopicStats]:
    per_step = {ts.topic for ts in run.topic_steps}
    return [TopicStats(name, info.msgtype, info.count, int(run.sizes[name].sum()), name in per_step)
            for name, info in sorted(run.bag.topics.items())]


def evaluate(run: RecordedRun) -> tuple[list[inv.InvariantResult], dict[str, float]]:
    """The four invariants, with the wall time each took."""
    s = run.series
    timings: dict[str, float] = {}
    partial_ok = run.partial_last_step_ok
    complete = run.recorder_report.get("complete_steps") if run.recorder_report else None
    results: dict[str, inv.InvariantResult] = {}
    t0 = time.perf_counter()
    results["step_sequence"] = inv.check_step_sequence(
        run.topic_steps, partial_last_step_ok=partial_ok,
        recorder_complete=int(complete) if isinstance(complete, int) and not run.truncated else None)
    timings["step_sequence"] = time.perf_counter() - t0
    if run.steps == 0:
        for name in ("output_set", "quantizer_replay", "control_law"):
            results[name] = inv.not_checked(name, "not checked: the bag holds no complete step in sequence")
    else:
        t0 = time.perf_counter()
        results["output_set"] = inv.check_output_set(run.scenario, s["q_eta"], s["q_vbar"])
        timings["output_set"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        results["quantizer_replay"] = inv.check_quantizer_replay(run.scenario, s["eta"], s["vbar"], s["q_eta"],
                                                                 s["q_vbar"])
        timings["quantizer_replay"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        results["control_law"] = inv.check_control_law(run.scenario, s, sweeps=run.sweeps,
                                                       alpha_sweep=run.alpha_sweep,
                                                       alpha_dot_sweep=run.alpha_dot_sweep)
        timings["control_law"] = time.perf_counter() - t0
    return [results[name] for name in inv.INVARIANTS], timings


def analyse(path: Path | str, *, scenario_file: Path | None = None,
            window_start: float = DEFAULT_WINDOW_START) -> CheckReport:
    """Load, measure and check a run; raises :class:`CheckInputError` on bad input."""
    if not (math.isfinite(window_start) and window_start >= 0):
        raise CheckInputError(f"--window-start must be a finite time >= 0 s, got {window_start}")
    t0 = time.perf_counter()
    run = load_recorded(path, scenario_file=scenario_file)
    t_load = time.perf_counter() - t0
    invariants, timings = evaluate(run)
    t1 = time.perf_counter()
    metrics: list[FollowerMetrics] = []
    tracking: list[TrackingSummary] = []
    used = ""
    if run.steps:
        s = run.series
        metrics = run_metrics(run.names, run.t, s["eta"], s["p0"], s["thetahat"], s["tau"], s["q_eta"], s["q_vbar"],
                              run.period, theta=[f.theta for f in run.scenario.followers], window_start=window_start)
        tracking, used = tracking_summary(run, window_start)
    cost = quantization_cost(run)
    stats = topic_stats(run)
    timings = {"load": t_load, **timings, "metrics": time.perf_counter() - t1}
    return CheckReport(run, window_start, used, invariants, metrics, tracking, stats, cost, timings)


# ======================================================================== output

def _human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if abs(n) < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} GB"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], indent: str = "  ") -> list[str]:
    widths = [max(len(h), *(len(r[j]) for r in rows)) if rows else len(h) for j, h in enumerate(header)]
    fmt = indent + "  ".join(f"{{:<{w}}}" if j == 0 else f"{{:>{w}}}" for j, w in enumerate(widths))
    return [fmt.format(*header), *(fmt.format(*r) for r in rows)]


def format_text(rep: CheckReport) -> str:
    r = rep.run
    sc = r.scenario
    total_bytes = sum(t.bytes for t in rep.topics)
    lines = [
        f"check {r.bag_path}",
        f"  scenario {sc.name!r}: {sc.N} followers, T = {sc.control_period:g} s, variant {sc.variant}, "
        f"{'acyclic graph' if r.sweeps == 1 else f'graph with cycles ({r.sweeps} alpha sweeps)'}",
        f"  {r.bag.message_count} messages on {len(r.bag.topics)} topics, {_human_bytes(total_bytes)} serialized",
        f"  {rep.ends()}",
    ]
    lines += [f"  {n}" for n in r.notes]
    lines += ["", "Invariants:"]
    for res in rep.invariants:
        mark = "PASS" if res.passed else ("FAIL" if res.checked else "SKIP")
        lines.append(f"  {mark}  {res.title}")
        lines.append(f"        {res.reason}")
        lines += [f"        - {v}" for v in res.violations]
    if rep.tracking:
        lines += ["", f"Tracking error |p_i - p0| (eq. 19, p_i = eta_i) [m]; window {rep.window_used}:"]
        lines += _table(
            ["follower", "initial", "max", "at t [s]", "mean", "final", "RMS(window)", "max(window)"],
            [[x.name, f"{x.initial:.4g}", f"{x.max:.4g}", f"{x.t_max:.2f}", f"{x.mean:.4g}", f"{x.final:.4g}",
              f"{x.rms_window:.4g}", f"{x.max_window:.4g}"] for x in rep.tracking])
        lines += ["", "Adaptive estimate thetahat vs the true theta (scenario):"]
        lines += _table(
            ["follower", "theta", "thetahat(end)", "error(end)", "max|error|(window)", "mean|error|(window)"],
            [[x.name, f"{x.theta:g}", f"{x.thetahat_final:.6g}", f"{x.thetahat_error_final:+.4g}",
              f"{x.thetahat_error_max_window:.4g}", f"{x.thetahat_error_mean_abs_window:.4g}"] for x in rep.tracking])
        lines += ["", "Peak |tau| over the run (surge [N], sway [N], yaw [N m]):"]
        lines += _table(["follower", "surge", "sway", "yaw"],
                        [[m.name, *(f"{v:.4g}" for v in m.peak_abs_tau)] for m in rep.metrics])
        lines += ["", "Quantizer output changes, total (per second), components x, y, psi | x, y, r:"]
        lines += _table(
            ["follower", "q(eta) x", "q(eta) y", "q(eta) psi", "q(vbar) x", "q(vbar) y", "q(vbar) r"],
            [[m.name, *(f"{c} ({c_s:.3g}/s)" for c, c_s in zip(m.q_eta_changes, m.q_eta_changes_per_s)),
              *(f"{c} ({c_s:.3g}/s)" for c, c_s in zip(m.q_vbar_changes, m.q_vbar_changes_per_s))]
             for m in rep.metrics])
    dur = r.recorded_duration
    lines += ["", f"Messages and bytes per topic (serialized CDR sizes; rates over the {dur:g} s recorded):"]
    lines += _table(
        ["topic", "messages", "bytes", "B/msg", "msg/s", "B/s"],
        [[t.topic, str(t.messages), str(t.bytes), f"{t.bytes_per_message:.0f}",
          f"{t.messages / dur:.4g}" if dur else "-", f"{t.bytes / dur:.4g}" if dur else "-"] for t in rep.topics])
    dur = r.duration
    lines += ["", "Quantization cost: q published only when a component changes vs the raw state every step "
              f"(over the {r.steps} steps checked, {dur:g} s):"]
    lines += _table(
        ["follower", "signal", "raw msg/s", "raw B/s", "q-on-change msg/s", "q-on-change B/s", "messages", "fraction"],
        [[c.name, c.signal, f"{c.raw_per_s:.4g}", f"{c.raw_bytes_per_s:.4g}", f"{c.on_change_per_s:.4g}",
          f"{c.on_change_bytes_per_s:.4g}", f"{c.on_change_messages}/{c.raw_messages}", f"{c.ratio:.3%}"]
         for c in rep.quant_cost])
    raw_b = sum(c.raw_bytes for c in rep.quant_cost)
    q_b = sum(c.on_change_bytes for c in rep.quant_cost)
    if raw_b:
        lines.append(f"  all followers: {_human_bytes(raw_b / dur)}/s raw state vs {_human_bytes(q_b / dur)}/s "
                     f"quantized on change ({q_b / raw_b:.2%} of the bytes)")
    failed = [res.name for res in rep.invariants if not res.passed]
    lines += ["", ("result: every invariant holds" if not failed else f"result: FAILED: {', '.join(failed)}")
              + f" ({sum(rep.timings.values()):.2f} s)"]
    return "\n".join(lines)


def to_dict(rep: CheckReport) -> dict[str, Any]:
    r = rep.run
    dur = r.recorded_duration
    return {
        "bag": str(r.bag_path),
        "scenario": r.scenario.name,
        "followers": list(r.names),
        "control_period": r.period,
        "steps": r.steps,
        "expected_steps": r.expected_steps,
        "duration": r.duration,
        "reached_steps": r.reached_steps,
        "truncated": r.truncated,
        "truncation": r.truncation,
        "ends": rep.ends(),
        "alpha_sweeps": r.sweeps,
        "notes": list(r.notes),
        "passed": rep.passed,
        "exit_code": rep.exit_code,
        "invariants": {res.name: res.as_dict() for res in rep.invariants},
        "window_start": rep.window_start,
        "window": rep.window_used,
        "tracking": [asdict(x) for x in rep.tracking],
        "metrics": [asdict(m) for m in rep.metrics],
        "topics": {t.topic: {"type": t.msgtype, "messages": t.messages, "bytes": t.bytes,
                             "bytes_per_message": t.bytes_per_message, "per_step": t.per_step,
                             "messages_per_s": t.messages / dur if dur else None,
                             "bytes_per_s": t.bytes / dur if dur else None} for t in rep.topics},
        "quantization_cost": [{**asdict(c), "raw_per_s": c.raw_per_s, "raw_bytes_per_s": c.raw_bytes_per_s,
                               "on_change_per_s": c.on_change_per_s, "on_change_bytes_per_s": c.on_change_bytes_per_s,
                               "fraction": c.ratio} for c in rep.quant_cost],
        "timings_s": rep.timings,
    }


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="check", description=__doc__.split("\n")[0],
                                epilog="exit status: 0 all invariants hold, 1 an invariant fails, 2 bad input")
    p.add_argument("path", type=Path, metavar="RUN_OR_BAG", help="run directory (holding bag/), bag directory or .mcap")
    p.add_argument("--scenario", type=Path, metavar="FILE",
                   help="scenario YAML the bag must have been recorded from (exit 2 if it differs)")
    p.add_argument("--window-start", type=float, default=DEFAULT_WINDOW_START, metavar="S",
                   help=f"start of the steady-state window for RMS / max [s] (default {DEFAULT_WINDOW_START:g})")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    return p.parse_args(argv)


def analyse_free_run(path: Path | str, *, scenario_file: Path | None = None,
                     window_start: float = DEFAULT_WINDOW_START) -> Any:
    """The free-running check of a run or bag, or None when it was not recorded free-running."""
    from . import free_run

    given, bag_path, bag = open_run_bag(path)
    if not free_run.is_free_bag(bag):
        return None
    scenario = recorded_scenario(bag, bag_path)
    notes = compare_scenario(scenario, Path(scenario_file), bag_path) if scenario_file is not None else []
    try:
        rep = free_run.analyse_free(given, bag_path, bag, scenario,
                                    {t: serialized_sizes(bag, t) for t in bag.topics}, window_start=window_start)
    except (free_run.FreeRunError, BagError) as exc:
        raise CheckInputError(str(exc)) from exc
    rep.run.notes.extend(notes)
    return rep


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        free = analyse_free_run(args.path, scenario_file=args.scenario, window_start=args.window_start)
        if free is not None:
            from .free_run import format_free, to_dict_free

            print(json.dumps(to_dict_free(free), indent=1) if args.json else format_free(free))
            return int(free.exit_code)
        rep = analyse(args.path, scenario_file=args.scenario, window_start=args.window_start)
    except CheckInputError as exc:
        print(f"check: error: {exc}", file=sys.stderr)
        if args.json:
            print(json.dumps({"error": str(exc), "path": str(args.path), "exit_code": EXIT_BAD_INPUT}))
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps(to_dict(rep), indent=1))
    else:
        print(format_text(rep))
    return rep.exit_code


if __name__ == "__main__":
    sys.exit(main())
