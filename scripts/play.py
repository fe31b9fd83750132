#!/usr/bin/env python3
"""play BAG: publish a recorded bag's messages in log-time order (like ``ros2 bag play --clock``).

    python scripts/play.py BAG [--topics T ...] [--exclude T ...] [--remap FROM:=TO ...]
        [--rate R] [--clock] [--start-paused] [--wait-subscribers N]
        [--sync TOPIC [--sync-type pkg/msg/Name] [--window W]] [--timeout S] [--ros-args ...]

Put BAG first (``--topics`` takes every following word). For a lockstep
consumer (a fleet node re-run on recorded inputs) use ``--rate 0
--wait-subscribers 1 --sync <its last output>``: nothing is lost and the
player exits once the consumer has answered the last step. The design and
every option: ``fleet_runtime/player.py`` (``python scripts/play.py --help``).
Exit status: 0 done, 1 a wait timed out, 2 bad input, 130/143 interrupted.
"""

from __future__ import annotations

import sys

import _paths  # noqa: F401  (source checkout on sys.path)

if __name__ == "__main__":
    from fleet_runtime.player import run

    sys.exit(run(sys.argv))
