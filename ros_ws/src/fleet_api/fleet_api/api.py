"""The Python API: what the commands do, from a Python shell or a notebook.

A scenario in code (:func:`load_scenario`, :func:`scenario_from_dict`,
:func:`with_fields` by the dotted paths studies use), :func:`simulate` it
in-process, :func:`run` it on ROS 2 (lockstep or free-running, any grouping,
hosts and faults; blocking), read any recording back with :func:`load_run`,
and run a :func:`study`. Every run gives a :class:`~fleet_api.results.RunResult`
of one shape, with the scenario's requirements evaluated on it.
docs/python_api.md is the reference; each of its examples runs in a test.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleet_core.communication import TOPIC_KINDS
from fleet_core.errors import ScenarioError
from fleet_core.metrics import DEFAULT_WINDOW_START, run_metrics
from fleet_core.requirements import evaluate_series
from fleet_core.scenario import Scenario, parse_scenario
from fleet_core.scenario import load_scenario as _load_scenario

from .results import SERIES, RunResult, make_series

ScenarioLike = Scenario | Mapping[str, Any] | str | Path


#: options every :func:`run` passes to ``run.py`` before its own (e.g. ``["--domain", "42"]`` to fix the
#: ROS_DOMAIN_ID; by default a run picks a free one on this machine)
DEFAULT_RUN_OPTIONS: list[str] = []


class RunError(RuntimeError):
    """A run could not be started or did not leave a recording; the message holds the command's own error."""


# --------------------------------------------------------------------------- scenarios in code


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (:class:`~fleet_core.errors.ScenarioError` naming every bad field)."""
    return _load_scenario(path)


def scenario_from_dict(document: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """A scenario from a mapping shaped as the YAML file (a ``fleet:`` section is expanded)."""
    return parse_scenario(dict(document), source=source)


def as_scenario(scenario: ScenarioLike) -> Scenario:
    """A Scenario as it is, a mapping parsed, a path loaded."""
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, Mapping):
        return scenario_from_dict(scenario)
    return load_scenario(scenario)


def with_fields(scenario: ScenarioLike, changes: Mapping[str, Any], *, scale: bool = False) -> Scenario:
    """The scenario with fields changed by their dotted paths, as studies name them.

    ``with_fields(sc, {"quantizer.delta": 0.1, "followers[*].gains.C1": [5, 5, 5], "duration": 30})``;
    ``scale=True`` multiplies the numbers at the paths instead. The result is validated again; a path that
    does not exist or a value that is invalid raises :class:`~fleet_core.errors.ScenarioError` naming it.
    """
    from fleet_analysis.study_file import StudyError, edit_document

    base = as_scenario(scenario)
    doc: dict[str, Any] = dict(base.document)
    for path, value in changes.items():
        try:
            doc = edit_document(doc, path, value, scale=scale)
        except StudyError as exc:
            raise ScenarioError(base.name, [(path, str(exc).split(": ", 1)[-1])]) from None
    return parse_scenario(doc, source=f"{base.name} (edited: {', '.join(changes)})")


# --------------------------------------------------------------------------- results


def _messages(names: Sequence[str], counts: Mapping[str, Any]) -> dict[str, dict[str, int]]:
    return {kind: {ns: int(c) for ns, c in zip(names, np.asarray(counts[kind]).reshape(-1))}
            for kind in TOPIC_KINDS if kind in counts}


def _result(scenario: Scenario, mode: str, t: Any, series: Mapping[str, Any], messages: dict[str, dict[str, int]],
            window_start: float, *, source: Path | None = None, raw: Mapping[str, Any] | None = None,
            stamps: Mapping[str, Any] | None = None, ticks: dict[str, Any] | None = None) -> RunResult:
    names = [f.name for f in scenario.followers]
    out = {name: make_series(name, t, series[name], names,
                             stamps=(stamps or {}).get(name), raw=(raw or {}).get(name))
           for name in SERIES if name in series}
    K = len(t)
    counts = {kind: [messages[kind].get(ns, 0) for ns in names] for kind in messages}
    metrics = run_metrics(names, t, series["eta"], series["p0"], series["thetahat"], series["tau"],
                          series["q_eta"], series["q_vbar"], scenario.control_period,
                          theta=[f.theta for f in scenario.followers], window_start=window_start) if K else []
    reqs = evaluate_series(scenario.requirements, names, scenario.control_period, series, counts) \
        if K and scenario.requirements else []
    return RunResult(scenario, mode, np.asarray(t, dtype=np.float64), out, messages, metrics, reqs, source, ticks)


# --------------------------------------------------------------------------- simulate


def simulate(scenario: ScenarioLike, *, duration: float | None = None, steps: int | None = None,
             communication: str | None = None, window_start: float = DEFAULT_WINDOW_START) -> RunResult:
    """Run the scenario in-process (no ROS; the kernels the nodes run, the same bits as a lockstep run).

    ``duration`` [s] and ``communication`` (a preset name) override the scenario's; ``steps`` runs that many
    control steps of it (as ``run.py --steps``). Raises
    :class:`~fleet_core.errors.DivergenceError` naming the follower and step when the loop diverges.
    """
    from fleet_core.simulator import simulate as _simulate

    sc = as_scenario(scenario)
    if duration is not None:
        sc = sc.with_duration(duration)
    if communication is not None:
        sc = sc.with_communication(communication)
    res = _simulate(sc, steps=steps)
    names = [f.name for f in sc.followers]
    return _result(sc, "in-process", res.t, res.series, _messages(names, res.messages), window_start)


# --------------------------------------------------------------------------- recordings


def load_run(path: str | Path, *, window_start: float = DEFAULT_WINDOW_START) -> RunResult:
    """A recorded run (run directory, bag directory or .mcap), lockstep or free-running, as a RunResult.

    Lockstep: the series of its complete steps (derived values recomputed when the run did not publish
    them), messages as its communication policy sent them. Free-running: every series on the grid t_k = k T
    (the newest message at or before t_k) and, in :meth:`~fleet_api.results.Series.at`, on its own stamps;
    the controllers' ticks in ``ticks``. Raises :class:`~fleet_analysis.recording.CheckInputError` on a bag
    that cannot be read.
    """
    from .recorded import load_recorded_result

    return load_recorded_result(Path(path), window_start, _result)


# --------------------------------------------------------------------------- run


@dataclass
class RunOutcome:
    """What :func:`run` gives: the run directory, the command's exit status and the recorded result."""

    run_dir: Path
    exit_code: int
    #: the recording read back (None when the run left no bag: --no-record, or it failed before recording)
    result: RunResult | None
    #: what the run printed (stdout and stderr)
    log: str


