#!/usr/bin/env python3
"""Benchmark of the distributed system (issue figures; not a test).

For each grouping it runs the paper example with recording on, and prints
steps per second, stepping wall time (after start-up), real-time factor,
the largest resident memory of any node process, and the CPU per step
while stepping (every process, this one included, by process and by
thread kind: Python, Fast DDS shared-memory receive, Fast DDS events).
It also measures the one-way topic latency between two processes
(ping-pong, reliable QoS, EventsExecutor) and prints the ratio of the time
per step to (critical-path hops x latency).

    python benchmarks/bench_distributed.py                 # full horizon, node and vessel grouping
    python benchmarks/bench_distributed.py --steps 3000 --groups node vessel all
    python benchmarks/bench_distributed.py --steps 6000 --groups vessel --live off idle on   # run.py --live's cost

With ``--live idle`` the run has the live view (run.py --live) and nobody
watching; with ``--live on`` also a Foxglove WebSocket client in this
process subscribed to every channel it serves (the worst case: a Foxglove
app showing everything); the client's CPU is this process's (``supervisor``
among the processes), the live view's is the process ``live_view``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import threading
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import ProcessMonitor, add_domain_argument, hold_domain

ECHO = r"""
import sys, rclpy
from geometry_msgs.msg import Vector3Stamped
from fleet_ros.qos import STEP_QOS
from fleet_ros.node_main import make_executor, spin_for
rclpy.init()
node = rclpy.create_node("bench_echo")
pub = node.create_publisher(Vector3Stamped, "/bench/pong", STEP_QOS)
sub = node.create_subscription(Vector3Stamped, "/bench/ping", pub.publish, STEP_QOS)
ex = make_executor(); ex.add_node(node)
print("ready", flush=True)
while rclpy.ok():
    spin_for(ex, 0.1)
