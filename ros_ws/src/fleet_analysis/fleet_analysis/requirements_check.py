"""The scenario's requirements (fleet_core.requirements) evaluated on a recorded run, either mode.

Every signal comes from the bag: eta from the plants' samples, p0 from the
leader, tau from the controllers, thetahat as published or, when the run did
not publish it (``publish_derived: false``), as the check recomputes it from
the recorded inputs. A lockstep run's series are already on the tick grid
t_k = k T. A free-running run's streams are on their own stamps: each is
sampled on the grid t_k = k T of fleet time up to the stop (the newest
message at or before t_k; before the first, the first), and ``age`` is the
largest input age the controller recorded at its last tick at or before t_k
(``input_stamps``; an input never received counts as infinitely old).
Messages per second per kind: what the run's policy sent (lockstep: its rules
replayed over the recorded values; free-running: what was published).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from fleet_core.communication import TOPIC_KINDS
from fleet_core.requirements import FollowerTrace, RequirementResult, evaluate_requirements
from fleet_core.timing import NS

if TYPE_CHECKING:
    from .free_load import FreeRun, Stream
    from .invariants import InvariantResult
    from .lockstep_load import RecordedRun

Array = NDArray[np.float64]


def lockstep_requirements(run: RecordedRun, messages: Mapping[str, int] | None = None) -> list[RequirementResult]:
    """The requirements over a lockstep run's complete steps; ``messages`` per topic (e.g. the policy's)."""
    sc = run.scenario
    if not sc.requirements:
        return []
    span = run.steps * run.period
    traces = {ns: FollowerTrace(eta=run.series["eta"][:, i], p0=run.series["p0"], tau=run.series["tau"][:, i],
                                thetahat=run.series["thetahat"][:, i], rates=_rates(ns, messages or {}, span))
              for i, ns in enumerate(run.names)}
    return evaluate_requirements(sc.requirements, traces, run.period)


def _rates(ns: str, messages: Mapping[str, int], span: float) -> dict[str, float]:
    return {kind: messages[f"/{ns}/{kind}"] / span for kind in TOPIC_KINDS
            if f"/{ns}/{kind}" in messages and span > 0}


def derived_thetahat(run: FreeRun) -> dict[str, Stream]:
    """thetahat of every controller tick, recomputed from the inputs it held (a run that did not publish it):
    the chain check (d) steps (fleet_analysis.free_invariants.check_controllers), up to its first violation."""
    from .free_invariants import check_controllers

    if not run.recomputed_thetahat:
        check_controllers(run)
    return dict(run.recomputed_thetahat)


def free_grid(run: FreeRun) -> NDArray[np.int64]:
    """t_k = k T [ns] of fleet time, up to the run's stop (or the fleet time its invariants were checked to)."""
    end = run.stop_ns if run.checked_until_ns is None else min(run.stop_ns, run.checked_until_ns)
    period = run.scenario.period_ns
    return np.arange(0, max(end, 0) // period + 1, dtype=np.int64) * period


def free_ages(run: FreeRun, ns: str, grid_ns: NDArray[np.int64]) -> Array:
    """Largest input age [s] at the controller's last tick at or before each grid time (inf: never received)."""
    ct = run.controllers[ns]
    if not len(ct.ticks):
        return np.full(len(grid_ns), math.inf)
    inputs = ct.inputs.astype(np.float64)
    ages = (ct.ticks[:, None].astype(np.float64) - inputs) / NS
    ages[ct.inputs < 0] = math.inf
    worst = ages.max(axis=1) if ages.shape[1] else np.zeros(len(ct.ticks))
    idx = np.searchsorted(ct.ticks, grid_ns, side="right") - 1
    out = worst[np.maximum(idx, 0)]
    out[idx < 0] = math.inf  # no tick yet: nothing used
    return np.asarray(out, dtype=np.float64)


def free_traces(run: FreeRun, thetahat: Mapping[str, Stream] | None = None) -> dict[str, FollowerTrace]:
    """Each follower's trace on the grid :func:`free_grid`; ``thetahat`` streams stand in for unpublished ones."""
    grid = free_grid(run)
    span = len(grid) * run.scenario.control_period
    p0 = run.streams["/leader/p0"].held_at(grid)
    out = {}
    if thetahat is None and any(f"/{ns}/thetahat" not in run.streams for ns in run.names):
        thetahat = derived_thetahat(run)  # not published: as check (d) recomputes it
    for ns in run.names:
        th_stream = run.streams.get(f"/{ns}/thetahat") or (thetahat or {}).get(ns)
        th = th_stream.held_at(grid)[:, 0] if th_stream is not None else np.full(len(grid), math.nan)
        counts = {f"/{ns}/{kind}": len(run.streams[f"/{ns}/{kind}"].stamps) for kind in TOPIC_KINDS
                  if f"/{ns}/{kind}" in run.streams}
        out[ns] = FollowerTrace(eta=run.streams[f"/{ns}/eta"].held_at(grid), p0=p0,
                                tau=run.streams[f"/{ns}/tau"].held_at(grid), thetahat=th,
                                age=free_ages(run, ns, grid), rates=_rates(ns, counts, span))
    return out


def free_span(run: FreeRun) -> str:
    """The span of a free-running run its requirements were evaluated on, when a recording gap cut it short."""
    if run.checked_until_ns is None:
        return ""
    return (f"checked up to {run.checked_until_ns / NS:.3f} s of {run.stop_ns / NS:.3f} s: incomplete "
            "recording")


def free_requirements(run: FreeRun, thetahat: Mapping[str, Stream] | None = None) -> list[RequirementResult]:
    """The requirements over a free-running run (:func:`free_traces`)."""
    if not run.scenario.requirements:
        return []
    return evaluate_requirements(run.scenario.requirements, free_traces(run, thetahat), run.scenario.control_period)


def requirement_invariants(results: Sequence[RequirementResult], span: str = "") -> list[InvariantResult]:
    """Each requirement as a result of the check: its verdict joins the invariants' (a violated one fails the
    check, exit status 1, named), with its robustness and, when violated, the followers and first times.
    ``span``: what part of the run they were evaluated on, when not all of it (appended to each reason)."""
    from .invariants import InvariantResult

    out = []
    for r in results:
        if r.holds:
            reason = (f"holds: {r.formula}, robustness {r.robustness:.6g} (the smallest over the followers)"
                      + ("; vacuously: the run has no sample in its window" if r.vacuous else ""))
        else:
            reason = (f"VIOLATED: {r.formula}, robustness {r.robustness:.6g}: "
                      + "; ".join(f"{v.follower} from t = {v.first_violation_s:.2f} s (robustness "
                                  f"{v.robustness:.6g})" for v in r.violations if v.first_violation_s is not None))
        if span:
            reason = f"{reason} [{span}]"
        out.append(InvariantResult(f"requirement {r.name}", r.holds, reason,
                                   violations=[f"{v.follower} violates {r.name} from t = {v.first_violation_s:.2f} s"
                                               for v in r.violations if v.first_violation_s is not None],
                                   details=r.to_dict()))
    return out
