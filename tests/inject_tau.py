"""An intruder for the graph-monitor test: a node that publishes tau on a follower's topic.

    python tests/inject_tau.py /vessel_1/tau [node_name]

Prints ``publishing <unix time>`` once its publisher exists, then publishes a
zero wrench every 0.1 s until SIGINT/SIGTERM (or 60 s).
"""

from __future__ import annotations

import signal
import sys
import time

import rclpy
from geometry_msgs.msg import WrenchStamped
from rclpy.signals import SignalHandlerOptions

from fleet_ros.qos import STEP_QOS


def main() -> int:
    topic = sys.argv[1]
    name = sys.argv[2] if len(sys.argv) > 2 else "intruder"
    stop: list[int] = []
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda signum, _f: stop.append(signum))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(name)
    pub = node.create_publisher(WrenchStamped, topic, STEP_QOS)
    print(f"publishing {time.time():.6f}", flush=True)
    end = time.monotonic() + 60.0
    node.create_timer(0.1, lambda: pub.publish(WrenchStamped()))
    while not stop and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
