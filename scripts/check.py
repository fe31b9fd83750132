#!/usr/bin/env python3
"""check RUN_OR_BAG: offline invariants and figures of merit of a recorded run (no rclpy).

Thin wrapper of fleet_analysis.cli.main; see ``check --help``. Exit status:
0 every invariant holds, 1 an invariant fails, 2 bad input.
"""

from __future__ import annotations

import sys

import _paths  # noqa: F401  (source checkout on sys.path)

from fleet_analysis.cli import main

if __name__ == "__main__":
    sys.exit(main())
