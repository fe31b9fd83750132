#!/usr/bin/env python3
"""A plant written against docs/plant_contract.md only: no fleet_core, no fleet_ros import.

Its own rclpy node and its own integration of the vessel model of the paper
(eq. 1), written again here::

    eta_dot = J(psi) v
    M v_dot + C(v) v + theta Gamma(v) v = tau + M J(psi)^T xi(t)
    C(v) = [[0, 0, -c1], [0, 0, c2], [c1, -c2, 0]],  c1 = l1 v2 + l2 r,  c2 = l3 v1
    Gamma(v) = [[g11, 0, 0], [0, g, g], [0, g, g]],  g11 = a0 + a1 v1,  g = b0 + b1 v2 + b2 r

It subscribes ``tau`` (geometry_msgs/WrenchStamped, body frame), applies the
newest one (zero-order hold, zero before the first), and every 10 ms of its
own wall clock integrates from its previous tick to now (classical RK4 in
pieces of at most 10 ms) and publishes ``plant/odom`` (nav_msgs/Odometry:
pose in ``world``, twist in ``<ns>/base_link``) stamped with the system
clock. It holds its initial state until ``/fleet/start`` (the contract's
option) or its first tau, whichever comes first (a tau is stamped in fleet
time, so it also says the fleet has started), and publishes that state
before it, so the fleet has its first sample.

The contract's start rule: it publishes its first sample only once its tau
subscription has matched a publisher (the controller), so the fleet, which
waits for every follower's first sample, also knows that this plant hears
its controller. After the start it holds a tau for at most ``tau_timeout``
seconds of its stamp's age (fleet time) and then applies zero, as the
contract asks.

    python outside_plant.py CONFIG.yaml --ros-args -r __ns:=/vessel_2

CONFIG: ``{M: 3x3, coriolis: [l1, l2, l3], d11: [a0, a1], d: [b0, b1, b2], theta, eta0: 3, v0: 3,
xi: [[[amplitude, frequency, phase, sin|cos], ...] x 3 components]}``, and for the tests of the start:
``start_delay`` (seconds to wait before the node is created: a plant that comes up late), ``tau: false``
(no tau subscription at all: a plant the fleet must refuse to start with), ``tau_timeout`` (0.5 s).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np
import rclpy
import yaml
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

PERIOD_NS = 10_000_000  # 100 Hz


class Model:
    def __init__(self, cfg: dict) -> None:
        self.M = np.array(cfg["M"], dtype=float)
        self.Minv = np.linalg.inv(self.M)
        self.l1, self.l2, self.l3 = (float(x) for x in cfg["coriolis"])
        self.a0, self.a1 = (float(x) for x in cfg["d11"])
        self.b0, self.b1, self.b2 = (float(x) for x in cfg["d"])
        self.theta = float(cfg["theta"])
        self.xi_terms = [[(float(a), float(w), float(ph), fn) for a, w, ph, fn in comp] for comp in cfg["xi"]]

    def xi(self, t: float) -> np.ndarray:
        return np.array([sum(a * (math.sin if fn == "sin" else math.cos)(w * t + ph) for a, w, ph, fn in comp)
                         for comp in self.xi_terms])

    def f(self, t: float, s: np.ndarray, tau: np.ndarray) -> np.ndarray:
        psi, v = s[2], s[3:6]
        v1, v2, r = v
        c, sn = math.cos(psi), math.sin(psi)
        J = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        c1, c2 = self.l1 * v2 + self.l2 * r, self.l3 * v1
        C = np.array([[0.0, 0.0, -c1], [0.0, 0.0, c2], [c1, -c2, 0.0]])
        g11, g = self.a0 + self.a1 * v1, self.b0 + self.b1 * v2 + self.b2 * r
        Gamma = np.array([[g11, 0.0, 0.0], [0.0, g, g], [0.0, g, g]])
        v_dot = self.Minv @ (tau - C @ v - self.theta * Gamma @ v) + J.T @ self.xi(t)
        return np.concatenate([J @ v, v_dot])


class OutsidePlant(Node):
    def __init__(self, cfg: dict) -> None:
        super().__init__("plant")
        self.model = Model(cfg)
        self.state = np.array([*cfg["eta0"], *cfg["v0"]], dtype=float)
        self.tau = np.zeros(3)
        self.tau_stamp = -1
        self.start_ns: int | None = None  # system time of fleet time 0
        self.t_ns = 0  # system time of the state held (after the start)
        ns = self.get_namespace().strip("/")
        self.body = f"{ns}/base_link"
        reliable = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                              history=HistoryPolicy.KEEP_LAST, depth=10)
        latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST, depth=1)
        self.tau_timeout_ns = round(float(cfg.get("tau_timeout", 0.5)) * 1e9)
        self.pub = self.create_publisher(Odometry, "plant/odom", reliable)
        self.sub_tau = (self.create_subscription(WrenchStamped, "tau", self.on_tau, reliable)
                        if cfg.get("tau", True) else None)
        self.create_subscription(Clock, "/fleet/start", self.on_start, latched)
        self.timer = self.create_timer(PERIOD_NS / 1e9, self.on_tick)

    def on_tau(self, msg: WrenchStamped) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if msg.header.frame_id != self.body:
            self.get_logger().error(f"tau in frame {msg.header.frame_id!r}, expected {self.body!r}: ignored")
            return
        if self.start_ns is None:
            # a tau comes only once the fleet runs, stamped in fleet time: /fleet/start is late (discovery
            # can take a second or more); start from the state held now, not by integrating the time since
            # fleet time 0 in one go under this tau (which made the loop diverge)
            now = time.time_ns()
            self.start_ns, self.t_ns = now - stamp, now
        if stamp >= self.tau_stamp:
            self.tau_stamp = stamp
            w = msg.wrench
            self.tau = np.array([w.force.x, w.force.y, w.torque.z])

    def on_start(self, msg: Clock) -> None:
        if self.start_ns is None:
            self.start_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
            self.t_ns = self.start_ns

    def held_tau(self, t_fleet_ns: int) -> np.ndarray:
        """The tau to apply at fleet time t: the newest, unless older than tau_timeout (then zero)."""
        if self.tau_stamp < 0 or t_fleet_ns - self.tau_stamp > self.tau_timeout_ns:
            return np.zeros(3)
        return self.tau

    def on_tick(self) -> None:
        now = time.time_ns()
        if self.start_ns is None and self.sub_tau is not None and self.sub_tau.get_publisher_count() == 0:
            return  # the contract: no first sample before tau can be heard
        if self.start_ns is not None and now > self.t_ns:
            pieces = -(-(now - self.t_ns) // PERIOD_NS)
            h = (now - self.t_ns) / 1e9 / pieces
            t0 = (self.t_ns - self.start_ns) / 1e9
            s = self.state
            tau = self.held_tau(self.t_ns - self.start_ns)
            for j in range(pieces):  # classical RK4 under the tau held
                t = t0 + j * h
                k1 = self.model.f(t, s, tau)
                k2 = self.model.f(t + h / 2, s + h / 2 * k1, tau)
                k3 = self.model.f(t + h / 2, s + h / 2 * k2, tau)
                k4 = self.model.f(t + h, s + h * k3, tau)
                s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            self.state, self.t_ns = s, now
        self.publish(now)

    def publish(self, stamp_ns: int) -> None:
        x, y, psi, v1, v2, r = (float(c) for c in self.state)
        msg = Odometry()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.header.frame_id = "world"
        msg.child_frame_id = self.body
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(psi / 2), math.cos(psi / 2)
        msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.angular.z = v1, v2, r
        self.pub.publish(msg)


def main() -> int:
    args = rclpy.utilities.remove_ros_args(sys.argv)
    with open(args[1], encoding="utf-8") as f:
        cfg = yaml.safe_load(f)
    delay = float(cfg.get("start_delay", 0.0))
    if delay > 0:  # a plant that comes up after the rest of the fleet
        time.sleep(delay)
        print(f"outside plant: up after a start delay of {delay:g} s at system time {time.time_ns()} ns", flush=True)
    rclpy.init(args=sys.argv)
    node = OutsidePlant(cfg)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
