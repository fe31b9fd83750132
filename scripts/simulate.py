#!/usr/bin/env python3
"""simulate: the in-process simulator (no ROS) (thin wrapper of fleet_bringup.simulate_cli; ``simulate --help`` lists every option)."""

from __future__ import annotations

import sys

import _paths  # noqa: F401  (source checkout on sys.path)

from fleet_bringup.simulate_cli import main

if __name__ == "__main__":
    sys.exit(main())
