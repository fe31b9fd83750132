"""The player node: publishes a planned bag in log-time order; see :mod:`fleet_runtime.player`."""

from __future__ import annotations

import collections
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from fleet_bag import Bag
from fleet_ros.qos import CLOCK_QOS
from fleet_ros.topics import CLOCK_TOPIC, STEP_DEPTH

from .playback import EXIT_FAILED, EXIT_OK, PlayOptions, get_message, open_for_playback, plan_playback

#: Messages published per call of :meth:`PlayerNode.pump` before callbacks get a turn.
BATCH = 512


def _stamp_ns(msg: Any) -> int:
    t = msg.header.stamp if hasattr(msg, "header") else msg.clock
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


class PlayerNode(Node):
    """Publishes a bag; see the module docstring. Drive it with :meth:`pump` (``main`` does)."""

    WAITING, PLAYING, DRAINING, SYNC_END, DONE = "waiting", "playing", "draining", "sync_end", "done"

    def __init__(self, bag: Bag | str | Path, options: PlayOptions | None = None, *,
                 node_name: str = "player", namespace: str | None = None) -> None:
        super().__init__(node_name, namespace=namespace)
        self.options = options or PlayOptions()
        self.bag = bag if isinstance(bag, Bag) else open_for_playback(bag)
        self.plan = plan_playback(self.bag, self.options)
        for note in self.plan.notes:
            self.get_logger().warning(note)
        self.publishers_: dict[str, Any] = {}
        for t in self.plan.topics:
            self.publishers_[t.source] = self.create_publisher(get_message(t.msgtype), t.target, t.qos())
        self.pub_clock = self.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS) if self.options.clock else None
        self.sync_sub = None
        self.acked_ns: int | None = None
        if self.options.sync_topic is not None:
            rel, dur = self.plan.sync_qos
            qos = QoSProfile(
                reliability=ReliabilityPolicy.BEST_EFFORT if rel == "best_effort" else ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if dur == "transient_local" else DurabilityPolicy.VOLATILE,
                history=HistoryPolicy.KEEP_LAST, depth=STEP_DEPTH)
            self.sync_sub = self.create_subscription(
                get_message(self.plan.sync_type or ""), self.options.sync_topic, self._on_sync, qos)
        for name, cb in (("pause", self._srv_pause), ("resume", self._srv_resume),
                         ("toggle_paused", self._srv_toggle), ("is_paused", self._srv_is_paused),
                         ("play_next", self._srv_play_next)):
            self.create_service(Trigger, f"~/{name}", cb)

        self._messages: Iterator[tuple[str, int, bytes]] = self.bag.raw_messages([t.source for t in self.plan.topics])
        self._pending: tuple[str, int, bytes] | None = next(self._messages, None)
        times = [self.bag.read_arrays(t.source, ["log_time_ns"])["log_time_ns"] for t in self.plan.topics if t.count]
        group_times = sorted(set().union(*(a.tolist() for a in times))) if times else []
        #: log times the consumer is expected to answer (None: every group); see the module docstring
        self.expected: set[int] | None = None
        self.last_time_ns: int | None = group_times[-1] if group_times else None
        self.final_answer_ns: int | None = self.last_time_ns  # the answer that ends a --sync playback
        if self.sync_sub is not None and self.plan.sync_recorded is not None:
            answers = self.bag.read_arrays(self.plan.sync_recorded, ["stamp_ns"])["stamp_ns"].tolist()
            self.expected = set(answers) & set(group_times)
            self.final_answer_ns = max(self.expected) if self.expected else None
            skipped = len(group_times) - len(self.expected)
            if skipped:
                self.get_logger().info(
                    f"{skipped} of {len(group_times)} log times have no recorded answer on "
                    f"{self.plan.sync_recorded}: they are played without waiting for one")
        self.group_ns: int | None = None  # log time of the group being published
        self.unanswered: collections.deque[int] = collections.deque()
        self.paused = self.options.start_paused
        self.origin: tuple[float, int] | None = None  # (wall, log ns) anchoring --rate pacing
        self.published = 0
        self.groups = 0
        self.state = self.WAITING
        now = time.monotonic()
        self.started = now
        self.deadline = now + self.options.timeout
        self.last_progress = now
        self.finished = False
        self.exit_status = EXIT_OK
        self.failure: str | None = None
        self.wall_first: float | None = None
        self.wall_last: float | None = None

    # ------------------------------------------------------------------ sync
    def _on_sync(self, msg: Any) -> None:
        ns = _stamp_ns(msg)
        if self.acked_ns is None or ns > self.acked_ns:
            self.acked_ns = ns
            self.last_progress = time.monotonic()
            while self.unanswered and self.unanswered[0] <= ns:
                self.unanswered.popleft()

    def _window_full(self) -> bool:
        return self.sync_sub is not None and len(self.unanswered) >= self.options.window

    # ------------------------------------------------------------------ services
    def pause(self) -> None:
        self.paused = True

    def resume(self) -> None:
        if self.paused:
            self.paused = False
            self.origin = None  # pacing restarts from the next group
            self.last_progress = time.monotonic()

    def _srv_pause(self, _req: Any, res: Any) -> Any:
        self.pause()
        res.success, res.message = True, "paused"
        return res

    def _srv_resume(self, _req: Any, res: Any) -> Any:
        self.resume()
        res.success, res.message = True, "playing"
        return res

    def _srv_toggle(self, _req: Any, res: Any) -> Any:
        if self.paused:
            self.resume()
        else:
            self.pause()
        res.success, res.message = True, "paused" if self.paused else "playing"
        return res

    def _srv_is_paused(self, _req: Any, res: Any) -> Any:
        res.success, res.message = self.paused, "paused" if self.paused else "playing"
        return res

    def _srv_play_next(self, _req: Any, res: Any) -> Any:
        if not self.paused:
            res.success, res.message = False, "not paused"
        elif self.state != self.PLAYING:
            res.success, res.message = False, f"not playing ({self.state})"
        elif self._pending is None:
            res.success, res.message = False, "end of bag"
        elif self._window_full():
            res.success, res.message = False, f"waiting for {self.options.sync_topic} (sync window full)"
        else:
            t = self._pending[1]
            self._start_group(t, time.monotonic())
            while self._pending is not None and self._pending[1] == t:
                self._publish_pending()
            res.success, res.message = True, f"published the group at t = {t / 1e9:.9f} s"
        return res

    # ------------------------------------------------------------------ playing
    def _fail(self, message: str) -> None:
        self.failure = message
        self.exit_status = EXIT_FAILED
        self.finished = True
        self.state = self.DONE

    def missing_subscribers(self) -> list[str]:
        n = self.options.wait_subscribers
        missing = [f"{t.target} ({self.publishers_[t.source].get_subscription_count()}/{n})"
                   for t in self.plan.topics if self.publishers_[t.source].get_subscription_count() < n]
        if self.sync_sub is not None and self.sync_sub.get_publisher_count() < 1:
            missing.append(f"{self.options.sync_topic} (no publisher to sync on)")
        return missing

    def _start_group(self, t: int, now: float) -> None:
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=_time_msg(t)))
        self.group_ns = t
        if self.sync_sub is not None and (self.expected is None or t in self.expected):
            self.unanswered.append(t)
            if self.acked_ns is not None and t <= self.acked_ns:
                self.unanswered.pop()
        self.groups += 1
        self.last_progress = now

    def _publish_pending(self) -> None:
        assert self._pending is not None
        topic, _t, data = self._pending
        self.publishers_[topic].publish(data)
        self.published += 1
        if self.wall_first is None:
            self.wall_first = time.monotonic()
        self._pending = next(self._messages, None)

    def pump(self) -> float:
        """Do what is due now; returns the seconds after which calling again is useful."""
        now = time.monotonic()
        if self.state == self.WAITING:
            missing = self.missing_subscribers()
            if missing:
                if now > self.deadline:
                    self._fail(f"timed out after {self.options.timeout:g} s waiting for subscribers: "
                               + ", ".join(missing))
                return 0.01
            self.state = self.PLAYING
            self.last_progress = now
            self.get_logger().info(
                f"playing {sum(t.count for t in self.plan.topics)} messages on {len(self.plan.topics)} topics"
                + (" (paused)" if self.paused else ""))
        if self.state == self.PLAYING:
            budget = BATCH
            while budget > 0:
                if self._pending is None:
                    self.wall_last = time.monotonic()
                    self.state = self.DRAINING
                    break
                t = self._pending[1]
                if t != self.group_ns:
                    if self.paused:
                        return 0.05
                    if self._window_full():
                        if now - self.last_progress > self.options.timeout:
                            self._fail(self._stall_message())
                            return 0.0
                        return 0.01
                    if self.options.rate > 0:
                        if self.origin is None:
                            self.origin = (now, t)
                        due = self.origin[0] + (t - self.origin[1]) / 1e9 / self.options.rate
                        if due > now:
                            return min(due - now, 0.05)
                    self._start_group(t, now)
                self._publish_pending()
                budget -= 1
            else:
                return 0.0
        if self.state == self.DRAINING:
            end = time.monotonic() + self.options.timeout
            for topic in self.plan.topics:
                pub = self.publishers_[topic.source]
                left = max(0.0, end - time.monotonic())
                if topic.reliability == "reliable" and not pub.wait_for_all_acked(
                        Duration(nanoseconds=int(left * 1e9))):
                    self._fail(f"timed out after {self.options.timeout:g} s waiting for the subscribers of "
                               f"{topic.target} to acknowledge every message")
                    return 0.0
            self.state = self.SYNC_END if self.sync_sub is not None else self.DONE
            self.last_progress = time.monotonic()
        if self.state == self.SYNC_END:
            if self.final_answer_ns is None or (self.acked_ns is not None and self.acked_ns >= self.final_answer_ns):
                self.state = self.DONE
            elif now - self.last_progress > self.options.timeout:
                self._fail(self._stall_message())
                return 0.0
            else:
                return 0.01
        if self.state == self.DONE and not self.finished:
            self.finished = True
            wall = (self.wall_last or now) - (self.wall_first or now)
            self.get_logger().info(f"played {self.published} messages in {self.groups} log-time groups "
                                   f"({wall:.2f} s)")
        return 0.0

    def _stall_message(self) -> str:
        got = "nothing" if self.acked_ns is None else f"t = {self.acked_ns / 1e9:.9f} s"
        at = "the end" if self._pending is None else f"t = {self._pending[1] / 1e9:.9f} s"
        return (f"no progress on {self.options.sync_topic} for {self.options.timeout:g} s: the consumer answered "
                f"up to {got}, the player is at {at} ({len(self.unanswered)} groups unanswered)")


def _time_msg(ns: int) -> Any:
    from builtin_interfaces.msg import Time

    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
