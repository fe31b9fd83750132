#!/usr/bin/env python3
"""run SCENARIO: the distributed fleet on ROS 2, recorded to MCAP (thin wrapper of fleet_bringup.run_cli).

Also ``ros2 run fleet_bringup run`` on a full install. ``run --help`` lists every option.
"""

from __future__ import annotations

import sys

import _paths  # noqa: F401  (source checkout on sys.path)

from fleet_bringup.run_cli import main

if __name__ == "__main__":
    sys.exit(main())