"""


def measure_latency(domain: int, rounds: int) -> float:
    """Median one-way latency [s] between two processes (round trip / 2)."""
    import rclpy
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.utilities import try_shutdown

    from fleet_ros.node_main import make_executor, spin_for
    from fleet_ros.qos import STEP_QOS

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    echo = subprocess.Popen([sys.executable, "-c", ECHO], env=env, stdout=subprocess.PIPE, start_new_session=True)
    try:
        assert echo.stdout is not None
        echo.stdout.readline()
        rclpy.init()
        node = rclpy.create_node("bench_ping")
        got: list[int] = []
        pub = node.create_publisher(Vector3Stamped, "/bench/ping", STEP_QOS)
        node.create_subscription(Vector3Stamped, "/bench/pong", lambda m: got.append(int(m.header.stamp.sec)),  # type: ignore[attr-defined]
                                 STEP_QOS)
        ex = make_executor()
        ex.add_node(node)
        deadline = time.monotonic() + 30
        while (pub.get_subscription_count() < 1 or node.count_publishers("/bench/pong") < 1) and time.monotonic() < deadline:
            spin_for(ex, 0.05)
        samples = []
        msg = Vector3Stamped()
        for i in range(rounds + 50):
            msg.header.stamp.sec = i
            t0 = time.perf_counter()
            pub.publish(msg)
            while not got or got[-1] != i:
                ex.spin_once(timeout_sec=1.0)
                if time.perf_counter() - t0 > 5:
                    raise RuntimeError("latency probe: no echo within 5 s")
            if i >= 50:
                samples.append((time.perf_counter() - t0) / 2)
        node.destroy_node()
        try_shutdown()
        return float(statistics.median(samples))
    finally:
        os.killpg(echo.pid, 9)
        echo.wait(timeout=10)


class LiveClient:
    """A Foxglove WebSocket client in a thread: subscribes to every advertised channel, counts the data frames."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.frames = 0
        self.channels: set[str] = set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self.thread.start()

    async def _run(self) -> None:
        import websockets

        loop = asyncio.get_running_loop()
        deadline = loop.time() + 120.0
        while True:
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"])  # type: ignore[list-item]
                break
            except OSError:
                if loop.time() > deadline or self.stop.is_set():
                    return
                await asyncio.sleep(0.2)  # the live view is still starting
        async with ws:
            next_id = 0
            while not self.stop.is_set():
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.5)
                except (asyncio.TimeoutError, websockets.ConnectionClosed):
                    if ws.state.name == "CLOSED":
                        return
                    continue
                if isinstance(frame, bytes):
                    self.frames += 1
                    continue
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    subs = []
                    for c in msg["channels"]:
                        self.channels.add(c["topic"])
                        subs.append({"id": next_id, "channelId": c["id"]})
                        next_id += 1
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def critical_path_hops(scenario) -> int:  # type: ignore[no-untyped-def]
    """Topic hops on the longest causal chain of one step.

    tick -> leader -> the controllers along the longest in-neighbour chain ->
    plant -> quantizer -> lockstep (the quantizer's q_vbar at t_(k+1) closes the
    step). On a graph with cycles the chain runs through the sweeps.
    """
    g = scenario.graph
    order = g.topological_order()
    if order is None:
        depth = g.jacobi_sweeps() + 1
    else:
        level = [1] * g.N
        for i in order:
            for k, _ in g.in_neighbours(i):
                level[i] = max(level[i], level[k] + 1)
        depth = max(level)
    return int(1 + depth + 3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", type=Path, default=Path(__file__).parent.parent / "scenarios" / "paper_example.yaml")
    ap.add_argument("--steps", type=int, help="control steps (default: the whole horizon, 31,416)")
    ap.add_argument("--groups", nargs="+", default=["node", "vessel"], choices=("node", "vessel", "all"))
    ap.add_argument("--recording", nargs="+", default=["subscriber"], choices=("subscriber", "parts"),
                    help="how the bag is recorded (run.py --recording); each is measured for each group")
    ap.add_argument("--derived", nargs="+", default=["on"], choices=("on", "off"),
                    help="publish the derived values e1, e2, thetahat, v (run.py --[no-]publish-derived); each is "
                         "measured for each group and recording")
    ap.add_argument("--live", nargs="+", default=["off"], choices=("off", "idle", "on"),
                    help="without the live view (run.py --live), with it and no client (idle), or with it and a "
                         "client subscribed to everything (on)")
    add_domain_argument(ap)
    ap.add_argument("--latency-rounds", type=int, default=2000)
    args = ap.parse_args()
    domain_lock = hold_domain(args)  # noqa: F841 - held while the benchmark runs

    from fleet_core.scenario import load_scenario
    from fleet_bringup.parts import merge_parts
    from fleet_bringup.plan_live import LiveView
    from fleet_bringup.rundir import prepare_run
    from fleet_bringup.supervisor import Supervisor
    from fleet_bringup.verify import verify_bag

    scenario = load_scenario(args.scenario)
    steps = args.steps or scenario.steps
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    os.environ.update(ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    results: dict[str, tuple[float, ProcessMonitor]] = {}
    with tempfile.TemporaryDirectory(prefix="fleet-bench-") as tmp:
        runs = [(r, d, g, v) for r in args.recording for d in args.derived for g in args.groups for v in args.live]
        for recording, derived, group, live in runs:
            label = "/".join([group] + ([recording] if len(args.recording) > 1 else [])
                             + ([f"derived {derived}"] if len(args.derived) > 1 else [])
                             + ([] if live == "off" else [f"live-{live}"]))
            repeat = len([k for k in results if k.split("#")[0] == label])
            label += f"#{repeat + 1}" if repeat else ""  # a configuration given twice (--live off on off on)
            port = free_port() if live != "off" else 0
            plan = prepare_run(scenario.with_publish_derived(derived == "on"),
                               Path(tmp) / label.replace("/", "-").replace(" ", "_").replace("#", "-"),
                               steps=steps, record=True, recording=recording,
                               guards=[LiveView(host="127.0.0.1", port=port)] if live != "off" else [])
            client = LiveClient(port) if live == "on" else None
            monitor = ProcessMonitor()
            sup = Supervisor(plan, grouping=group, env=env, progress=lambda line: None, monitor=monitor)
            outcome = sup.run()
            if client is not None:
                client.close()
                print(f"{label}: the client received {client.frames} messages on {len(client.channels)} channels")
            merged, lines = merge_parts(plan) if recording == "parts" else (True, [])
            ok, more = verify_bag(plan, outcome.completed_steps, plan.bag_dir)  # type: ignore[arg-type]
            if outcome.status != 0 or not ok or not merged:
                print(f"{label}: run failed: {outcome.message}\n" + "\n".join(lines + more))
                return 1
            results[label] = (outcome.stepping_s, monitor)
    latency = measure_latency(args.domain, args.latency_rounds)
    hops = critical_path_hops(scenario)
    T = scenario.control_period
    print(f"scenario {scenario.name}: {steps} steps, recording on, {os.cpu_count()} cores, derived values "
          + " / ".join(args.derived))
    print(f"one-way latency between two processes: {latency * 1e6:.0f} us (median of {args.latency_rounds})")
    print(f"critical path: {hops} hops per step -> {hops * latency * 1e6:.0f} us")
    for group, (stepping, monitor) in results.items():
        peak, cpu = monitor.peak, monitor.cpu
        per_step = stepping / steps
        top = max(peak.items(), key=lambda kv: kv[1]) if peak else ("-", 0.0)
        print(f"group {group:15s}: {stepping:7.1f} s wall, {steps / stepping:6.0f} steps/s, "
              f"{steps * T / stepping:5.1f}x real time, {per_step * 1e6:6.0f} us/step, "
              f"ratio to hops x latency {per_step / (hops * latency):4.1f}, "
              f"peak RSS {top[1]:.0f} MB ({top[0]}), all: "
              + ", ".join(f"{k} {v:.0f}" for k, v in sorted(peak.items())))
        print("    CPU seconds per process (sampled once a second): "
              + ", ".join(f"{k} {v:.1f}" for k, v in sorted(cpu.items(), key=lambda kv: -kv[1])))
        steady = monitor.cpu_per_step(steps)
        if steady is not None:
            total, by_proc, by_kind = steady
            print(f"    CPU per step while stepping (15-85 % of the run, every process): {total * 1e6:.0f} us; "
                  "by thread kind: " + ", ".join(f"{k} {v * 1e6:.0f}" for k, v in
                                                 sorted(by_kind.items(), key=lambda kv: -kv[1]) if v > 0)
                  + "; by process: " + ", ".join(f"{k} {v * 1e6:.0f}" for k, v in
                                                 sorted(by_proc.items(), key=lambda kv: -kv[1])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
