#!/usr/bin/env bash
# The main job: the paper example (Section V) end to end on the distributed
# ROS 2 system -- every node its own process, lockstep sim time, recorded to
# MCAP -- then the offline check and the paper's figures from the bag.
#
#   scripts/main.sh                      # full horizon, t in [0, 100 pi] s
#   scripts/main.sh --duration 20        # any scripts/run.py option passes through
#
# Installs what it needs on first use (scripts/bootstrap.sh).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/bootstrap.sh"
# shellcheck source=scripts/env.sh
. "$ROOT/scripts/env.sh"
cd "$ROOT"
exec python scripts/run.py scenarios/paper_example.yaml "$@"
