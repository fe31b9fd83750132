#!/usr/bin/env bash
# The test suite (pytest). Installs what it needs on first use.
#
#   scripts/test.sh                 # everything (CI: .ci/run)
#   scripts/test.sh --quick         # the quick tier: every test that starts no ROS graph and no network
#                                   # namespace (tests/conftest.py marks those ros_graph / netns), on
#                                   # every core (pytest-xdist, one test file per worker); the whole
#                                   # suite runs serially: its ROS tests time real nodes
#   scripts/test.sh -k quantizer    # pytest options pass through
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/bootstrap.sh"
# shellcheck source=scripts/env.sh
. "$ROOT/scripts/env.sh"
cd "$ROOT"
set +e
workers=()
for arg in "$@"; do
    if [ "$arg" = "--quick" ]; then workers=(-n auto --dist loadfile); fi
done
python -m pytest "${workers[@]}" "$@"
status=$?
set -e
if [ "$status" -eq 5 ]; then
    echo "test.sh: pytest collected no tests" >&2
    exit 1
fi
exit "$status"
