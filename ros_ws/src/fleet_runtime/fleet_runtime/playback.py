"""Playback plan: which bag topics go where, with which QoS, and the player's options.

No node here: :func:`plan_playback` checks a bag against :class:`PlayOptions`
(topic selection, remapping, flow control) and says what the player
(:mod:`fleet_runtime.player_node`) will publish; every problem is a
:class:`PlaybackError` naming the culprit. See :mod:`fleet_runtime.player`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from fleet_bag import Bag, BagError, open_bag
from fleet_ros.topics import CLOCK_TOPIC, STEP_DEPTH

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2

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
