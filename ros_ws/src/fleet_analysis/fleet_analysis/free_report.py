"""The check of a free-running recording: analysis, text, JSON, figures and markdown.

:func:`analyse_free` reads an open recording (:mod:`.free_load`), checks the
invariants (:mod:`.free_invariants`) and takes the measures
(:mod:`.free_measures`) into one :class:`FreeReport`: the free-running piece
of the one pipeline (:mod:`.check`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from fleet_bag import BagError
from fleet_core.metrics import DEFAULT_WINDOW_START
from fleet_core.timing import NS, seconds_to_ns

from .restarts import connect_dict, windows_dict
from .free_invariants import check_invariants
from .clocks import HostClockRecord, clock_invariant, clock_lines, clocks_dict, host_clocks
from .coverage import first_non_finite, stopped_early
from .free_load import FreeRun, FreeRunError, load_free
from .links import link_lines, links_dict
from .free_measures import NodeTiming, TrackingSeries, input_ages, percentiles, timing_table, tracking, wire_stats
from .traffic import WireStats, kind_stats, link_stats, traffic_dict
from .invariants import InvariantResult
from .requirements_check import free_requirements, free_span, requirement_invariants
from .recording import CheckInputError, Recording
from .verdict import Verdict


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
    series: TrackingSeries = field(repr=False)
    #: every host's recorded clock estimates (multi-host runs; fleet_analysis.clocks)
    clocks: list[HostClockRecord] = field(default_factory=list)

    @property
    def verdict(self) -> Verdict:
        """Checked: fleet time 0 up to the stop, or up to the first recording gap, or up to where a cut bag still
        holds every stream. Not checked: the rest (a cut bag's end is unknown), the span after a run that ended
        before its planned duration, and the span after a node's last tick when it stopped ticking before the
        run did."""
        run = self.run
        end = run.stop_ns / NS
        unchecked = []
        checked = f"t = 0..{end:.3f} s"
        if run.checked_until_ns is not None:
            until = run.checked_until_ns / NS
            checked = f"t = 0..{until:.3f} s"
            unchecked.append(f"t = {until:.3f}..{end:.3f} s ({run.checked_until_why})")
        planned = run.planned_duration
        if run.truncated:
            unchecked.append("whatever the run did after the bag was cut short")
        # in integer ns, as the fleet clock stops: at seconds_to_ns(steps T) (fleet_runtime.fleet_clock)
        elif run.stop_ns < seconds_to_ns(planned) - (0 if run.stopped else run.scenario.period_ns):
            why = (f"/fleet/stop at {end:.3f} s: the run was stopped before its duration" if run.stopped else
                   "the bag holds no /fleet/stop: the recording ends there")
            unchecked.append(stopped_early(end, planned, why, first_non_finite(
                (topic, stream.stamps / NS, stream.values) for topic, stream in run.streams.items())))
        unchecked += nodes_stopped_early(run)
        # what an invariant itself could not check (free_invariants.check_controllers: a tick in a down window
        # not verifiable, with nothing recorded to go on from)
        unchecked += [u for inv in self.invariants for u in inv.details.get("unchecked", [])]
        return Verdict.of(self.invariants, checked, unchecked)

    @property
    def exit_code(self) -> int:
        return self.verdict.exit_code


#: How long before the run stopped a clocked node may have ticked last and still count as running to the end
#: [s]: a live node ticks until it hears /fleet/stop, so its last tick is within a period and its lateness of the
#: stop (half a second is 50 ticks of the paper's period, beyond any lateness measured, docs/free_running.md).
END_TOLERANCE_S = 0.5


def nodes_stopped_early(run: FreeRun) -> list[str]:
    """The span after each clocked node's last tick, when it ticked last more than END_TOLERANCE_S (or two
    periods) before the run stopped, and not because the bag ends (a node that died, a plant that stalled)."""
    if run.truncated:
        return []
    tolerance = seconds_to_ns(max(END_TOLERANCE_S, 2 * run.scenario.control_period))
    ends = {f"/{ns}/vessel_sim": run.streams[f"/{ns}/eta"].stamps for ns in run.names}
    ends.update({f"/{ns}/controller": ct.ticks for ns, ct in run.controllers.items()})
    out = []
    for node, ticks in ends.items():
        last = int(ticks[-1]) if len(ticks) else 0
        if run.stop_ns - last > tolerance:
            out.append(f"t = {last / NS:.3f}..{run.stop_ns / NS:.3f} s of {node}: its last tick is at "
                       f"{last / NS:.3f} s, the run stopped at {run.stop_ns / NS:.3f} s")
    return out


def analyse_free(rec: Recording, window_start: float = DEFAULT_WINDOW_START) -> FreeReport:
    """Load, measure and check a free-running recording; raises CheckInputError on bad input."""
    try:
        run = load_free(rec)
        invariants, counts, run = check_invariants(run)
        # the scenario's requirements (fleet_core.requirements) join the verdict, each named
        invariants += requirement_invariants(free_requirements(run), free_span(run))
    except (FreeRunError, BagError) as exc:
        raise CheckInputError(str(exc)) from exc
    track, used, series = tracking(run, window_start)
    ages = input_ages(run)
    clocks = host_clocks(rec.bag)
    bound_ms = (float(rec.bag.metadata.get("clock_bound_ms", 0.0) or 0.0)
                or rec.scenario.control_period * 1e3 / 4)
    clock_check = clock_invariant(clocks, bound_ms, ages["message"])
    if clock_check is not None:
        invariants.append(clock_check)
    return FreeReport(run, invariants, counts, timing_table(run), ages, wire_stats(run),
                      track, used, series, clocks)


def _ms(d: dict[str, float]) -> str:
    return f"{d['p50']:.3f} / {d['p99']:.3f} / {d['max']:.3f}"


def format_free(rep: FreeReport) -> str:
    run = rep.run
    dur = run.stop_ns / NS
    fr = run.scenario.free_running
    planned = run.planned_duration
    of_planned = f" of the {planned:.2f} s planned" if run.stop_ns < seconds_to_ns(planned) else ""
    lines = [f"free-running run {run.bag_path}: {len(run.names)} followers, {dur:.2f} s of fleet time{of_planned}, "
             f"quantizers publish {fr.publish} under the {run.scenario.communication.preset} policy"
             + (f" (q heartbeat {fr.heartbeat_period:g} s)" if fr.heartbeat_period is not None else "") + ", "
             f"max_input_age {fr.max_input_age:g} s" + (" (bag truncated)" if run.truncated else "")]
    lines += [*link_lines(run.bag), *clock_lines(rep.clocks), ""]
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
            extra = f"   information {_ms(percentiles(rep.ages['information'][kind] / 1e6))}"
        lines.append(f"  {kind:10s} message {_ms(percentiles(ages / 1e6))}{extra}")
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
    lines += ["", f"messages and bytes per kind and per link ({run.scenario.communication.preset} policy; every_step: "
              "each sender at each of its ticks; saving: every_step bytes / bytes):",
              "  kind or link                 msgs/s   bytes/s   every_step msgs/s   bytes/s   saving"]
    for ts in [*kind_stats(rep.wire), *link_stats(run.scenario, rep.wire)]:
        lines.append(f"  {ts.name:28s} {ts.messages / dur:7.1f}  {ts.bytes / dur:8.0f}  "
                     f"{ts.every_step_messages / dur:17.1f}  {ts.every_step_bytes / dur:8.0f}   {ts.saving:6.1f}x")
    lines += ["", "quantizer messages sent (changes of the quantized value, heartbeats sent only as such) of samples"]
    for ns, c in rep.quantizer_counts.items():
        lines.append(f"  {ns}: q_eta {c['q_eta_messages']} ({c['q_eta_changes']} changes, {c['q_eta_heartbeats']} "
                     f"heartbeats), q_vbar {c['q_vbar_messages']} ({c['q_vbar_changes']} changes, "
                     f"{c['q_vbar_heartbeats']} heartbeats), of {c['samples']} samples")
    stale = {ns: ct.stale_ticks for ns, ct in run.controllers.items() if ct.stale_ticks}
    if stale:
        lines.append("stale inputs at: " + ", ".join(f"{ns} {n} ticks" for ns, n in stale.items()))
    lines += ["", "invariants:"]
    for r in rep.invariants:
        lines.append(f"  [{'PASS' if r.passed else 'FAIL'}] {r.name}: {r.reason}")
    for note in run.notes:
        lines.append(f"note: {note}")
    lines += ["", f"result: {rep.verdict.headline}"]
    return "\n".join(lines)


def to_dict_free(rep: FreeReport) -> dict[str, Any]:
    run = rep.run
    dur = run.stop_ns / NS
    return {
        "mode": run.mode.value, "bag": str(run.bag_path), "duration_s": dur, "planned_duration_s": run.planned_duration,
        "window": rep.window,
        "tracking": rep.tracking,
        "timing": [{"node": t.node, "ticks": t.ticks, "period_ms": t.period_ms, "jitter_ms": t.jitter_ms,
                    "lateness_ms": t.lateness_ms, "deadline_misses": t.deadline_misses + t.skipped,
                    "miss_fraction": t.miss_fraction} for t in rep.timing],
        "input_age_ms": {kind: {k: {**percentiles(v / 1e6)} for k, v in ages.items()} for kind, ages in rep.ages.items()},
        "wire": [{"topic": w.topic, "messages_per_s": w.messages / dur, "bytes_per_s": w.bytes / dur,
                  "every_step_messages_per_s": w.every_step_messages / dur,
                  "every_step_bytes_per_s": w.every_step_bytes / dur} for w in rep.wire],
        "traffic": traffic_dict(run.scenario, rep.wire, dur),
        "quantizer_counts": rep.quantizer_counts,
        "links": links_dict(run.bag),
        "clocks": clocks_dict(rep.clocks),
        "connections": connect_dict(run.bag), "down": windows_dict(run),
        "invariants": [{"name": r.name, "passed": r.passed, "reason": r.reason, "violations": list(r.violations)} for r in rep.invariants],
        "passed": rep.verdict.passed, "failed": list(rep.verdict.failed),
        "complete": rep.verdict.complete, "checked": rep.verdict.checked, "unchecked": rep.verdict.unchecked,
        "verdict": rep.verdict.headline,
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
        t, err = s.free[ns]
        ax.plot(s.lockstep_t, s.lockstep_err[:, i], lw=0.8, label="lockstep")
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
    return (f"# Free-running run {rep.run.bag_path.parent.name}\n\nCheck: **{rep.verdict.headline}**\n\n"
            f"```\n{text}\n```\n\n{body}\n")


def scenario_document(run: FreeRun) -> str:
    return yaml.safe_dump(dict(run.scenario.document), sort_keys=False)


def free_page(rep: FreeReport, out_dir: Path, run_dir: Path) -> str:
    """The report page of a free-running run: its figures drawn into ``out_dir``, its Markdown returned."""
    return free_report_markdown(rep, make_free_figures(rep, out_dir))
