"""The check of a lockstep recording: figures of merit and invariants (a)-(d).

:func:`analyse_lockstep` reads an open recording (:mod:`.lockstep_load`),
evaluates the invariants of :mod:`.invariants` and computes the figures; it is
the lockstep piece of the one pipeline (:mod:`.check`), whose text, JSON and
Markdown forms are :mod:`.formatting`.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fleet_core.layouts import FOLLOWER_QUANTITIES, LEADER_QUANTITIES
from fleet_core.metrics import DEFAULT_WINDOW_START, FollowerMetrics, run_metrics, tracking_error

from . import invariants as inv
from .control_law import check_control_law
from .quantizer_checks import check_output_set, check_quantizer_replay
from .step_sequence import check_step_sequence
from .traffic import WireStats
from .coverage import first_non_finite
from .requirements_check import lockstep_requirements, requirement_invariants
from .lockstep_load import RecordedRun, load_lockstep
from .recording import Recording
from .verdict import Verdict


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
    #: what the run's communication policy sends of each follower's and the leader's topics (fleet_analysis.traffic)
    traffic: list[WireStats] = field(default_factory=list)

    @property
    def verdict(self) -> Verdict:
        """Checked: every complete step in the bag; not checked: the planned steps past them (naming the first
        non-finite value of a run that diverged), or the rest of a bag cut short (whose end is unknown)."""
        r = self.run
        T = r.period
        checked = (f"steps 0..{r.steps - 1} (t = 0..{(r.steps - 1) * T:.2f} s)" if r.steps
                   else "no complete step")
        planned = r.expected_steps
        unchecked = None
        if r.steps < planned:
            unchecked = (f"steps {r.steps}..{planned - 1} (t = {r.steps * T:.2f}..{(planned - 1) * T:.2f} s)"
                         + (": the bag is cut short" if r.truncated else ": not in the recording"))
            bad = first_non_finite(recorded_vectors(r))
            if bad is not None:
                unchecked += f"; the first non-finite value: {bad.describe()}"
        elif r.truncated:
            unchecked = "whatever the run did after the bag was cut short"
        return Verdict.of(self.invariants, checked, unchecked)

    @property
    def exit_code(self) -> int:
        return self.verdict.exit_code

    def ends(self) -> str:
        """Where the checked data ends, in words."""
        r = self.run
        T = r.period
        planned = r.expected_steps
        s = (f"checked steps 0..{r.steps - 1} (t = 0..{(r.steps - 1) * T:.2f} s)" if r.steps
             else "no complete step to check")
        s += f", {r.steps} of {planned} planned steps"
        if r.reached_steps - r.steps > (1 if r.partial_last_step_ok else 0):
            s += (f"; the recording reaches step {r.reached_steps - 1} but a per-step topic breaks off at "
                  f"step {r.steps} (see (c))")
        if r.truncated:
            s += f"; the bag is cut short: {r.truncation}"
        elif r.reached_steps < planned:
            s += "; the run ended before its planned steps"
        return s


def recorded_vectors(run: RecordedRun) -> Iterator[tuple[str, NDArray[np.float64], NDArray[np.float64]]]:
    """(topic, t [s], values (K, 3)) of every 3-vector quantity of the run's complete steps (the follower
    quantities, the leader's) in the order of the topic table."""
    for leaf, q in FOLLOWER_QUANTITIES.items():
        if leaf in run.series and not q.named:
            yield from ((f"/{ns}/{leaf}", run.t, run.series[leaf][:, i, :]) for i, ns in enumerate(run.names))
    if "thetahat" in run.series:  # the adaptive law's scalars, one message a step (fleet_core.layouts)
        th = np.stack([run.series[name] for name in FOLLOWER_QUANTITIES["thetahat"].values], axis=-1)
        yield from ((f"/{ns}/thetahat", run.t, th[:, i, :]) for i, ns in enumerate(run.names))
    yield from ((f"/leader/{leaf}", run.t, run.series[leaf]) for leaf in LEADER_QUANTITIES)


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


def policy_traffic(run: RecordedRun) -> list[WireStats]:
    """What the run's communication policy sends of every event-triggered topic: its rules replayed over the
    recorded values (lockstep publishes every step, the step handshake needs it), against every step."""
    from fleet_core.communication import EventGate

    K, T = run.steps, run.period
    policy = run.scenario.communication
    senders = [(f"/{ns}/{kind}", kind, run.series[kind][:, i, :]) for i, ns in enumerate(run.names)
               for kind in ("q_eta", "q_vbar", "alpha", "alpha_dot")]
    senders += [(f"/leader/{kind}", kind, run.series[kind]) for kind in ("p0", "p0_dot")]
    out = []
    for topic, kind, values in senders:
        if topic not in run.sizes:
            continue
        sizes = run.sizes[topic][:K]
        gate = EventGate(policy.rule(kind), T)
        sent = np.zeros(len(sizes), dtype=bool)
        for k, x in enumerate(values[:len(sizes)].tolist()):
            gate.offer(k, (x[0], x[1], x[2]))
            sent[k] = gate.sent
        out.append(WireStats(topic, int(sent.sum()), int(sizes[sent].sum()), len(sizes), int(sizes.sum())))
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
    results["step_sequence"] = check_step_sequence(
        run.topic_steps, partial_last_step_ok=partial_ok,
        recorder_complete=int(complete) if isinstance(complete, int) and not run.truncated else None)
    timings["step_sequence"] = time.perf_counter() - t0
    if run.steps == 0:
        for name in ("output_set", "quantizer_replay", "control_law"):
            results[name] = inv.not_checked(name, "not checked: the bag holds no complete step in sequence")
    else:
        t0 = time.perf_counter()
        results["output_set"] = check_output_set(run.scenario, s["q_eta"], s["q_vbar"])
        timings["output_set"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        results["quantizer_replay"] = check_quantizer_replay(run.scenario, s["eta"], s["vbar"], s["q_eta"],
                                                                 s["q_vbar"])
        timings["quantizer_replay"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        results["control_law"] = check_control_law(run.scenario, s, sweeps=run.sweeps,
                                                       alpha_sweep=run.alpha_sweep,
                                                       alpha_dot_sweep=run.alpha_dot_sweep, derived=run.derived)
        timings["control_law"] = time.perf_counter() - t0
    return [results[name] for name in inv.INVARIANTS], timings


def analyse_lockstep(rec: Recording, window_start: float = DEFAULT_WINDOW_START) -> CheckReport:
    """Load, measure and check a lockstep recording; raises :class:`CheckInputError` on bad input."""
    t0 = time.perf_counter()
    run = load_lockstep(rec)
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
    traffic = policy_traffic(run)
    # the scenario's requirements (fleet_core.requirements) join the verdict, each named
    invariants = invariants + requirement_invariants(
        lockstep_requirements(run, {w.topic: w.messages for w in traffic}))
    timings = {"load": t_load, **timings, "metrics": time.perf_counter() - t1}
    return CheckReport(run, window_start, used, invariants, metrics, tracking, stats, cost, timings, traffic)
