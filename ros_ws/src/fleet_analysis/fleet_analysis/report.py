"""One-page Markdown report of a recorded run, with the PNG figures (Figs. 5-13).

:func:`write_report` runs the offline check (:mod:`fleet_analysis.check`),
draws the figures (:mod:`fleet_analysis.figures`) and writes, into
``<run>/report/``::

    report.md        metrics table, invariant results, quantization cost, figure links
    check.json       the full check report (``check --json``)
    fig05_*.png ... fig13_*.png
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from fleet_core.metrics import DEFAULT_WINDOW_START

from .check import EXIT_BAD_INPUT, CheckInputError, CheckReport, analyse, analyse_free_run
from .figures import FigureInfo, make_figures
from .formatting import to_dict
from .links import measured_links

REPORT_DIR = "report"
REPORT_NAME = "report.md"


def run_dir_of(path: Path) -> Path:
    """The run directory of a run directory, a bag directory ``<run>/bag`` or an .mcap file."""
    p = Path(path)
    if (p / "bag").is_dir():
        return p
    if p.is_dir():  # a bag directory
        return p.parent
    parent = p.parent  # an .mcap file, inside a bag directory or alone
    return parent.parent if (parent / "metadata.yaml").is_file() else parent


#: Bag metadata entries that describe where a run ran and what went wrong on purpose.
RUN_SETUP_KEYS = (("hosts", "hosts"), ("links", "links"), ("faults", "faults"))


def announce(md: Path, rep: CheckReport) -> None:
    """Print where the report is and the check's verdict."""
    print(f"report: {md} ({len(list(md.parent.glob('fig*.png')))} figures; {rep.verdict.headline})")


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


def _error_markdown(run_dir: Path, message: str) -> str:
    return f"# Run report\n\nRun `{run_dir}`: the bag could not be checked.\n\n```\n{message}\n```\n"


def build_report(path: Path | str, *, out_dir: Path | None = None,
                 window_start: float = DEFAULT_WINDOW_START) -> tuple[Path, CheckReport]:
    """Check the run, write figures, check.json and report.md; raises CheckInputError on bad input."""
    run_dir = run_dir_of(Path(path))
    out = Path(out_dir) if out_dir is not None else run_dir / REPORT_DIR
    free = analyse_free_run(path, window_start=window_start)
    if free is not None:  # a free-running bag: its own figures and report
        from .free_report import free_report_markdown, make_free_figures, to_dict_free

        out.mkdir(parents=True, exist_ok=True)
        free_figs = make_free_figures(free, out)
        (out / "check.json").write_text(json.dumps(to_dict_free(free), indent=1) + "\n", encoding="utf-8")
        md = out / REPORT_NAME
        md.write_text(free_report_markdown(free, free_figs), encoding="utf-8")
        return md, free
    rep = analyse(path, window_start=window_start)
    out.mkdir(parents=True, exist_ok=True)
    figs = make_figures(rep.run, out) if rep.run.steps else []
    (out / "check.json").write_text(json.dumps(to_dict(rep), indent=1) + "\n", encoding="utf-8")
    md = out / REPORT_NAME
    md.write_text(render_markdown(rep, figs, run_dir), encoding="utf-8")
    return md, rep


def write_report(run_dir: Path | str, *, out_dir: Path | None = None,
                 window_start: float = DEFAULT_WINDOW_START) -> Path:
    """Write ``<run>/report/report.md`` and the figures; print and return the report's path.

    Never raises on a bad bag (it is called after a run): the report then
    says why the bag could not be checked, and the error goes to stderr.
    """
    try:
        md, rep = build_report(run_dir, out_dir=out_dir, window_start=window_start)
    except CheckInputError as exc:
        rd = run_dir_of(Path(run_dir))
        out = Path(out_dir) if out_dir is not None else rd / REPORT_DIR
        out.mkdir(parents=True, exist_ok=True)
        md = out / REPORT_NAME
        md.write_text(_error_markdown(rd, str(exc)), encoding="utf-8")
        print(f"report: error: {exc}", file=sys.stderr)
        print(f"report: {md} (the bag could not be checked)")
        return md
    announce(md, rep)
    return md


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="report", description="Write <run>/report/: report.md, check.json and the "
                                "PNG figures (Figs. 5-13) of a recorded run.",
                                epilog="exit status: 0 report written and every invariant holds on the whole run, 1 "
                                "report written but an invariant fails, 2 bad input (nothing written), 3 report "
                                "written, every invariant holds on the part checked but part of the run was not "
                                "checked (fleet_analysis.verdict)")
    p.add_argument("run", type=Path, metavar="RUN", help="run directory (holding bag/), bag directory or .mcap")
    p.add_argument("--out", type=Path, help="output directory (default RUN/report)")
    p.add_argument("--window-start", type=float, default=DEFAULT_WINDOW_START, metavar="S",
                   help=f"start of the steady-state window [s] (default {DEFAULT_WINDOW_START:g})")
    args = p.parse_args(argv)
    try:
        md, rep = build_report(args.run, out_dir=args.out, window_start=args.window_start)
    except CheckInputError as exc:
        print(f"report: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    announce(md, rep)
    return rep.exit_code


if __name__ == "__main__":
    sys.exit(main())
