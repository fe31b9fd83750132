#!/usr/bin/env python3
"""Benchmark of one message between two processes: rclpy message objects against serialized CDR (not a test).

A publisher process sends ``--messages`` Vector3Stamped to a subscriber
process, as objects (rclpy converts them) or as the bytes of
``fleet_ros.wire`` (``publish(bytes)``, ``raw=True``), with the fleet's QoS
and executor; every 100 messages the subscriber acknowledges, so neither side
runs ahead of the other's history. Prints the CPU time per message of each
side (process CPU, DDS threads included) and the wall time per message, then
a ping-pong: the one-way latency (median round trip / 2) and the CPU per
round trip of the pinging side.

    python benchmarks/bench_wire.py                 # both encodings, 20,000 messages
    python benchmarks/bench_wire.py --messages 50000 --domain 230
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time

from benchlib import add_domain_argument, hold_domain


ACK_EVERY = 100


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def child(role: str, encoding: str, n: int) -> None:
    """One side of the stream (``pub`` / ``sub``) or of the ping-pong (``ping`` / ``echo``)."""
    import rclpy
    from geometry_msgs.msg import Vector3Stamped

    from fleet_ros.node_main import make_executor, spin_for
    from fleet_ros.qos import INPUT_QOS, STEP_QOS
    from fleet_ros.wire import layout_wire

    raw = encoding == "bytes"
    wire = layout_wire(Vector3Stamped)
    rclpy.init()
    node = rclpy.create_node(f"bench_wire_{role}")
    ex = make_executor()
    ex.add_node(node)
    out_topic, in_topic = {"pub": ("/bench/x", "/bench/ack"), "sub": ("/bench/ack", "/bench/x"),
                           "ping": ("/bench/ping", "/bench/pong"), "echo": ("/bench/pong", "/bench/ping")}[role]
    pub = node.create_publisher(Vector3Stamped, out_topic, STEP_QOS)
    got = [0]
    first_cpu: list[float] = []

    def make(i: int) -> object:
        if raw:
            return wire.encode(i, (1.0 * i, 2.0, 3.0))
        msg = Vector3Stamped()
        msg.header.frame_id = "world"
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(i, 1_000_000_000)
        msg.vector.x, msg.vector.y, msg.vector.z = 1.0 * i, 2.0, 3.0
        return msg

    def on_message(msg: object) -> None:
        got[0] += 1
        if role == "echo":
            pub.publish(msg)
            return
        if role == "sub":
            if got[0] == 1:
                first_cpu.append(cpu_s())
            if raw:
                wire.decode(msg, "bench")  # type: ignore[arg-type]
            else:
                (msg.header.stamp.sec, msg.vector.x, msg.vector.y, msg.vector.z)  # type: ignore[attr-defined]
            if got[0] % ACK_EVERY == 0:
                pub.publish(make(got[0]))

    node.create_subscription(Vector3Stamped, in_topic, on_message, INPUT_QOS, raw=raw)
    print("ready", flush=True)
    deadline = time.monotonic() + 60
    if role in ("sub", "echo"):
        while got[0] < n and time.monotonic() < deadline:
            spin_for(ex, 0.1)
        if role == "sub":
            print(f"{1e6 * (cpu_s() - first_cpu[0]) / n:.1f}", flush=True)
        return
    while (pub.get_subscription_count() < 1 or node.count_publishers(in_topic) < 1) and time.monotonic() < deadline:
        spin_for(ex, 0.05)
    c0, t0 = cpu_s(), time.perf_counter()
    if role == "pub":
        for i in range(n):
            pub.publish(make(i))
            while got[0] < (i + 1) // ACK_EVERY and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=1.0)
        print(f"{1e6 * (cpu_s() - c0) / n:.1f} {1e6 * (time.perf_counter() - t0) / n:.1f}", flush=True)
        return
    lat = []
    for i in range(n):
        t = time.perf_counter()
        pub.publish(make(i))
        while got[0] <= i and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=1.0)
        lat.append((time.perf_counter() - t) / 2)
    print(f"{1e6 * statistics.median(lat[50:]):.0f} {1e6 * (cpu_s() - c0) / n:.0f}", flush=True)


def pair(a: str, b: str, encoding: str, n: int, env: dict[str, str]) -> tuple[str, str]:
    """Run roles ``a`` (the measuring side) and ``b``; their last output lines."""
    procs = [subprocess.Popen([sys.executable, __file__, "--child", role, encoding, str(n)], env=env,
                              stdout=subprocess.PIPE, text=True, start_new_session=True) for role in (b, a)]
    try:
        outs = [p.communicate(timeout=120)[0].strip().splitlines()[-1] for p in reversed(procs)]
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait(timeout=10)
    return outs[0], outs[1]


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3], int(sys.argv[4]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--messages", type=int, default=20_000)
    ap.add_argument("--rounds", type=int, default=3_000, help="ping-pong round trips")
    add_domain_argument(ap)
    args = ap.parse_args()
    domain_lock = hold_domain(args)  # noqa: F841 - held while the benchmark runs
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    print(f"{os.cpu_count()} cores, ROS_DOMAIN_ID {args.domain}, {args.messages} messages, {args.rounds} round trips")
    for encoding in ("objects", "bytes"):
        pub_out, sub_out = pair("pub", "sub", encoding, args.messages, env)
        pub_cpu, pub_wall = pub_out.split()
        ping_out, _ = pair("ping", "echo", encoding, args.rounds, env)
        latency, ping_cpu = ping_out.split()
        print(f"{encoding:7s}: publish {pub_cpu} us CPU/msg ({pub_wall} us wall), deliver {sub_out} us CPU/msg; "
              f"ping-pong one-way {latency} us, {ping_cpu} us CPU per round trip")
    return 0


if __name__ == "__main__":
    sys.exit(main())
