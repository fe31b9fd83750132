"""study STUDY.yaml: run a scenario over a grid / seeded random draws of its fields.

Every point runs in-process (fleet_core, no ROS), in local processes by
default or on a Dask cluster (--scheduler tcp://HOST:8786). The table (one
CSV row per point: its parameters and figures) goes to --out (default
out/<study file name>/ beside the study file), with the plots the study file asks for.
Rerunning the same command skips the points already in the table. A study
file with a claims: section (studies/paper_claims.yaml) also gets its claims
table written to <out>/claims.md, and with --doc FILE into that Markdown file; a study with a
table: list gets its Markdown result table in <out>/<study>.md (and into the --doc file, between its
markers).

Exit status: 0 done (failed or diverged points are rows, not failures);
1 some point failed with an error other than divergence; 2 bad study file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="study", description=__doc__.split("\n")[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--out", type=Path, help="output directory (default: out/<name> beside the study file)")
    ap.add_argument("--workers", type=int, help="local processes (default: the CPU count)")
    ap.add_argument("--batch", type=int, help="at most this many points per worker task, run side by side "
                    "where their scenarios allow (default 25; 1: one point at a time)")
    ap.add_argument("--scheduler", help="address of a Dask scheduler (dask.distributed) to run the points on")
    ap.add_argument("--only", nargs="+", help="run only these studies of a multi-study file")
    ap.add_argument("--retry-failed", action="store_true", help="rerun points whose row holds an error")
    ap.add_argument("--limit", type=int, help="run at most this many new points per study, then stop")
    ap.add_argument("--doc", type=Path, metavar="FILE", help="also write the claims table, and each study's table:, "
                    "into this Markdown file (a page of docs/), between their markers")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)

    from fleet_analysis.claims import evaluate_claims, claims_markdown, write_claims_table
    from fleet_analysis.study import front_rows, plot_study, printer, run_study
    from fleet_analysis.tables import replace_between, study_table, table_markers
    from fleet_analysis.study_file import StudyError, check_points, load_study
    from fleet_core.errors import ScenarioError

    try:
        doc, studies = load_study(args.study)
        if args.only:
            unknown = set(args.only) - {s.name for s in studies}
            if unknown:
                raise StudyError(f"--only: no such study {sorted(unknown)} (have {[s.name for s in studies]})")
            studies = [s for s in studies if s.name in args.only]
        for study in studies:  # every point of every study fits its base, or nothing runs
            check_points(study)
    except (StudyError, ScenarioError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = args.out or args.study.parent / "out" / args.study.stem
    say = (lambda line: None) if args.quiet else printer()
    runs = {}
    failed = 0
    for study in studies:
        try:
            run = run_study(study, out, workers=args.workers, scheduler=args.scheduler, progress=say,
                            retry_failed=args.retry_failed, limit=args.limit, batch=args.batch)
        except StudyError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        runs[study.name] = run
        failed += sum(1 for r in run.rows if r["error"] and r["diverged"] != "True")
        for png in plot_study(run, out):
            say(f"  plot {png}")
        if study.table:
            md = study_table(run, study.table, front_rows(run) if study.table_rows == "front" else None)
            (out / f"{study.name}.md").write_text(md, encoding="utf-8")
            say(f"  table {out / (study.name + '.md')}")
            if args.doc and replace_between(args.doc, *table_markers(study.name), md, required=False):
                print(f"{study.name}: table written into {args.doc}")
        print(f"{study.name}: {len(run.rows)} rows in {run.table} ({run.ran} run now, {run.skipped} kept)")
    if "claims" in doc:
        if args.only or args.limit:
            print("claims: not evaluated (--only / --limit ran part of the study)")
        else:
            try:
                claims = evaluate_claims(doc["claims"], runs)
            except StudyError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 2
            md = claims_markdown(claims, doc)
            (out / "claims.md").write_text(md, encoding="utf-8")
            print(md)
            print(f"claims table written to {out / 'claims.md'}")
            if args.doc:
                write_claims_table(args.doc, md)
                print(f"and into {args.doc}")
    if failed:
        print(f"{failed} point(s) failed with an error (see the error column)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
