#!/usr/bin/env python3
"""bench_bag_writer: CPU per message of fleet_bag.BagWriter.write, the recorder's per-message cost.

    python benchmarks/bench_bag_writer.py [--messages 300000] [--topics 36] [--repeat 3]

Writes ``--messages`` serialized geometry_msgs/Vector3Stamped (52 bytes, frame
"world", as the fleet's per-step topics) round-robin over ``--topics`` topics
into a temporary bag and prints the process CPU time per message of the
``write`` calls (best of ``--repeat``), plus the close. No rclpy, no ROS graph.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path



def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--messages", type=int, default=300_000)
    ap.add_argument("--topics", type=int, default=36)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    from fleet_bag import BagWriter
    from fleet_bag.typesupport import jazzy_typestore

    ts = jazzy_typestore()
    T = ts.types
    msg = T["geometry_msgs/msg/Vector3Stamped"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="world"),
        vector=T["geometry_msgs/msg/Vector3"](x=1.0, y=2.0, z=3.0))
    raw = bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/Vector3Stamped"))
    topics = [f"/vessel_{i}/quantity" for i in range(args.topics)]
    per_msg, closes = [], []
    for _ in range(max(1, args.repeat)):
        with tempfile.TemporaryDirectory(prefix="fleet-bench-writer-") as tmp:
            w = BagWriter(Path(tmp) / "bag")
            w.open()
            for t in topics:
                w.add_topic(t, "geometry_msgs/msg/Vector3Stamped")
            c0 = time.process_time()
            for i in range(args.messages):
                w.write(topics[i % args.topics], 10**9 + i, raw)
            c1 = time.process_time()
            w.close()
            closes.append(time.process_time() - c1)
            per_msg.append((c1 - c0) / args.messages)
    print(f"BagWriter.write: {min(per_msg) * 1e6:.2f} us CPU per message (best of {len(per_msg)}; "
          f"{args.messages} messages of {len(raw)} B on {args.topics} topics); close {min(closes):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
