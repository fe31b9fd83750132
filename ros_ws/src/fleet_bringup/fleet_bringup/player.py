"""player: publishes a recorded bag's messages in log-time order, like ``ros2 bag play --clock``.

    python -m fleet_bringup.player BAG [--topics T ...] [--exclude T ...] [--remap FROM:=TO ...]
        [--rate R] [--clock] [--start-paused] [--wait-subscribers N]
        [--sync TOPIC [--window W] [--sync-recorded TOPIC] [--sync-type pkg/msg/Name]]
        [--timeout S] [--depth N] [--ros-args ...]

What is published
    Every selected topic's recorded CDR bytes, unchanged (``publish(bytes)``:
    nothing is deserialized), in log-time order (ties in recording order).
    In the fleet's bags the log time is the header stamp t_k, so all messages
    of one control step form one *group* of equal log time. ``--remap``
    renames topics (exact names, or a namespace prefix: ``/vessel_1/:=/ghost/``);
    ROS remapping rules after ``--ros-args`` apply as well. With ``--clock``
    the player publishes ``/clock`` (rosgraph_msgs/Clock, best effort, as by
    ROS convention) = the log time of each group, before that group's
    messages, and a recorded ``/clock`` is not played.

QoS
    Each publisher takes reliability and durability from the offered QoS the
    bag recorded for its topic when every recorded publisher offered the same
    (so the fleet's per-step topics play reliable + transient_local like
    STEP_QOS, a recorded /clock best effort); otherwise, or with no recorded
    QoS, the stronger policy (reliable, transient_local), which every reader
    accepts. The recorded depth is not used (rmw reports 0); the
    history is keep_last with depth = the number of messages the topic has in
    the selection (``--depth`` overrides), i.e. the writer keeps the whole
    topic.

No-loss playback (the design)
    A consumer loses nothing if (1) every message reaches its reader cache
    and (2) the cache never overflows before the consumer takes it.

    (1) The fleet's per-step topics are played reliable + transient_local,
        and every publisher keeps every message of its topic, so a reader
        that matches late (DDS discovery is asynchronous) is sent the whole
        history, and nothing is ever overwritten in the writer. ``--wait-subscribers N`` additionally holds
        playback until each played topic has N matched subscriptions (bounded
        by ``--timeout``; on timeout the player exits 1 naming the topics).
        At the end the player waits (bounded) until every reliable reader has
        acknowledged every message before it exits.
    (2) A reader's history is bounded (keep_last 1000 for the fleet's nodes).
        ``--sync TOPIC`` is lockstep flow control: the player subscribes to
        an output the consumer publishes once per step, stamped with the step
        it completes (e.g. ``/vessel_2/thetahat`` for a controller; in the
        fleet's bags that stamp is the log time of the step's inputs), and
        starts a new group only while fewer than ``--window`` W (default 10)
        groups are published but not yet answered, so at most W groups'
        messages wait in any reader (W must stay below the consumer's reader
        depth, 1000 for the fleet's nodes). It then also ends only when the
        consumer has answered the last group. Which groups get an answer is
        read from the recording of the consumer's output (``--sync-recorded``,
        by default the sync topic itself, or the bag topic the namespace
        ``--remap`` rules map onto it): a group at a log time without a
        recorded answer, such as the quantized final state at t_K that no
        step uses, is published without waiting for one. Without such a
        recording every group is expected to be answered. W = 1 is strict lockstep;
        a few groups of pipelining are fastest (3000 steps of one controller:
        about 1.6 s at W = 4..10, 2.2 s at W = 1, 4 s at W = 100).
        Without ``--sync`` (2) holds only while no played topic has more
        messages than the consumer's reader depth: a longer topic is pushed
        into the reader faster than it is taken and its oldest messages are
        dropped (a warning says so).

    Best-effort topics (a recorded ``/clock``, the player's own ``/clock``) carry
    no such guarantee.

Services (std_srvs/srv/Trigger): ``~/pause``, ``~/resume``, ``~/toggle_paused``,
``~/is_paused`` (success = paused), ``~/play_next`` (publishes the next group
while paused).

Exit status: 0 played completely, 1 a wait timed out (no subscriber, no
progress on the sync topic, no acknowledgement), 2 bad input (missing or
corrupt bag, unknown topic, bad option; nothing was published), 130/143
interrupted by SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import collections
import signal
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from fleet_bag import Bag, BagError, open_bag
from fleet_ros.qos import CLOCK_QOS
from fleet_ros.topics import CLOCK_TOPIC, STEP_DEPTH

__all__ = [
    "PlayOptions", "PlaybackError", "PlaybackPlan", "PlannedTopic", "PlayerNode", "build_parser", "main",
    "open_for_playback", "parse_remap", "plan_playback", "run",
]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2

#: Messages published per call of :meth:`PlayerNode.pump` before callbacks get a turn.
BATCH = 512


class PlaybackError(ValueError):
    """Bad input for playback (bag, topic selection, options); the message names the culprit."""


@dataclass(frozen=True)
class PlayOptions:
    """Options of one playback; see the module docstring and the CLI help."""

    topics: Sequence[str] | None = None
    exclude: Sequence[str] = ()
    remap: Sequence[tuple[str, str]] = ()
    rate: float = 1.0
    clock: bool = False
    start_paused: bool = False
    wait_subscribers: int = 0
    sync_topic: str | None = None
    sync_type: str | None = None
    sync_recorded: str | None = None
    window: int = 10
    timeout: float = 30.0
    depth: int | None = None


@dataclass(frozen=True)
class PlannedTopic:
    """One played topic: where it comes from, where it goes, with which QoS."""

    source: str
    target: str
    msgtype: str
    count: int
    reliability: str
    durability: str
    depth: int

    def qos(self) -> QoSProfile:
        return QoSProfile(
            reliability=(ReliabilityPolicy.BEST_EFFORT if self.reliability == "best_effort"
                         else ReliabilityPolicy.RELIABLE),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if self.durability == "transient_local"
                        else DurabilityPolicy.VOLATILE),
            history=HistoryPolicy.KEEP_LAST,
            depth=self.depth,
        )


@dataclass(frozen=True)
class PlaybackPlan:
    topics: tuple[PlannedTopic, ...]
    sync_type: str | None
    sync_qos: tuple[str, str]  # (reliability, durability) of the sync subscription
    #: bag topic holding the consumer's recorded answers (None: every group is answered)
    sync_recorded: str | None = None
    notes: tuple[str, ...] = field(default=())


def parse_remap(rule: str) -> tuple[str, str]:
    """``FROM:=TO`` -> (FROM, TO)."""
    src, sep, dst = rule.partition(":=")
    if not sep or not src or not dst:
        raise PlaybackError(f"--remap {rule!r}: expected FROM:=TO")
    if src.endswith("/") != dst.endswith("/"):
        raise PlaybackError(f"--remap {rule!r}: a namespace rule needs a trailing '/' on both sides")
    return src, dst


def get_message(msgtype: str) -> Any:
    """The Python class of ``pkg/msg/Name``; PlaybackError if it is not installed."""
    import importlib

    parts = msgtype.split("/")
    if len(parts) != 3:
        raise PlaybackError(f"message type {msgtype!r}: expected pkg/msg/Name")
    pkg, kind, name = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError) as exc:
        raise PlaybackError(f"message type {msgtype!r} is not installed here ({exc})") from exc


def _recorded_policies(offered: Sequence[Any]) -> tuple[str, str]:
    """(reliability, durability) to play a topic with, from the QoS its recorded publishers offered.

    A recorded policy is kept when every recorded publisher offered it; otherwise (or with
    nothing recorded) the stronger one, reliable / transient_local, which every reader
    accepts and which lets a late reader get the history.
    """
    if offered and all(q.reliability.name == "BEST_EFFORT" for q in offered):
        rel = "best_effort"
    else:
        rel = "reliable"
    dur = "volatile" if offered and all(q.durability.name == "VOLATILE" for q in offered) else "transient_local"
    return rel, dur


def _check_topic_name(name: str, what: str) -> None:
    from rclpy.validate_full_topic_name import validate_full_topic_name
    from rclpy.validate_topic_name import validate_topic_name

    try:
        validate_topic_name(name)
        if not name.startswith(("~", "{")):
            validate_full_topic_name(name if name.startswith("/") else "/" + name)
    except Exception as exc:  # rclpy's InvalidTopicNameException
        raise PlaybackError(f"{what} is not a valid topic name: {str(exc).splitlines()[0]}") from exc


def plan_playback(bag: Bag, options: PlayOptions) -> PlaybackPlan:
    """Check the options against the bag and work out every publisher; raises PlaybackError."""
    if options.rate < 0:
        raise PlaybackError(f"--rate must be >= 0 (0 = as fast as possible), got {options.rate:g}")
    if options.window < 1:
        raise PlaybackError(f"--window must be >= 1, got {options.window}")
    notes: list[str] = []
    if options.sync_topic is not None and options.window > STEP_DEPTH:
        notes.append(f"--window {options.window} exceeds the reader depth of the fleet's nodes ({STEP_DEPTH}): "
                     "a fleet consumer may lose messages")
    if not options.timeout > 0:
        raise PlaybackError(f"--timeout must be > 0 s, got {options.timeout:g}")
    if options.wait_subscribers < 0:
        raise PlaybackError(f"--wait-subscribers must be >= 0, got {options.wait_subscribers}")
    if options.depth is not None and options.depth < 1:
        raise PlaybackError(f"--depth must be >= 1, got {options.depth}")
    known = bag.topics
    where = str(bag.path)
    for name in list(options.topics or ()) + list(options.exclude):
        if name not in known:
            raise PlaybackError(f"topic {name!r} is not in the bag {where} (topics: {', '.join(sorted(known))})")
    selected = list(dict.fromkeys(options.topics)) if options.topics else list(known)
    selected = [t for t in selected if t not in set(options.exclude)]
    if options.clock and CLOCK_TOPIC in selected:
        if options.topics and CLOCK_TOPIC in options.topics:
            raise PlaybackError("--clock publishes /clock itself: do not also select the recorded /clock")
        selected.remove(CLOCK_TOPIC)
        notes.append("the recorded /clock is not played (--clock publishes /clock from the log times)")
    if not selected:
        raise PlaybackError(f"no topic left to play from {where}")

    exact: dict[str, str] = {}
    prefix: list[tuple[str, str]] = []
    for src, dst in options.remap:
        if src.endswith("/"):
            if not any(t.startswith(src) for t in selected):
                raise PlaybackError(f"--remap {src}:={dst}: no selected topic lies in namespace {src}")
            prefix.append((src, dst))
        else:
            if src not in known:
                raise PlaybackError(f"--remap {src}:={dst}: topic {src!r} is not in the bag {where}")
            if src not in selected:
                raise PlaybackError(f"--remap {src}:={dst}: topic {src!r} is not selected for playback")
            exact[src] = dst

    def target(name: str) -> str:
        if name in exact:
            return exact[name]
        for src, dst in prefix:
            if name.startswith(src):
                return dst + name[len(src):]
        return name

    planned: list[PlannedTopic] = []
    by_target: dict[str, str] = {}
    for name in selected:
        info = known[name]
        dst = target(name)
        _check_topic_name(dst, f"--remap: {dst!r} (for {name})")
        if dst in by_target:
            raise PlaybackError(f"--remap: {by_target[dst]} and {name} would both be published on {dst}")
        if options.clock and dst == CLOCK_TOPIC:
            raise PlaybackError(f"--remap: {name} -> /clock collides with the player's own /clock (--clock)")
        by_target[dst] = name
        if info.serialization_format and info.serialization_format != "cdr":
            raise PlaybackError(f"topic {name!r} in {where} is encoded as {info.serialization_format!r}, not cdr")
        get_message(info.msgtype)
        rel, dur = _recorded_policies(info.offered_qos)
        depth = options.depth if options.depth is not None else max(1, info.count)
        if options.sync_topic is None and info.count > STEP_DEPTH and rel == "reliable":
            notes.append(f"{name} has {info.count} messages, more than a fleet node's reader keeps ({STEP_DEPTH}): "
                         "without --sync a consumer that cannot take them as fast as they come loses the oldest; "
                         "use --sync TOPIC (lockstep flow control) or pace with --rate")
        planned.append(PlannedTopic(name, dst, info.msgtype, info.count, rel, dur, depth))

    sync_type: str | None = None
    sync_qos = ("reliable", "transient_local")
    recorded: str | None = None
    if options.sync_recorded is not None and options.sync_topic is None:
        raise PlaybackError("--sync-recorded needs --sync")
    if options.sync_topic is not None:
        _check_topic_name(options.sync_topic, f"--sync {options.sync_topic!r}")
        if options.sync_topic in by_target:
            raise PlaybackError(f"--sync {options.sync_topic}: the player itself publishes that topic")
        if options.sync_recorded is not None:
            if options.sync_recorded not in known:
                raise PlaybackError(f"--sync-recorded {options.sync_recorded!r} is not in the bag {where}")
            recorded = options.sync_recorded
        elif options.sync_topic in known:
            recorded = options.sync_topic
        else:  # the consumer may be remapped like its inputs: undo the namespace rules
            back = [t for t in known if t not in selected and target(t) == options.sync_topic]
            recorded = back[0] if len(back) == 1 else None
        if recorded is not None:
            info = known[recorded]
            sync_type = info.msgtype
            sync_qos = _recorded_policies(info.offered_qos)
        if options.sync_type:
            sync_type = options.sync_type
        if sync_type is None:
            raise PlaybackError(f"--sync {options.sync_topic}: no recording of it in the bag, so its type is "
                                "unknown; give --sync-type pkg/msg/Name (or --sync-recorded TOPIC)")
        cls = get_message(sync_type)
        fields = cls.get_fields_and_field_types()
        if fields.get("header") != "std_msgs/Header" and fields.get("clock") != "builtin_interfaces/Time":
            raise PlaybackError(f"--sync {options.sync_topic}: type {sync_type} has neither a header stamp nor a "
                                "clock field")
    return PlaybackPlan(tuple(planned), sync_type, sync_qos, recorded, tuple(notes))


def open_for_playback(path: str | Path) -> Bag:
    """Open a bag; PlaybackError naming the file if it is missing or unreadable."""
    try:
        bag = open_bag(path)
    except BagError as exc:
        raise PlaybackError(f"cannot open bag: {exc}") from exc
    except OSError as exc:
        raise PlaybackError(f"cannot open bag {path}: {exc}") from exc
    if not bag.topics:
        raise PlaybackError(f"bag {bag.path} holds no topic")
    return bag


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


# ---------------------------------------------------------------------- CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="play", description="Publish a recorded bag's messages in log-time order (like ros2 bag play).",
        epilog="Exit status: 0 done, 1 a wait timed out, 2 bad input, 130/143 interrupted. "
               "ROS arguments (remapping, node name) go after --ros-args.")
    p.add_argument("bag", help="bag directory (metadata.yaml + .mcap) or a single .mcap file")
    p.add_argument("--topics", nargs="+", metavar="T", help="play only these topics (default: all)")
    p.add_argument("--exclude", nargs="+", default=[], metavar="T", help="do not play these topics")
    p.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO",
                   help="publish topic FROM as TO; FROM/ := TO/ remaps a namespace prefix")
    p.add_argument("--rate", type=float, default=1.0,
                   help="real-time factor of the log times (default 1.0; 0 = as fast as possible)")
    p.add_argument("--clock", action="store_true", help="publish /clock (best effort) from the log times")
    p.add_argument("--start-paused", action="store_true", help="start paused (services ~/resume, ~/play_next)")
    p.add_argument("--wait-subscribers", type=int, default=0, metavar="N",
                   help="before publishing, wait until every played topic has N matched subscriptions")
    p.add_argument("--sync", metavar="TOPIC", dest="sync_topic",
                   help="lockstep flow control: a consumer output stamped with the step it completed")
    p.add_argument("--sync-type", metavar="pkg/msg/Name",
                   help="type of --sync TOPIC (default: that of its recording in the bag)")
    p.add_argument("--sync-recorded", metavar="TOPIC",
                   help="bag topic with the consumer's recorded answers (default: --sync TOPIC itself, or what "
                        "the namespace --remap rules map onto it); its stamps say which log times get an answer")
    p.add_argument("--window", type=int, default=10, metavar="W",
                   help="with --sync: groups (log times) that may be unanswered at once (default 10)")
    p.add_argument("--timeout", type=float, default=30.0, metavar="S",
                   help="bound of every wait: subscribers, sync progress, acknowledgements (default 30 s)")
    p.add_argument("--depth", type=int, help="history depth of the publishers (default: the topic's message count)")
    p.add_argument("--node-name", default="player", help="node name (default player)")
    return p


def options_from_args(args: argparse.Namespace) -> PlayOptions:
    return PlayOptions(
        topics=args.topics, exclude=tuple(args.exclude), remap=tuple(parse_remap(r) for r in args.remap),
        rate=args.rate, clock=args.clock, start_paused=args.start_paused, wait_subscribers=args.wait_subscribers,
        sync_topic=args.sync_topic, sync_type=args.sync_type, sync_recorded=args.sync_recorded, window=args.window,
        timeout=args.timeout,
        depth=args.depth)


def run(argv: Sequence[str] | None = None) -> int:
    """The player as a program; returns its exit status."""
    argv = list(sys.argv if argv is None else argv)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    own = argv[1:len(argv) - len(ros_args)]
    parser = build_parser()
    try:
        args = parser.parse_args(own)
    except SystemExit as exc:  # argparse: 2 on bad usage, 0 for --help
        return int(exc.code or 0)
    try:
        options = options_from_args(args)
        bag = open_for_playback(args.bag)
        plan_playback(bag, options)
    except PlaybackError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if bag.truncated:
        print(f"warning: {bag.path} is truncated (killed recorder?); playing the messages before byte "
              f"{bag.truncated_at}", file=sys.stderr)

    stop: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        stop.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=[argv[0] if argv else "play", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node: PlayerNode | None = None
    executor = SingleThreadedExecutor()
    status = EXIT_OK
    try:
        node = PlayerNode(bag, options, node_name=args.node_name)
        executor.add_node(node)
        while rclpy.ok() and not stop and not node.finished:
            delay = node.pump()
            if node.finished:
                break
            executor.spin_once(timeout_sec=min(delay, 0.05))
        if stop:
            status = 128 + stop[0]
        else:
            status = node.exit_status
            if node.failure:
                print(f"error: {node.failure}", file=sys.stderr)
    except PlaybackError as exc:
        print(f"error: {exc}", file=sys.stderr)
        status = EXIT_BAD_INPUT
    except (KeyboardInterrupt, ExternalShutdownException):
        status = 130
    finally:
        if node is not None:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return status


def main(argv: list[str] | None = None) -> None:
    sys.exit(run(argv))


if __name__ == "__main__":
    main()

