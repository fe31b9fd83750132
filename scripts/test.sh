#!/usr/bin/env bash
# The test suite (pytest). Installs what it needs on first use.
#
#   scripts/test.sh                 # everything (CI: .ci/run)
#   scripts/test.sh --quick         # the quick tier: every test that starts no ROS graph and no network
#                                   # namespace (tests/conftest.py marks those ros_graph / netns)
#   scripts/test.sh -k quantizer    # pytest options pass through
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/bootstrap.sh"
# shellcheck source=scripts/env.sh
. "$ROOT/scripts/env.sh"
cd "$ROOT"
set +e
python -m pytest "$@"
status=$?
set -e
if [ "$status" -eq 5 ]; then
    echo "test.sh: pytest collected no tests" >&2
    exit 1
fi
exit "$status"
