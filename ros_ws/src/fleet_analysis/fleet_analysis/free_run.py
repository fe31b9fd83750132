"""Offline check of a free-running bag: invariants, timing, input ages, bytes on the wire.

A free-running run has no steps: every stream is stamped with fleet time
and every controller records, per tick, the stamps of the inputs it used
(``/<ns>/input_stamps``). From the bag alone (no rclpy) this module

* replays each quantizer over every plant sample, with its memory, and
  checks that every published q is the quantizer's value at the sample it is
  stamped with, and that no change went unpublished (invariant b);
* recomputes, from exactly the inputs each controller held, every e1, alpha,
  alpha_dot, e2, tau, thetahat, thetahat_dot and kappa with the
  :mod:`fleet_core.controller` kernels, bit for bit (invariant d), and the
  thetahat chain (explicit Euler over the real interval between ticks);
* measures each node's timer (period jitter, lateness, deadline misses), the
  age of every input kind at use (and, for q, the age of the information),
  the messages and bytes actually published against every-step
  publication, and tracking against the lockstep (in-process) run.

Definitions: fleet_core.timing and README "Free-running mode".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from fleet_bag import Bag, BagError
from fleet_core.metrics import DEFAULT_WINDOW_START, tracking_error
from fleet_core.errors import QuantizerError
from fleet_core.layouts import FOLLOWER_QUANTITIES, LEADER_QUANTITIES
from fleet_core.quantizers import StateQuantizer
from fleet_core.scenario import Scenario
from fleet_core.timing import NS, NodeClock, graph_levels, ns_to_seconds

from .invariants import InvariantResult
from .loading import BagRun, recording_report

#: The streams a free-running check reads, and the fields of their three values (fleet_core.layouts).
LEAF_FIELDS = {leaf: FOLLOWER_QUANTITIES[leaf].fields for leaf in
               ("eta", "vbar", "v", "q_eta", "q_vbar", "alpha", "alpha_dot", "e1", "e2", "thetahat", "tau")}
LEADER_FIELDS = {f"/leader/{leaf}": q.fields for leaf, q in LEADER_QUANTITIES.items()}
#: Input kinds of a controller, by the leaf of the input topic.
INPUT_KINDS = ("q_eta", "q_vbar", "alpha", "alpha_dot", "p0", "p0_dot")


class FreeRunError(Exception):
    """A free-running bag cannot be checked; the message names the file and the problem."""


@dataclass
class Stream:
    """One recorded topic: stamps [ns] in log order and the 3-vector of each message."""

    stamps: NDArray[np.int64]
    values: NDArray[np.float64]

    def lookup(self, stamps: NDArray[np.int64]) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        """Index of the message stamped each of ``stamps`` (and whether it exists)."""
        idx = np.searchsorted(self.stamps, stamps)
        idx = np.minimum(idx, max(len(self.stamps) - 1, 0))
        found = (len(self.stamps) > 0) & (self.stamps[idx] == stamps) if len(self.stamps) else \
            np.zeros(len(stamps), dtype=bool)
        return idx, found


@dataclass
class ControllerTicks:
    """What one controller recorded per tick: its stamp and the stamp of each input it used."""

    topics: list[str]
    ticks: NDArray[np.int64]
    inputs: NDArray[np.int64]  # (J, n_inputs), -1: never received (zero used)
    stale_ticks: int


@dataclass
class FreeRun(BagRun):
    """A recorded free-running run."""

    stop_ns: int
    streams: dict[str, Stream] = field(repr=False)
    controllers: dict[str, ControllerTicks] = field(repr=False)
    sizes: dict[str, NDArray[np.int64]] = field(repr=False)
    truncated: bool = False
    notes: list[str] = field(default_factory=list)
    #: samples the recorder's DDS readers reported lost, per topic (recording_report)
    lost: dict[str, int] = field(default_factory=dict)


def is_free_bag(bag: Bag) -> bool:
    """Was this bag recorded from a free-running run?"""
    return bag.metadata.get("mode") == "free" or "/fleet/start" in bag.topics


def _read_stream(bag: Bag, topic: str, fields: Sequence[str]) -> Stream:
    arr = bag.read_arrays(topic, ["stamp_ns", *fields])
    stamps = np.asarray(arr["stamp_ns"], dtype=np.int64)
    if len(fields) == 1:  # named values: one float64[3] field (a JointState's position)
        values = np.asarray(arr[fields[0]], dtype=np.float64).reshape(len(stamps), 3)
    else:
        values = (np.stack([np.asarray(arr[f], dtype=np.float64) for f in fields], axis=1)
                  if len(stamps) else np.zeros((0, len(fields))))
    order = np.argsort(stamps, kind="stable")  # log time = stamp already; keep it robust
    return Stream(stamps[order], values[order])


def expected_inputs(scenario: Scenario, i: int) -> list[str]:
    """The input topics of controller i in the order the kernels take them (the node's order)."""
    names = [f.name for f in scenario.followers]
    ns = names[i]
    out = [f"/{ns}/q_eta", f"/{ns}/q_vbar"]
    for k, _ in scenario.graph.in_neighbours(i):
        nb = names[k]
        out += [f"/{nb}/q_eta", f"/{nb}/q_vbar", f"/{nb}/alpha", f"/{nb}/alpha_dot"]
    if scenario.graph.b[i] > 0:
        out += ["/leader/p0", "/leader/p0_dot"]
    return out


def _read_input_stamps(bag: Bag, topic: str, want: list[str]) -> ControllerTicks:
    ticks: list[int] = []
    rows: list[list[int]] = []
    stale = 0
    for _, _, msg in bag.messages([topic]):
        status = msg.status[0]
        keys = [kv.key for kv in status.values]
        if keys != want:
            raise FreeRunError(f"{topic}: inputs {keys} differ from what the graph gives: {want}")
        ticks.append(msg.header.stamp.sec * NS + msg.header.stamp.nanosec)
        rows.append([int(kv.value) for kv in status.values])
        stale += status.level != 0
    return ControllerTicks(want, np.asarray(ticks, dtype=np.int64),
                           np.asarray(rows, dtype=np.int64).reshape(len(rows), len(want)), stale)


def load_free(path: Path, bag_path: Path, bag: Bag, scenario: Scenario,
              sizes: dict[str, NDArray[np.int64]]) -> FreeRun:
    """Read every stream a free-running check needs; raises FreeRunError when one is missing.

    ``sizes``: serialized size of every message per topic (the checker reads them from the chunk index).
    """
    names = tuple(f.name for f in scenario.followers)
    topics = [f"/{ns}/{leaf}" for ns in names for leaf in LEAF_FIELDS] + list(LEADER_FIELDS)
    stamp_topics = [f"/{ns}/input_stamps" for ns in names]
    missing = [t for t in topics + stamp_topics if t not in bag.topics]
    if missing:
        raise FreeRunError(f"{bag_path}: not a complete free-running bag: topic(s) missing: {', '.join(missing[:8])}")
    try:
        streams = {t: _read_stream(bag, t, LEADER_FIELDS.get(t) or LEAF_FIELDS[t.rsplit("/", 1)[-1]])
                   for t in topics}
        controllers = {ns: _read_input_stamps(bag, f"/{ns}/input_stamps", expected_inputs(scenario, i))
                       for i, ns in enumerate(names)}
        stop: Any = bag.read_arrays("/fleet/stop", ["clock_ns"])["clock_ns"] if "/fleet/stop" in bag.topics else []
    except BagError as exc:
        raise FreeRunError(str(exc)) from exc
    stop_ns = int(stop[0]) if len(stop) else int(max(s.stamps.max(initial=0) for s in streams.values()))
    report, _ = recording_report(bag)
    try:
        lost = {str(k): int(v) for k, v in ((report or {}).get("lost") or {}).items()}
    except (ValueError, AttributeError, TypeError):
        lost = {}
    return FreeRun(path, bag_path, bag, scenario, names, stop_ns, streams, controllers, sizes,
                   truncated=bag.truncated, lost=lost)


# ==================================================================== invariants

#: No violation found.
NO_VIOLATION = 2**62


def check_quantizers(run: FreeRun) -> tuple[InvariantResult, dict[str, dict[str, int]], int]:
    """(b) every published q is the quantizer (with memory) at its sample; no change unpublished.

    Returns the result, the message counts per follower, and the fleet time of
    the first violation (NO_VIOLATION when none).
    """
    problems: list[tuple[int, str]] = []
    counts: dict[str, dict[str, int]] = {}
    publish = run.scenario.free_running.publish
    for i, ns in enumerate(run.names):
        eta, vbar = run.streams[f"/{ns}/eta"], run.streams[f"/{ns}/vbar"]
        if not np.array_equal(eta.stamps, vbar.stamps):
            odd = np.setxor1d(eta.stamps, vbar.stamps)
            problems.append((int(odd[0]), f"{ns}: eta and vbar samples are not stamped alike "
                                          f"(first at {odd[0] / NS:.6f} s)"))
            continue
        quant = StateQuantizer(run.scenario.followers[i].quantizer)
        ref_e = np.empty_like(eta.values)
        ref_v = np.empty_like(vbar.values)
        for j, (e, v) in enumerate(zip(eta.values.tolist(), vbar.values.tolist())):
            try:
                qe, qv = quant(tuple(e), tuple(v))
            except QuantizerError as exc:  # the state left every level: the run diverged here
                problems.append((int(eta.stamps[j]), f"{ns}: the run diverged at {eta.stamps[j] / NS:.6f} s "
                                                     f"(quantizer: {exc}); replayed up to there"))
                eta, vbar = Stream(eta.stamps[:j], eta.values[:j]), Stream(vbar.stamps[:j], vbar.values[:j])
                ref_e, ref_v = ref_e[:j], ref_v[:j]
                break
            ref_e[j], ref_v[j] = qe, qv
        c: dict[str, int] = {"samples": len(eta.stamps)}
        for leaf, ref in (("q_eta", ref_e), ("q_vbar", ref_v)):
            topic = f"/{ns}/{leaf}"
            pub = run.streams[topic]
            if len(eta.stamps) < len(run.streams[f"/{ns}/eta"].stamps):  # diverged: up to there
                keep = pub.stamps < (eta.stamps[-1] + 1 if len(eta.stamps) else 0)
                pub = Stream(pub.stamps[keep], pub.values[keep])
            idx = np.minimum(np.searchsorted(eta.stamps, pub.stamps), max(len(eta.stamps) - 1, 0))
            found = (eta.stamps[idx] == pub.stamps) if len(eta.stamps) else np.zeros(len(pub.stamps), bool)
            if not found.all():
                j = int(np.flatnonzero(~found)[0])
                problems.append((int(pub.stamps[j]), f"{topic}: {int((~found).sum())} message(s) stamped with no "
                                                     f"plant sample (first at {pub.stamps[j] / NS:.6f} s)"))
            wrong = found & (ref[idx].view(np.uint64) != pub.values.view(np.uint64)).any(axis=1)
            if wrong.any():
                j = int(np.flatnonzero(wrong)[0])
                problems.append((int(pub.stamps[j]), f"{topic} at {pub.stamps[j] / NS:.6f} s: published "
                                                     f"{pub.values[j].tolist()}, the quantizer gives "
                                                     f"{ref[idx[j]].tolist()} ({int(wrong.sum())} such)"))
            # a change: the first sample, or a value unlike the previous sample's (as the node compares)
            changed = np.ones(len(ref), dtype=bool)
            changed[1:] = (ref[1:] != ref[:-1]).any(axis=1)
            must = np.flatnonzero(changed) if publish == "on_change" else np.arange(len(ref))
            missing = eta.stamps[must][~np.isin(eta.stamps[must], pub.stamps)]
            if len(missing):
                problems.append((int(missing[0]), f"{topic}: the change at {missing[0] / NS:.6f} s is not in the "
                                                  f"bag ({len(missing)} such)"))
            repeats = np.zeros(len(pub.stamps), dtype=bool)
            repeats[1:] = (pub.values[1:] == pub.values[:-1]).all(axis=1)
            c[f"{leaf}_messages"] = len(pub.stamps)
            c[f"{leaf}_changes"] = int(changed.sum())
            c[f"{leaf}_heartbeats"] = int(repeats.sum())
        counts[ns] = c
    problems.sort()
    return InvariantResult(
        "(b) quantizer replay (free-running)", not problems,
        "every published q is the quantizer's value at its sample, with memory, and every change was published"
        if not problems else "; ".join(m for _, m in problems[:6]), violations=[m for _, m in problems[:5]],
    ), counts, problems[0][0] if problems else NO_VIOLATION


def check_controllers(run: FreeRun) -> tuple[InvariantResult, int, int]:
    """(d) every controller output recomputed from exactly the inputs it held, bit for bit.

    Returns the result, the ticks checked and the fleet time of the first violation.
    """
    from fleet_core.controller import ZERO3

    problems: list[tuple[int, str]] = []
    checked = 0
    for i, ns in enumerate(run.names):
        ct = run.controllers[ns]
        law = run.scenario.law(i)
        nin = len(ct.topics)
        J = len(ct.ticks)
        held: list[list[tuple[float, float, float]]] = []
        for c, topic in enumerate(ct.topics):
            stream = run.streams[topic]
            s = ct.inputs[:, c]
            idx, found = stream.lookup(s)
            absent = ~found & (s >= 0)
            if absent.any():
                j = int(np.flatnonzero(absent)[0])
                problems.append((int(ct.ticks[j]), f"/{ns}/controller tick {ct.ticks[j] / NS:.6f} s used {topic} "
                                                   f"stamped {s[j]} ns, which is not in the bag"))
                J = min(J, j)
            vals = stream.values[idx] if len(stream.stamps) else np.zeros((len(s), 3))
            vals[s < 0] = 0.0
            held.append([tuple(r) for r in vals.tolist()])  # type: ignore[misc]
        outs = {leaf: run.streams[f"/{ns}/{leaf}"] for leaf in ("alpha", "alpha_dot", "e1", "e2", "thetahat", "tau")}
        for leaf, st in outs.items():
            n = min(len(st.stamps), J)
            same = st.stamps[:n] == ct.ticks[:n]
            if n < J or not same.all():
                j = int(np.flatnonzero(~same)[0]) if not same.all() else n
                problems.append((int(ct.ticks[j]), f"/{ns}/{leaf}: no output stamped with the tick at "
                                                   f"{ct.ticks[j] / NS:.6f} s of input_stamps"))
                J = min(J, j)
        n_nb = (nin - 2 - (2 if law.b > 0 else 0)) // 4
        rec = {leaf: st.values[:J].tolist() for leaf, st in outs.items()}
        thetahat = run.scenario.followers[i].thetahat0
        prev_t: int | None = None
        prev_dot = 0.0
        for j in range(J):
            t = int(ct.ticks[j])
            if prev_t is not None:
                thetahat = thetahat + ns_to_seconds(t - prev_t) * prev_dot
            qe, qv = held[0][j], held[1][j]
            nq = [(held[2 + 4 * m][j], held[3 + 4 * m][j]) for m in range(n_nb)]
            nal = [(held[4 + 4 * m][j], held[5 + 4 * m][j]) for m in range(n_nb)]
            p0, p0d = (held[-2][j], held[-1][j]) if law.b > 0 else (ZERO3, ZERO3)
            e1, e1d = law.tracking_errors(qe, qv, nq, p0, p0d)
            alpha, alpha_dot = law.virtual_control(e1, e1d, nal)
            out = law.control(qe, qv, e1, alpha, alpha_dot, thetahat)
            want = {"alpha": alpha, "alpha_dot": alpha_dot, "e1": e1, "e2": out.e2,
                    "thetahat": (thetahat, out.thetahat_dot, out.kappa), "tau": out.tau}
            bad = [leaf for leaf, value in want.items()
                   if np.array(value, dtype=np.float64).view(np.uint64).tolist()
                   != np.array(rec[leaf][j], dtype=np.float64).view(np.uint64).tolist()]
            if bad:
                problems.append((t, f"/{ns}/{bad[0]} at {t / NS:.6f} s: recorded {rec[bad[0]][j]}, recomputed "
                                    f"{list(want[bad[0]])}"))
                break
            prev_t, prev_dot = t, out.thetahat_dot
            checked += 1
    problems.sort()
    return InvariantResult(
        "(d) control law from the inputs held (free-running)", not problems,
        f"{checked} controller ticks recomputed bit for bit (tau, alpha, alpha_dot, e1, e2, thetahat, kappa)"
        if not problems else "; ".join(m for _, m in problems[:6]), violations=[m for _, m in problems[:5]],
    ), checked, problems[0][0] if problems else NO_VIOLATION


def truncated_at(run: FreeRun, t_ns: int) -> FreeRun:
    """The run before fleet time ``t_ns``: every stream and every controller tick."""
    streams = {k: Stream(v.stamps[v.stamps < t_ns], v.values[v.stamps < t_ns]) for k, v in run.streams.items()}
    ctrls = {k: ControllerTicks(c.topics, c.ticks[c.ticks < t_ns], c.inputs[c.ticks < t_ns],
                                int(c.stale_ticks)) for k, c in run.controllers.items()}
    return replace(run, streams=streams, controllers=ctrls, stop_ns=min(run.stop_ns, t_ns), notes=list(run.notes))


def check_invariants(run: FreeRun) -> tuple[list[InvariantResult], dict[str, dict[str, int]], FreeRun]:
    """(b) and (d); on a bag whose recorder reported lost samples, checked up to the first discrepancy.

    A recorder starved of CPU loses samples of a depth-1 topic (and of any
    topic when it stalls longer than the history): DDS reports them lost, the
    recorder writes the counts into the bag. Then a discrepancy can be a
    recording gap as well as a fault, so both invariants are evaluated on the
    part of the run before the first one, and the report says where it ends.
    Without reported losses every discrepancy fails.
    """
    inv_b, counts, tb = check_quantizers(run)
    inv_d, _, td = check_controllers(run)
    first = min(tb, td)
    if not run.lost or first == NO_VIOLATION:
        return [inv_b, inv_d], counts, run
    worst = sorted(run.lost.items(), key=lambda kv: -kv[1])
    lost = (f"{sum(run.lost.values())} on {len(run.lost)} topic(s), most on "
            + ", ".join(f"{t} {n}" for t, n in worst[:3]))
    cut = truncated_at(run, first)
    inv_b2, _, tb2 = check_quantizers(cut)
    inv_d2, _, td2 = check_controllers(cut)
    note = (f"incomplete recording: the recorder reports samples lost ({lost}); the first discrepancy, at "
            f"{first / NS:.6f} s, may be one of them, so the invariants are checked up to it")
    for res in (inv_b2, inv_d2):
        res.reason = f"{res.reason} [checked up to {first / NS:.3f} s of {run.stop_ns / NS:.3f} s: incomplete recording]"
    run.notes.append(note)
    return [inv_b2, inv_d2], counts, run


# ======================================================================== figures

def _pct(values: NDArray[Any]) -> dict[str, float]:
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
    return NodeTiming(node, p / 1e6, len(stamps), {k: v / 1e6 if k != "n" else v for k, v in _pct(jitter).items()},
                      {k: v / 1e6 if k != "n" else v for k, v in _pct(late).items()},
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
    runs: dict[str, tuple[NDArray[np.int64], NDArray[np.intp]]] = {}
    for ns in run.names:
        samples = run.streams[f"/{ns}/eta"].stamps
        for leaf in ("q_eta", "q_vbar"):
            pub = run.streams[f"/{ns}/{leaf}"]
            # value of q at every sample: the last published value at or before it
            at = np.searchsorted(pub.stamps, samples, side="right") - 1
            at = np.maximum(at, 0)
            same_next = np.zeros(len(samples), dtype=bool)
            if len(samples) > 1 and len(pub.stamps):
                v = pub.values[at]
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


@dataclass
class WireStats:
    topic: str
    messages: int
    bytes: int
    every_step_messages: int
    every_step_bytes: int


def wire_stats(run: FreeRun) -> list[WireStats]:
    """Messages and bytes actually published per topic, against publishing every sample."""
    out = []
    for topic in sorted(run.bag.topics):
        count = run.bag.topics[topic].count
        sizes = run.sizes.get(topic)
        nbytes = int(sizes.sum()) if sizes is not None and len(sizes) else 0
        leaf = topic.rsplit("/", 1)[-1]
        if leaf in ("q_eta", "q_vbar"):
            ns = topic.split("/")[1]
            samples = len(run.streams[f"/{ns}/eta"].stamps)
            mean = nbytes / count if count else 0
            out.append(WireStats(topic, count, nbytes, samples, int(round(samples * mean))))
        else:
            out.append(WireStats(topic, count, nbytes, count, nbytes))
    return out


def tracking(run: FreeRun, window_start: float) -> tuple[dict[str, dict[str, float]], str, dict[str, Any]]:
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
    series: dict[str, Any] = {"lockstep_t": lock.t, "lockstep_err": err_lock, "free": {}}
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
        series["free"][ns] = (t, err)
    return out, used, series


@dataclass
class FreeReport:
    run: FreeRun = field(repr=False)
    invariants: list[InvariantResult]
    quantizer_counts: dict[str, dict[str, int]]
    timing: list[NodeTiming]
    ages: dict[str, dict[str, NDArray[np.int64]]] = field(repr=False)
    wire: list[WireStats]
    tracking: dict[str, dict[str, float]]
    window: str
    series: dict[str, Any] = field(repr=False)

    @property
    def exit_code(self) -> int:
        return 0 if all(r.passed for r in self.invariants) else 1


def analyse_free(path: Path, bag_path: Path, bag: Bag, scenario: Scenario, sizes: dict[str, NDArray[np.int64]], *,
                 window_start: float = DEFAULT_WINDOW_START) -> FreeReport:
    run = load_free(path, bag_path, bag, scenario, sizes)
    invariants, counts, run = check_invariants(run)
    track, used, series = tracking(run, window_start)
    return FreeReport(run, invariants, counts, timing_table(run), input_ages(run), wire_stats(run),
                      track, used, series)


def _ms(d: dict[str, float]) -> str:
    return f"{d['p50']:.3f} / {d['p99']:.3f} / {d['max']:.3f}"


def format_free(rep: FreeReport) -> str:
    run = rep.run
    dur = run.stop_ns / NS
    fr = run.scenario.free_running
    lines = [f"free-running run {run.bag_path}: {len(run.names)} followers, {dur:.2f} s of fleet time, "
             f"quantizers publish {fr.publish} (heartbeat {fr.heartbeat_period:g} s), "
             f"max_input_age {fr.max_input_age:g} s" + (" (bag truncated)" if run.truncated else ""), ""]
    lines.append(f"tracking |p_i - p0| ({rep.window}): free-running vs lockstep (in-process, bit-identical to lockstep)")
    lines.append("  follower   RMS free   max free   RMS lockstep   max lockstep   RMS ratio")
    for ns, d in rep.tracking.items():
        lines.append(f"  {ns:10s} {d['rms']:9.5f}  {d['max']:9.5f}  {d['lockstep_rms']:13.5f}  "
                     f"{d['lockstep_max']:13.5f}  {d['rms_ratio']:9.3f}")
    lines += ["", "node timers: period jitter |dt - period| and lateness (ms, p50 / p99 / max); deadline misses "
              "(ticks > period/2 late, or skipped)"]
    for nt in rep.timing:
        lines.append(f"  {nt.node:24s} ticks {nt.ticks:7d}  jitter {_ms(nt.jitter_ms)}  lateness {_ms(nt.lateness_ms)}"
                     f"  misses {nt.deadline_misses + nt.skipped} ({100 * nt.miss_fraction:.3f} %)")
    lines += ["", "input age at use (ms, p50 / p99 / max): message age; for q also the age of the information"]
    for kind, ages in rep.ages["message"].items():
        extra = ""
        if kind in rep.ages["information"]:
            extra = f"   information {_ms(_pct(rep.ages['information'][kind] / 1e6))}"
        lines.append(f"  {kind:10s} message {_ms(_pct(ages / 1e6))}{extra}")
    lines += ["", f"on the wire over {dur:.2f} s (per second; every_step = publishing every plant sample):",
              "  topic                        msgs/s   bytes/s   every_step msgs/s   bytes/s   share of messages"]
    for w in rep.wire:
        if w.topic.rsplit("/", 1)[-1] not in ("q_eta", "q_vbar"):
            continue
        share = w.messages / w.every_step_messages if w.every_step_messages else math.nan
        lines.append(f"  {w.topic:28s} {w.messages / dur:7.1f}  {w.bytes / dur:8.0f}  {w.every_step_messages / dur:17.1f}"
                     f"  {w.every_step_bytes / dur:8.0f}   {100 * share:6.1f} %")
    total = sum(w.bytes for w in rep.wire)
    total_es = sum(w.every_step_bytes for w in rep.wire)
    lines.append(f"  all topics: {sum(w.messages for w in rep.wire) / dur:.0f} msgs/s, {total / dur:.0f} bytes/s "
                 f"(every-step q: {total_es / dur:.0f} bytes/s)")
    lines += ["", "quantizer messages: changes + heartbeats (samples)"]
    for ns, c in rep.quantizer_counts.items():
        lines.append(f"  {ns}: q_eta {c['q_eta_messages']} ({c['q_eta_changes']} changes, {c['q_eta_heartbeats']} "
                     f"repeats), q_vbar {c['q_vbar_messages']} ({c['q_vbar_changes']} changes, "
                     f"{c['q_vbar_heartbeats']} repeats), of {c['samples']} samples")
    stale = {ns: ct.stale_ticks for ns, ct in run.controllers.items() if ct.stale_ticks}
    if stale:
        lines.append("stale inputs at: " + ", ".join(f"{ns} {n} ticks" for ns, n in stale.items()))
    lines += ["", "invariants:"]
    for r in rep.invariants:
        lines.append(f"  [{'PASS' if r.passed else 'FAIL'}] {r.name}: {r.reason}")
    for note in run.notes:
        lines.append(f"note: {note}")
    return "\n".join(lines)


def to_dict_free(rep: FreeReport) -> dict[str, Any]:
    run = rep.run
    dur = run.stop_ns / NS
    return {
        "mode": "free", "bag": str(run.bag_path), "duration_s": dur, "window": rep.window,
        "tracking": rep.tracking,
        "timing": [{"node": t.node, "ticks": t.ticks, "period_ms": t.period_ms, "jitter_ms": t.jitter_ms,
                    "lateness_ms": t.lateness_ms, "deadline_misses": t.deadline_misses + t.skipped,
                    "miss_fraction": t.miss_fraction} for t in rep.timing],
        "input_age_ms": {kind: {k: {**_pct(v / 1e6)} for k, v in ages.items()} for kind, ages in rep.ages.items()},
        "wire": [{"topic": w.topic, "messages_per_s": w.messages / dur, "bytes_per_s": w.bytes / dur,
                  "every_step_messages_per_s": w.every_step_messages / dur,
                  "every_step_bytes_per_s": w.every_step_bytes / dur} for w in rep.wire],
        "quantizer_counts": rep.quantizer_counts,
        "invariants": [{"name": r.name, "passed": r.passed, "reason": r.reason, "violations": list(r.violations)} for r in rep.invariants],
        "exit_code": rep.exit_code,
    }


def _save(plt: Any, fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def make_free_figures(rep: FreeReport, out_dir: Path) -> list[Path]:
    """Tracking error free vs lockstep, and a histogram of input ages (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    s = rep.series
    fig, axes = plt.subplots(len(rep.run.names), 1, figsize=(8, 2.2 * len(rep.run.names)), sharex=True, squeeze=False)
    for ax, (i, ns) in zip(axes[:, 0], enumerate(rep.run.names)):
        t, err = s["free"][ns]
        ax.plot(s["lockstep_t"], s["lockstep_err"][:, i], lw=0.8, label="lockstep")
        ax.plot(t, err, lw=0.8, label="free-running", alpha=0.8)
        ax.set_ylabel(f"{ns}\n|p - p0|")
        ax.set_yscale("log")
        ax.legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("tracking error: free-running vs lockstep")
    paths.append(_save(plt, fig, out_dir / "fig_free_tracking.png"))
    fig, ax = plt.subplots(figsize=(8, 3.5))
    bins = np.logspace(-3, 4, 80).tolist()
    for which, style in (("message", "-"), ("information", "--")):
        for kind, ages in rep.ages[which].items():
            if len(ages):
                ax.hist(np.maximum(ages / 1e6, 1e-3), bins=bins, histtype="step", ls=style, label=f"{kind} ({which})")
    ax.set_xscale("log")
    ax.set_xlabel("age at use [ms]")
    ax.set_ylabel("controller ticks")
    ax.legend(fontsize=7)
    ax.set_title("input ages at use")
    paths.append(_save(plt, fig, out_dir / "fig_free_input_ages.png"))
    return paths


def free_report_markdown(rep: FreeReport, figures: list[Path]) -> str:
    text = format_free(rep)
    body = "\n".join(f"![{p.stem}]({p.name})" for p in figures)
    return f"# Free-running run {rep.run.bag_path.parent.name}\n\n```\n{text}\n```\n\n{body}\n"


def scenario_document(run: FreeRun) -> str:
    return yaml.safe_dump(dict(run.scenario.document), sort_keys=False)
