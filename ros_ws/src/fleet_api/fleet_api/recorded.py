"""A recording read back as a :class:`~fleet.results.RunResult` (lockstep or free-running)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from fleet_core.communication import TOPIC_KINDS
from fleet_core.timing import NS, RunMode

from .results import SERIES, RunResult

Builder = Callable[..., RunResult]


def load_recorded_result(path: Path, window_start: float, build: Builder) -> RunResult:
    from fleet_analysis.recording import open_recording

    rec = open_recording(path)
    if rec.mode is RunMode.FREE:
        return _free(rec, window_start, build)
    return _lockstep(rec, window_start, build)


def _lockstep(rec: Any, window_start: float, build: Builder) -> RunResult:
    from fleet_analysis.lockstep_check import policy_traffic
    from fleet_analysis.lockstep_load import load_lockstep

    run = load_lockstep(rec)
    sent = {w.topic: w.messages for w in policy_traffic(run)}
    messages = {kind: {ns: sent[f"/{ns}/{kind}"] for ns in run.names if f"/{ns}/{kind}" in sent}
                for kind in TOPIC_KINDS}
    series = {name: run.series[name] for name in SERIES if name in run.series}
    return build(run.scenario, "lockstep", run.t, series, messages, window_start, source=rec.path)


def _free(rec: Any, window_start: float, build: Builder) -> RunResult:
    from fleet_analysis.free_load import load_free
    from fleet_analysis.requirements_check import derived_thetahat, free_grid

    run = load_free(rec)
    grid = free_grid(run)
    t = grid.astype(np.float64) / NS
    series: dict[str, Any] = {}
    stamps: dict[str, dict[str, Any]] = {}
    raw: dict[str, dict[str, Any]] = {}
    derived = None if f"/{run.names[0]}/thetahat" in run.streams else derived_thetahat(run)
    for name in SERIES:
        if name == "p0":
            st = run.streams["/leader/p0"]
            series[name] = st.held_at(grid)
            stamps[name], raw[name] = {"leader": st.stamps / NS}, {"leader": st.values}
            continue
        streams = {ns: run.streams.get(f"/{ns}/{name}") for ns in run.names}
        if name == "thetahat" and derived is not None:
            streams = dict(derived)
        if any(st is None for st in streams.values()):
            continue  # not published (publish_derived false) and not derived here
        scalar = name == "thetahat"  # the estimate alone (a thetahat message holds thetahat, its rate, kappa)

        def col(v: Any, scalar: bool = scalar) -> Any:
            return v[:, 0] if scalar else v

        series[name] = np.stack([col(st.held_at(grid)) for st in streams.values() if st is not None], axis=1)
        stamps[name] = {ns: st.stamps / NS for ns, st in streams.items() if st is not None}
        raw[name] = {ns: col(st.values) for ns, st in streams.items() if st is not None}
    messages = {kind: {ns: len(run.streams[f"/{ns}/{kind}"].stamps) for ns in run.names
                       if f"/{ns}/{kind}" in run.streams} for kind in TOPIC_KINDS}
    ticks = {ns: run.controllers[ns].ticks / NS for ns in run.names}
    result = build(run.scenario, "free", t, series, messages, window_start, source=rec.path, raw=raw, stamps=stamps,
                   ticks=ticks)
    # the requirements as check evaluates them on a free-running run: with the input ages
    from fleet_analysis.requirements_check import free_requirements

    result.requirements = free_requirements(run, derived)
    return result
