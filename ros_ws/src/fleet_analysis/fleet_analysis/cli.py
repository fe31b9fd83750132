"""check RUN_OR_BAG: figures of merit and invariants of a recorded fleet run.

Reads the bag with fleet_bag (no rclpy), then reports per follower the
tracking error |p_i - p0| (summary, RMS and max after the transient),
thetahat against the true theta, peak |tau|, quantizer output changes,
messages and bytes per topic, and what the quantized topics would cost if
published only on change against the raw state topics. It evaluates the
invariants of :mod:`fleet_analysis.invariants` (a)-(d).

Exit status: 0 every invariant holds on the whole run, 1 an invariant fails, 2 bad input,
3 every invariant holds on the part checked but part of the run was not checked
(fleet_analysis.verdict)
(missing path, unreadable or truncated-to-nothing MCAP, topics missing,
recorded scenario different from ``--scenario``). A bag cut short (killed
recorder) is checked up to its last complete step; the report says where
it ends.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from fleet_core.metrics import DEFAULT_WINDOW_START

from .check import EXIT_BAD_INPUT, EXIT_INVARIANT, EXIT_PARTIAL, MODES, CheckInputError, check_run


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="check", description=__doc__.split("\n")[0],
                                epilog="exit status: 0 every invariant holds on the whole run, 1 an invariant fails, 2 bad input, "
                                "3 every invariant holds on the part checked, but part of the run was not checked")
    p.add_argument("path", type=Path, metavar="RUN_OR_BAG", help="run directory (holding bag/), bag directory or .mcap")
    p.add_argument("--scenario", type=Path, metavar="FILE",
                   help="scenario YAML the bag must have been recorded from (exit 2 if it differs)")
    p.add_argument("--window-start", type=float, default=DEFAULT_WINDOW_START, metavar="S",
                   help=f"start of the steady-state window for RMS / max [s] (default {DEFAULT_WINDOW_START:g})")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--parts", type=Path, nargs="+", metavar="DIR",
                   help="a run prepared for hosts (run --prepare-only --hosts): collect the parts every host recorded "
                        "into its copy DIR into RUN/bag first (fleet_bag.collect_parts); a host missing or cut is "
                        "named and the run is at best PARTIAL (3)")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if not args.parts:
        return _check(args)
    from fleet_bag import BagError, collect_parts

    try:
        collected = collect_parts(args.path, args.parts)
    except BagError as exc:
        print(f"check: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for line in collected.lines():
        print(line, file=sys.stderr)
    status = _check(args)
    if collected.complete or status == EXIT_INVARIANT:
        return status
    # a host's part is missing or cut: what was checked holds at best (the check may not even have found the
    # topics of the missing host: the run as a whole was not checked)
    print("check: PARTIAL: not every host's part was collected (named above)", file=sys.stderr)
    return EXIT_PARTIAL


def _check(args: argparse.Namespace) -> int:
    try:
        rep = check_run(args.path, scenario_file=args.scenario, window_start=args.window_start)
    except CheckInputError as exc:
        print(f"check: error: {exc}", file=sys.stderr)
        if args.json:
            print(json.dumps({"error": str(exc), "path": str(args.path), "exit_code": EXIT_BAD_INPUT}))
        return EXIT_BAD_INPUT
    piece = MODES[rep.run.mode]  # the mode is read from the bag
    print(json.dumps(piece.as_dict(rep), indent=1) if args.json else piece.text(rep))
    return rep.exit_code


if __name__ == "__main__":
    sys.exit(main())
