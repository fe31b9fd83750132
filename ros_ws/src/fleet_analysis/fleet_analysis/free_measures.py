"""Measures of a free-running run: node timers, input ages, bytes on the wire, tracking.

From the bag alone (no rclpy): each node's timer (period jitter, lateness,
deadline misses), the age of every input kind at use (and, for q, the age
of the information), the messages and bytes actually published against
every-step publication, and tracking against the lockstep (in-process) run.

Definitions: fleet_core.timing and README "Free-running mode".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet_core.metrics import tracking_error
from fleet_core.timing import NS, NodeClock, graph_levels

from .traffic import WireStats
from .free_load import INPUT_KINDS, FreeRun

def percentiles(values: NDArray[Any]) -> dict[str, float]:
    """p50, p99, max and count of ``values`` (NaN when empty)."""
    if not len(values):
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    v = np.asarray(values, dtype=np.float64)
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "max": float(v.max()),
            "n": int(len(v))}


@dataclass
class NodeTiming:
    node: str
    period_ms: float
    ticks: int
    jitter_ms: dict[str, float]
    lateness_ms: dict[str, float]
    deadline_misses: int
    skipped: int

    @property
    def miss_fraction(self) -> float:
        due = self.ticks + self.skipped
        return (self.deadline_misses + self.skipped) / due if due else 0.0


def node_timing(node: str, stamps: NDArray[np.int64], clock: NodeClock) -> NodeTiming:
    """Jitter of the period, lateness against the grid, deadline misses of one node's ticks."""
    p = clock.period_ns
    j = (stamps - clock.phase_ns) // p
    late = stamps - (clock.phase_ns + j * p)
    jitter = np.abs(np.diff(stamps) - p) if len(stamps) > 1 else np.zeros(0)
    skipped = int(j[-1] - j[0] + 1 - len(np.unique(j))) if len(j) else 0
    return NodeTiming(node, p / 1e6, len(stamps), {k: v / 1e6 if k != "n" else v for k, v in percentiles(jitter).items()},
                      {k: v / 1e6 if k != "n" else v for k, v in percentiles(late).items()},
                      int(np.count_nonzero(late > p // 2)), skipped)


def timing_table(run: FreeRun) -> list[NodeTiming]:
    sc = run.scenario
    fr = sc.free_running
    T = sc.control_period
    levels = graph_levels([[k for k, _ in sc.graph.in_neighbours(i)] for i in range(sc.N)],
                          sc.graph.topological_order())
    out = [node_timing("/leader/leader", run.streams["/leader/p0"].stamps[1:], fr.clock_of("leader", T))]
    for i, ns in enumerate(run.names):
        out.append(node_timing(f"/{ns}/vessel_sim", run.streams[f"/{ns}/eta"].stamps[1:],
                               fr.clock_of(f"{ns}/vessel_sim", T)))
        out.append(node_timing(f"/{ns}/controller", run.controllers[ns].ticks,
                               fr.clock_of(f"{ns}/controller", T, levels[i])))
    return out


def input_ages(run: FreeRun) -> dict[str, dict[str, NDArray[np.int64]]]:
    """Age at use [ns] of each input kind; for q also the age of the information.

    *message* age: tick time minus the stamp of the message held. *information*
    age (q only): tick time minus the newest plant sample at or before the tick
    whose quantized value is still the one held (an unchanged q is current
    although its message is old; a change not yet received makes it stale).
    """
    msg: dict[str, list[NDArray[np.int64]]] = {k: [] for k in INPUT_KINDS}
    info: dict[str, list[NDArray[np.int64]]] = {"q_eta": [], "q_vbar": []}
    if run.scenario.communication.own_q == "current":  # the own controllers' q on board
        for leaf in ("q_eta_local", "q_vbar_local"):
            msg[leaf], info[leaf] = [], []
    runs: dict[str, tuple[NDArray[np.int64], NDArray[np.intp]]] = {}
    for ns in run.names:
        samples = run.streams[f"/{ns}/eta"].stamps
        for leaf in info:
            pub = run.streams[f"/{ns}/{leaf}"]
            same_next = np.zeros(len(samples), dtype=bool)
            if len(samples) > 1 and len(pub.stamps):
                v = pub.held_at(samples)  # q at every sample: the last published value at or before it
                same_next[:-1] = (v[1:] == v[:-1]).all(axis=1)
            # run_end[k]: last sample index of the run of equal values containing k
            ends = np.flatnonzero(~same_next)
            run_end = ends[np.searchsorted(ends, np.arange(len(samples)))]
            runs[f"/{ns}/{leaf}"] = (samples, run_end)
    for ns, ct in run.controllers.items():
        for c, topic in enumerate(ct.topics):
            kind = topic.rsplit("/", 1)[-1]
            s = ct.inputs[:, c]
            ok = s >= 0
            msg[kind].append((ct.ticks - s)[ok])
            if topic in runs:
                samples, run_end = runs[topic]
                i_held = np.clip(np.searchsorted(samples, s[ok]), 0, len(samples) - 1)
                i_now = np.searchsorted(samples, ct.ticks[ok], side="right") - 1
                best = np.minimum(run_end[i_held], np.maximum(i_now, i_held))
                info[kind].append(ct.ticks[ok] - samples[best])
    out: dict[str, dict[str, NDArray[np.int64]]] = {"message": {}, "information": {}}
    for k, parts in msg.items():
        if parts:
            out["message"][k] = np.concatenate(parts)
    for k, parts in info.items():
        if parts:
            out["information"][k] = np.concatenate(parts)
    return out


def wire_stats(run: FreeRun) -> list[WireStats]:
    """Messages and bytes actually published per topic, against publishing at every tick of its sender.

    Every step: q at every plant sample, alpha and alpha_dot at every controller tick, p0 and p0_dot at every
    period of the run (the leader's ticks are not recorded); a topic of none of these kinds counts as published
    every time it was.
    """
    out = []
    periods = max(1, int(run.stop_ns // run.scenario.period_ns))
    for topic in sorted(run.bag.topics):
        count = run.bag.topics[topic].count
        sizes = run.sizes.get(topic)
        nbytes = int(sizes.sum()) if sizes is not None and len(sizes) else 0
        mean = nbytes / count if count else 0
        ns, leaf = topic.split("/")[1], topic.rsplit("/", 1)[-1]
        if leaf in ("q_eta", "q_vbar") and f"/{ns}/eta" in run.streams:
            ticks = len(run.streams[f"/{ns}/eta"].stamps)
        elif leaf in ("alpha", "alpha_dot") and ns in run.controllers:
            ticks = len(run.controllers[ns].ticks)
        elif ns == "leader" and leaf in ("p0", "p0_dot"):
            ticks = periods
        else:
            ticks = count
        out.append(WireStats(topic, count, nbytes, ticks, int(round(ticks * mean))))
    return out


@dataclass(frozen=True)
class TrackingSeries:
    """|p_i - p0| over a free-running run and over the lockstep (in-process) run of the same horizon."""

    #: follower -> (t [s] of its plant's samples, |p_i - p0| there)
    free: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]
    #: the lockstep run's t_k [s] and |p_i - p0| (K, N)
    lockstep_t: NDArray[np.float64]
    lockstep_err: NDArray[np.float64]


def tracking(run: FreeRun, window_start: float) -> tuple[dict[str, dict[str, float]], str, TrackingSeries]:
    """RMS / max |p_i - p0| of the free run (at the plant samples, p0 exact there) and of lockstep."""
    from fleet_core.simulator import simulate

    sc = run.scenario
    horizon_steps = max(1, int(run.stop_ns // sc.period_ns))
    lock = simulate(sc, steps=horizon_steps)
    err_lock = tracking_error(lock["eta"], lock["p0"])
    used = f"t >= {window_start:g} s"
    if lock.t[-1] < window_start:
        used = f"whole run, which ends before {window_start:g} s"
    out: dict[str, dict[str, float]] = {}
    series = TrackingSeries({}, lock.t, err_lock)
    for i, ns in enumerate(run.names):
        eta = run.streams[f"/{ns}/eta"]
        t = eta.stamps / NS
        p0 = np.array([sc.leader.p0(float(x)) for x in t]) if len(t) else np.zeros((0, 3))
        err = np.linalg.norm(eta.values - p0, axis=1)
        mask = t >= window_start if lock.t[-1] >= window_start else np.ones(len(t), dtype=bool)
        lmask = lock.t >= window_start if lock.t[-1] >= window_start else np.ones(len(lock.t), dtype=bool)
        e, el = err[mask], err_lock[lmask, i]
        out[ns] = {"rms": float(np.sqrt(np.mean(e * e))) if len(e) else math.nan,
                   "max": float(e.max()) if len(e) else math.nan,
                   "lockstep_rms": float(np.sqrt(np.mean(el * el))), "lockstep_max": float(el.max())}
        out[ns]["rms_ratio"] = out[ns]["rms"] / out[ns]["lockstep_rms"] if out[ns]["lockstep_rms"] else math.nan
        series.free[ns] = (t, err)
    return out, used, series