def run(scenario: ScenarioLike, *, mode: str = "lockstep", group: str = "node", run_dir: str | Path | None = None,
        duration: float | None = None, steps: int | None = None, hosts: str | Path | None = None,
        faults: Sequence[str] = (), communication: str | None = None, publish_derived: bool | None = None,
        recording: str | None = None, options: Sequence[str] = (), timeout: float | None = None,
        window_start: float = DEFAULT_WINDOW_START) -> RunOutcome:
    """Run the scenario on ROS 2 as ``scripts/run.py`` does, blocking until it is over, and read it back.

    ``mode``: ``lockstep`` or ``free``; ``group``: ``node``, ``vessel`` or ``all``; ``hosts``: ``per-vessel``
    or a hosts file; ``faults``: ``run.py --fault`` values; ``options``: any other ``run.py`` option. The run
    goes into ``run_dir`` (default ``runs/<name>-<time>``). Exit status 2 (bad input, nothing started) raises
    :class:`RunError` with the command's message; any other status is returned with the result.
    """
    sc = as_scenario(scenario)
    target = Path(run_dir) if run_dir is not None else Path("runs") / f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    with tempfile.TemporaryDirectory(prefix="fleet-run-") as tmp:
        file = Path(tmp) / f"{sc.name}.yaml"
        file.write_text(sc.to_yaml(), encoding="utf-8")
        cmd = [sys.executable, "-m", "fleet_bringup.run_cli", str(file), "--run-dir", str(target), "--mode", mode,
               "--group", group, "--no-report", *DEFAULT_RUN_OPTIONS]
        for flag, value in (("--duration", duration), ("--steps", steps), ("--hosts", hosts),
                            ("--communication", communication), ("--recording", recording)):
            if value is not None:
                cmd += [flag, str(value)]
        if publish_derived is not None:
            cmd.append("--publish-derived" if publish_derived else "--no-publish-derived")
        for fault in faults:
            cmd += ["--fault", fault]
        cmd += list(options)
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=dict(os.environ))
    log = proc.stdout + proc.stderr
    if proc.returncode == 2:
        raise RunError(f"run refused (exit status 2): {proc.stderr.strip() or proc.stdout.strip()}")
    has_bag = (target / "bag" / "metadata.yaml").is_file()
    return RunOutcome(target, proc.returncode, load_run(target, window_start=window_start) if has_bag else None, log)


# --------------------------------------------------------------------------- studies


def study(path: str | Path, *, name: str | None = None, out: str | Path | None = None, plots: bool = False,
          workers: int | None = None, batch: int | None = None) -> list[dict[str, str]]:
    """Run a study file (or one study of it: ``name``) and return its table as rows, one per point.

    Rows map each column (the parameters, the figures, one ``req_<name>`` robustness column per requirement)
    to its text as in the CSV. ``out``: where the table goes (default ``studies/out/<file name>/``, finished
    points are kept and skipped next time); ``plots=True`` also draws the study's ``plots:``.
    """
    from fleet_analysis.study import plot_study, run_study
    from fleet_analysis.study_file import StudyError, load_study

    p = Path(path)
    _, studies = load_study(p)
    if name is not None:
        studies = [s for s in studies if s.name == name]
        if not studies:
            raise StudyError(f"{p}: no study {name!r}")
    out_dir = Path(out) if out is not None else Path("studies") / "out" / p.stem
    rows: list[dict[str, str]] = []
    for s in studies:
        done = run_study(s, out_dir, workers=workers, batch=batch)
        if plots:
            plot_study(done, out_dir)
        rows += [{"study": s.name, **row} for row in done.rows] if len(studies) > 1 else done.rows
    return rows
