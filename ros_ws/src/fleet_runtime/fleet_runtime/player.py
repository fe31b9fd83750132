"""player: publishes a recorded bag's messages in log-time order, like ``ros2 bag play --clock``.

    python -m fleet_runtime.player BAG [--topics T ...] [--exclude T ...] [--remap FROM:=TO ...]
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
import sys
from collections.abc import Sequence

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.utilities import ok

from fleet_ros.node_main import ros_session

from .playback import (EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, PlaybackError, PlaybackPlan, PlannedTopic,
                       PlayOptions, open_for_playback, parse_remap, plan_playback)
from .player_node import PlayerNode

__all__ = [
    "EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "PlayOptions", "PlaybackError", "PlaybackPlan", "PlannedTopic",
    "PlayerNode", "build_parser", "main", "open_for_playback", "parse_remap", "plan_playback", "run",
]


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
    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if argv is None else argv) or ["play"]
    parser = build_parser()
    try:
        args = parser.parse_args(remove_ros_args(args=argv)[1:])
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

    node: PlayerNode | None = None
    status = EXIT_OK
    with ros_session(argv) as stop:
        executor = SingleThreadedExecutor()
        try:
            node = PlayerNode(bag, options, node_name=args.node_name)
            executor.add_node(node)
            while ok() and not stop and not node.finished:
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
    return status


def main(argv: list[str] | None = None) -> None:
    sys.exit(run(argv))


if __name__ == "__main__":
    main()
