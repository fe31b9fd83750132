"""The lockstep check's report as text (for a terminal), as a JSON-ready mapping and as a Markdown page with
its figures (Figs. 5-13)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from .figures import FigureInfo, make_figures
from .links import link_lines, links_dict, measured_links
from .lockstep_check import CheckReport
from .traffic import kind_stats, link_stats, traffic_dict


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
    lines += link_lines(r.bag)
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
    if rep.traffic and dur:
        policy = r.scenario.communication.preset
        lines += ["", f"Messages and bytes per kind and per link under the {policy} policy (its rules replayed over the "
                      "recorded values; lockstep itself publishes every step) against every step; saving: "
                      "every-step bytes / bytes:"]
        lines += _table(["kind or link", "msg/s", "B/s", "every-step msg/s", "every-step B/s", "saving"],
                        [[ts.name, f"{ts.messages / dur:.4g}", f"{ts.bytes / dur:.4g}",
                          f"{ts.every_step_messages / dur:.4g}", f"{ts.every_step_bytes / dur:.4g}",
                          f"{ts.saving:.1f}x"]
                         for ts in [*kind_stats(rep.traffic), *link_stats(r.scenario, rep.traffic)]])
    lines += ["", f"result: {rep.verdict.headline} ({sum(rep.timings.values()):.2f} s)"]
    return "\n".join(lines)


def to_dict(rep: CheckReport) -> dict[str, Any]:
    r = rep.run
    dur = r.recorded_duration
    return {
        "mode": r.mode.value,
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
        "passed": rep.verdict.passed,
        "failed": list(rep.verdict.failed),
        "complete": rep.verdict.complete,
        "checked": rep.verdict.checked,
        "unchecked": rep.verdict.unchecked,
        "verdict": rep.verdict.headline,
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
        "traffic": traffic_dict(r.scenario, rep.traffic, r.duration),
        "links": links_dict(r.bag),
    }


#: Bag metadata entries that describe where a run ran and what went wrong on purpose.
RUN_SETUP_KEYS = (("hosts", "hosts"), ("links", "links"), ("faults", "faults"))


def _f(x: float, digits: int = 4) -> str:
    return f"{x:.{digits}g}"


def render_markdown(rep: CheckReport, figs: Sequence[FigureInfo], run_dir: Path) -> str:
    r = rep.run
    sc = r.scenario
    verdict = f"**{rep.verdict.headline}**"
    version = r.bag.metadata.get("software_version", "?")
    total_bytes = sum(t.bytes for t in rep.topics)
    lines = [
        f"# Run report: {sc.name}",
        "",
        f"Run `{run_dir}`, bag `{r.bag_path}` ({r.bag.message_count} messages on {len(r.bag.topics)} topics, "
        f"{total_bytes / 1e6:.1f} MB serialized); software {version}. {sc.N} followers, T = {sc.control_period:g} s, "
        f"controller variant `{sc.variant}`. {rep.ends().capitalize()}. Check: {verdict}.",
    ]
    lines += [f"Note: {n}" for n in r.notes]
    setup = [(label, r.bag.metadata[key]) for key, label in RUN_SETUP_KEYS if r.bag.metadata.get(key)]
    measured = [line for link in measured_links(r.bag) for line in link.lines]
    if setup or measured:  # multi-host runs and faults (fleet_bringup.fault_plan and multihost write these)
        lines += ["", "## Hosts, links and faults", ""]
        lines += [f"- {label}: " + "; ".join(f"`{part.strip()}`" for part in value.split(";")) for label, value in setup]
        lines += [f"- measured: {line}" for line in measured]
    lines += ["", "## Invariants", "", "| invariant | result | detail |", "|---|---|---|"]
    for res in rep.invariants:
        mark = "pass" if res.passed else ("FAIL" if res.checked else "not checked")
        detail = res.reason + ("".join(f"<br>- {v}" for v in res.violations[:3]) if res.violations else "")
        lines.append(f"| {res.title} | {mark} | {detail.replace('|', '/')} |")
    if rep.tracking:
        lines += ["", f"## Tracking and adaptation (window: {rep.window_used})", "",
                  "| follower | RMS \\|p-p0\\| [m] | max \\|p-p0\\| [m] | final \\|p-p0\\| [m] | theta | thetahat(end) "
                  "| thetahat error(end) | peak \\|tau\\| surge, sway, yaw |",
                  "|---|---|---|---|---|---|---|---|"]
        for x, m in zip(rep.tracking, rep.metrics):
            lines.append(f"| {x.name} | {_f(x.rms_window)} | {_f(x.max_window)} | {_f(x.final)} | {x.theta:g} "
                         f"| {_f(x.thetahat_final, 5)} | {x.thetahat_error_final:+.4g} | "
                         + ", ".join(_f(v) for v in m.peak_abs_tau) + " |")
    lines += ["", "## Quantization cost (q published only on change vs raw state every step)", "",
              "| follower | signal | raw msg/s | raw B/s | q on change msg/s | q on change B/s | fraction "
              "| q changes/s per component |", "|---|---|---|---|---|---|---|---|"]
    per_comp = {(m.name, "eta"): m.q_eta_changes_per_s for m in rep.metrics}
    per_comp.update({(m.name, "vbar"): m.q_vbar_changes_per_s for m in rep.metrics})
    for c in rep.quant_cost:
        comps = ", ".join(f"{v:.3g}" for v in per_comp.get((c.name, c.signal), ()))
        lines.append(f"| {c.name} | {c.signal} | {c.raw_per_s:.4g} | {c.raw_bytes_per_s:.4g} | "
                     f"{c.on_change_per_s:.4g} | {c.on_change_bytes_per_s:.4g} | {c.ratio:.1%} | {comps} |")
    raw_b = sum(c.raw_bytes for c in rep.quant_cost)
    q_b = sum(c.on_change_bytes for c in rep.quant_cost)
    if raw_b and r.duration:
        lines.append(f"\nAll followers: {raw_b / r.duration / 1e3:.2f} kB/s raw state against "
                     f"{q_b / r.duration / 1e3:.2f} kB/s quantized on change ({q_b / raw_b:.1%} of the bytes). "
                     f"Whole bag: {total_bytes / r.recorded_duration / 1e3:.1f} kB/s over {len(rep.topics)} topics "
                     "(per-topic counts and sizes in `check.json`).")
    lines += ["", "## Figures", ""]
    lines += [f"- [Fig. {f.number}: {f.title}]({f.name})" for f in figs]
    lines.append("")
    return "\n".join(lines)


def lockstep_page(rep: CheckReport, out_dir: Path, run_dir: Path) -> str:
    """The report page of a lockstep run: its figures drawn into ``out_dir``, its Markdown returned."""
    figs = make_figures(rep.run, out_dir) if rep.run.steps else []
    return render_markdown(rep, figs, run_dir)
