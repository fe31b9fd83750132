"""Emulated link latency in the receive path, for kernels without netem.

A multi-host run with a ``delay`` fault on a host whose kernel has no netem
qdisc starts that host's processes with ``FLEET_RX_DELAY_MS`` (and
``FLEET_RX_JITTER_MS``). A node that subscribes through :func:`subscribe`
then holds every received message for delay + U(-jitter, +jitter) ms
(never less than 0) before its callback runs, per subscription in arrival
order (a reliable DDS stream is delivered in order; netem could reorder).
Resolution: one timer per node at 1 ms, running only while messages wait.

This is "emulated" delay and reports say so: it delays what the node
receives, not packets on the wire, so DDS's own heartbeats and repairs are
not delayed, and messages from nodes on the same host are delayed too.
Without the variables, :func:`subscribe` is ``node.create_subscription``.
"""

from __future__ import annotations

import heapq
import itertools
import os
import random
import time
import weakref
from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.subscription import Subscription

DELAY_ENV = "FLEET_RX_DELAY_MS"
JITTER_ENV = "FLEET_RX_JITTER_MS"
RESOLUTION_S = 0.001


class ReceiveDelay:
    """Holds messages for ``delay_s`` +- ``jitter_s`` before their callbacks; one per node."""

    def __init__(self, node: Node, delay_s: float, jitter_s: float = 0.0, *, seed: int | None = None) -> None:
        if delay_s < 0 or jitter_s < 0:
            raise ValueError(f"delay and jitter must be >= 0, got {delay_s}, {jitter_s}")
        self.delay_s = delay_s
        self.jitter_s = jitter_s
        self.rng = random.Random(seed)
        self.queue: list[tuple[float, int, Callable[[Any], None], Any]] = []
        self.seq = itertools.count()
        self.last_due: dict[int, float] = {}
        # a steady clock: the fleet's nodes run on sim time, which stands still between steps
        from rclpy.clock import Clock
        from rclpy.clock_type import ClockType

        self.timer = node.create_timer(RESOLUTION_S, self._release, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.timer.cancel()

    def wrap(self, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        key = next(self.seq)

        def held(msg: Any) -> None:
            hold = self.delay_s + (self.rng.uniform(-self.jitter_s, self.jitter_s) if self.jitter_s else 0.0)
            due = max(time.monotonic() + max(0.0, hold), self.last_due.get(key, 0.0))
            self.last_due[key] = due
            heapq.heappush(self.queue, (due, next(self.seq), callback, msg))
            if self.timer.is_canceled():
                self.timer.reset()

        return held

    def _release(self) -> None:
        now = time.monotonic()
        while self.queue and self.queue[0][0] <= now:
            _, _, callback, msg = heapq.heappop(self.queue)
            callback(msg)
        if not self.queue:
            self.timer.cancel()


#: Each node's ReceiveDelay (None: no delay configured), made on its first subscription.
_DELAYS: weakref.WeakKeyDictionary[Node, ReceiveDelay | None] = weakref.WeakKeyDictionary()


def from_env(node: Node) -> ReceiveDelay | None:
    """The node's ReceiveDelay when FLEET_RX_DELAY_MS is set (created once per node)."""
    if node in _DELAYS:
        return _DELAYS[node]
    delay = None
    raw = os.environ.get(DELAY_ENV)
    if raw:
        delay = ReceiveDelay(node, float(raw) / 1e3, float(os.environ.get(JITTER_ENV) or 0.0) / 1e3)
        node.get_logger().warning(f"EMULATED receive delay {float(raw):g} ms +- "
                                  f"{float(os.environ.get(JITTER_ENV) or 0.0):g} ms on every subscription")
    _DELAYS[node] = delay
    return delay


def subscribe(node: Node, msg_type: Any, topic: str, callback: Callable[[Any], None], qos: QoSProfile, *,
              raw: bool = False) -> Subscription:
    """``node.create_subscription``, through the emulated receive delay when one is configured."""
    delay = from_env(node)
    return node.create_subscription(msg_type, topic, delay.wrap(callback) if delay else callback, qos, raw=raw)
