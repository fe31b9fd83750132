#!/usr/bin/env python3
"""report RUN: write RUN/report/ (report.md, check.json, PNG figures of Figs. 5-13) of a recorded run.

Importable from scripts/ as ``report``: scripts/run.py calls
``write_report(run_dir)`` after a successful run. No rclpy. Exit status of the
command: 0 report written and every invariant holds, 1 an invariant fails,
2 bad input.
"""

from __future__ import annotations

import sys

import _paths  # noqa: F401  (source checkout on sys.path)

from fleet_analysis.report import main, write_report

__all__ = ["main", "write_report"]

if __name__ == "__main__":
    sys.exit(main())
