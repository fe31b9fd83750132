"""One-page Markdown report of a recorded run, with its PNG figures (lockstep: Figs. 5-13).

:func:`write_report` runs the offline check (:mod:`fleet_analysis.check`, the
bag opened once), draws the figures of the run's mode and writes, into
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

from .check import EXIT_BAD_INPUT, MODES, CheckInputError, RunReport, check_run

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


def announce(md: Path, rep: RunReport) -> None:
    """Print where the report is and the check's verdict."""
    print(f"report: {md} ({len(list(md.parent.glob('fig*.png')))} figures; {rep.verdict.headline})")


def _error_markdown(run_dir: Path, message: str) -> str:
    return f"# Run report\n\nRun `{run_dir}`: the bag could not be checked.\n\n```\n{message}\n```\n"


def build_report(path: Path | str, *, out_dir: Path | None = None,
                 window_start: float = DEFAULT_WINDOW_START) -> tuple[Path, RunReport]:
    """Check the run (its bag opened once), write figures, check.json and report.md; raises CheckInputError
    on bad input."""
    run_dir = run_dir_of(Path(path))
    out = Path(out_dir) if out_dir is not None else run_dir / REPORT_DIR
    rep = check_run(path, window_start=window_start)
    piece = MODES[rep.run.mode]
    out.mkdir(parents=True, exist_ok=True)
    page = piece.page(rep, out, run_dir)
    (out / "check.json").write_text(json.dumps(piece.as_dict(rep), indent=1) + "\n", encoding="utf-8")
    md = out / REPORT_NAME
    md.write_text(page, encoding="utf-8")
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
