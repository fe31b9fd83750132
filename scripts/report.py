#!/usr/bin/env python3
"""report RUN: write RUN/report/ (report.md, check.json, PNG figures of Figs. 5-13) of a recorded run.

Thin wrapper of fleet_analysis.report.main (``run`` calls ``write_report`` after a
successful run). No rclpy. Exit status of the
command: 0 report written and every invariant holds, 1 an invariant fails,
2 bad input.
"""

from __future__ import annotations

import sys

import _paths  # noqa: F401  (source checkout on sys.path)

from fleet_analysis.report import main

if __name__ == "__main__":
    sys.exit(main())
