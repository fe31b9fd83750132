"""A recorded run, opened once: its bag, its recorded scenario, its run mode and what its recorder reported.

:func:`open_recording` is the one place the analysis opens a bag (a run
directory holding ``bag/``, a bag directory or an ``.mcap`` file, read with
fleet_bag, no rclpy). The :class:`Recording` it returns is what every run has,
lockstep or free-running; the loader of its mode (:mod:`.lockstep_load`,
:mod:`.free_load`) reads its series from it, and :mod:`.check` runs the one
pipeline over it.
"""

from __future__ import annotations

import dataclasses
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
from fleet_core.scenario import Scenario, load_scenario, parse_scenario
from fleet_core.timing import RunMode

#: A topic only a free-running run has (the fleet clock's start), for bags recorded before ``mode`` metadata.
FREE_START_TOPIC = "/fleet/start"


class CheckInputError(Exception):
    """The input cannot be checked; the message names the file and what is wrong."""


@dataclass
class Recording:
    """What every recorded run has, lockstep or free-running: where it is, its bag, its scenario, its mode."""

    #: the path given (a run directory, a bag directory or an .mcap file)
    path: Path
    bag_path: Path
    bag: Bag = field(repr=False)
    scenario: Scenario = field(repr=False)
    names: tuple[str, ...]
    mode: RunMode
    #: serialized size of every message of every topic, in bag order
    sizes: dict[str, NDArray[np.int64]] = field(repr=False)
    #: the recorder's ``recording_report`` metadata (complete steps, anomalies, DDS losses, parts)
    recorder_report: dict[str, Any] | None
    #: what the analysis says about the recording besides the invariants (cut parts, a duration override, ...)
    notes: list[str]
    #: where and why the bag is cut short ('' when it is complete)
    truncation: str

    @property
    def truncated(self) -> bool:
        return bool(self.truncation)

    @property
    def planned_steps(self) -> int | None:
        """Control steps the run was started for (the bag's ``steps`` metadata; None in a bag without it)."""
        raw = self.bag.metadata.get("steps")
        return int(raw) if raw and str(raw).isdigit() else None

    @property
    def planned_duration(self) -> float:
        """Run time the run was started for [s]: its planned steps, else its recorded scenario's duration."""
        steps = self.planned_steps
        return (steps if steps is not None else self.scenario.steps) * self.scenario.control_period

    def recording_fields(self) -> dict[str, Any]:
        """This recording's fields, to build the run of its mode from (``FreeRun(**rec.recording_fields(), ...)``)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(Recording)}


def bag_path_of(path: Path) -> Path:
    """A run directory's bag, or the path itself."""
    p = Path(path)
    if (p / "bag").is_dir():
        return p / "bag"
    return p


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


def run_mode(bag: Bag, bag_path: Path) -> RunMode:
    """The mode a bag was recorded in: its ``mode`` metadata (scripts/run.py writes it), else whether the
    fleet clock started it (bags recorded before the metadata)."""
    raw = bag.metadata.get("mode")
    if raw:
        try:
            return RunMode(raw)
        except ValueError:
            raise CheckInputError(f"{bag_path}: metadata mode = {raw!r}: expected one of "
                                  f"{', '.join(m.value for m in RunMode)}") from None
    return RunMode.FREE if FREE_START_TOPIC in bag.topics else RunMode.LOCKSTEP


def open_recording(path: Path | str, *, scenario_file: Path | None = None) -> Recording:
    """Open a run directory or bag once for analysis; raises CheckInputError on bad input.

    ``scenario_file``: a scenario the bag must have been recorded from (a difference other than the
    duration is an error; a duration override is a note).
    """
    given, bag_path, bag = open_run_bag(path)
    scenario = recorded_scenario(bag, bag_path)
    mode = run_mode(bag, bag_path)
    notes: list[str] = []
    if scenario_file is not None:
        notes += compare_scenario(scenario, Path(scenario_file), bag_path)
    report, problem = recording_report(bag)
    if problem:
        notes.append(problem)
    notes += cut_part_notes(report)
    try:
        sizes = {topic: serialized_sizes(bag, topic) for topic in bag.topics}
    except BagError as exc:
        raise CheckInputError(str(exc)) from exc
    return Recording(given, bag_path, bag, scenario, tuple(f.name for f in scenario.followers), mode, sizes,
                     report, notes, truncation_of(bag))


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
        where = f" ({truncation_of(bag)})" if bag.truncated else ""
        raise CheckInputError(f"{bag_path}: no scenario.yaml attachment: not a bag recorded by scripts/run.py{where}")
    try:
        return parse_scenario(yaml.safe_load(raw.decode("utf-8")), source=f"{bag_path} (recorded scenario)")
    except (yaml.YAMLError, UnicodeDecodeError, ScenarioError) as exc:
        raise CheckInputError(f"{bag_path}: recorded scenario is unreadable: {exc}") from exc


def truncation_of(bag: Bag) -> str:
    """Where and why a truncated bag ends ('' for a complete one)."""
    for info in bag.files:
        if info.truncated:
            return (f"{info.path.name} is truncated: {info.reason}; valid data ends at byte "
                    f"{info.valid_bytes} of {info.size}")
    return "the bag is truncated" if bag.truncated else ""
